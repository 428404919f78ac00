"""Taylor series of the frozen-Jacobian propagators of the linear-noise expansion.

For a banded J (``band[width + o, i] = J[i, i + o]``) and a step s with ``||s J||`` of order 1,
the sums

    E  = sum_p (s J)^p / p!
    I0 = sum_p s^{p+1} / (p+1)! L^p(dB)
    Q  = sum_p [s^{p+1} / (p+1)! L^p(B1) - s^{p+2} / (p! (p+2) h) L^p(dB)]

with ``L(Y) = J Y + Y J^T``, each term made from the last on its band (``O(p width^2 n)`` on
diagonal storage, :func:`taylor_base_band`).  Entries
below 1e-250 in magnitude are set to 0 as they are made: subnormal numbers make every later
product orders of magnitude slower, and entries that small carry nothing here.
"""

from __future__ import annotations

import numpy as np
from numba import njit

TINY = 1e-250


@njit(cache=True)
def _band_row(band, width, x, i, f):
    """``f += (J x)[i]``: row i of the product of the banded J and a dense square x."""
    n = x.shape[0]
    for o in range(-width, width + 1):
        j = i + o
        if j < 0 or j >= n:
            continue
        a = band[width + o, i]
        if a == 0.0:
            continue
        for c in range(n):
            f[c] += a * x[j, c]


@njit(cache=True)
def _band_product(band, width, x, out):
    """out = J x for the banded J and a dense x with n rows, each entry summed over the
    offsets of J in increasing order (tiny entries flushed)."""
    n, cols = x.shape
    for i in range(n):
        for c in range(cols):
            acc = 0.0
            for o in range(-width, width + 1):
                j = i + o
                if j < 0 or j >= n:
                    continue
                a = band[width + o, i]
                if a != 0.0:
                    acc += a * x[j, c]
            out[i, c] = acc if abs(acc) >= TINY else 0.0


@njit(cache=True)
def noise_reach(b1, delta):
    """The largest ``|row - column|`` of a nonzero entry of b1 or delta."""
    n = b1.shape[0]
    reach = 0
    for i in range(n):
        for c in range(n):
            if b1[i, c] != 0.0 or delta[i, c] != 0.0:
                reach = max(reach, abs(i - c))
    return reach


@njit(cache=True)
def _diagonal_step(band, width, xd, reach, r, out):
    """``out = J x`` on diagonal storage (``xd[k, i] = x[i, i + k - r]``, 0 off the matrix and
    beyond ``reach`` of the diagonal): the diagonals within ``reach + width``, each entry summed
    over the offsets of J in increasing order (tiny entries flushed).
    Every loop runs along a diagonal, on contiguous views."""
    n = xd.shape[1]
    new = min(reach + width, r)
    for k in range(r - new, r + new + 1):
        row = out[k]
        for i in range(n):
            row[i] = 0.0
    for o in range(-width, width + 1):
        for k in range(r - new, r + new + 1):
            source = k - o  # out[i, i + k - r] += J[i, i + o] x[i + o, i + k - r]
            if source < r - reach or source > r + reach:
                continue
            first, last = max(0, -o, r - k), min(n, n - o, n + r - k)
            if last <= first:
                continue
            dst = out[k, first:last]
            coef = band[width + o, first:last]
            src = xd[source, first + o : last + o]
            for t in range(dst.size):
                dst[t] += coef[t] * src[t]
    for k in range(r - new, r + new + 1):
        row = out[k]
        for i in range(n):
            if abs(row[i]) < TINY:
                row[i] = 0.0


@njit(cache=True)
def _symmetrised(work, reach, r, y):
    """``y = w + w^T`` on diagonal storage, within ``reach`` (tiny entries flushed):
    ``w^T[i, i + d] = w[i + d, i]`` is diagonal ``r - d`` of w from row ``i + d``."""
    n = work.shape[1]
    for k in range(r - reach, r + reach + 1):
        d = k - r
        first, last = max(0, -d), min(n, n - d)
        dst = y[k]
        for i in range(n):
            dst[i] = 0.0
        mine = work[k, first:last]
        other = work[2 * r - k, first + d : last + d]
        out = dst[first:last]
        for t in range(out.size):
            v = mine[t] + other[t]
            out[t] = v if abs(v) >= TINY else 0.0


@njit(cache=True)
def taylor_base_band(band, width, s, inv_h, b0, b1, reach_b, order, e, q, i0, lo, hi):
    """The sums of the module docstring up to the term ``p = order``, for ``dB = b1 - b0`` and
    noise matrices that are 0 beyond ``reach_b`` of the diagonal, written into e, q, i0 (n x n)
    on the columns ``[lo[i], hi[i])`` of each row i (the band of the last term; the arrays are
    left undefined elsewhere: an envelope, :func:`clear_outside` makes them dense).

    Every term is banded (``J^p`` within ``p width`` of the diagonal, ``L^p(B)`` within ``p
    width`` more than B), so each is built and summed on diagonal storage
    (:func:`_diagonal_step`): ``O(order^2 width^2 n)`` work, no ``n x n`` pass, each entry
    summed in the order the dense products of earlier revisions summed it (the same sums, bit
    for bit)."""
    n = b1.shape[0]
    r = min(reach_b + order * width, n - 1)  # the widest band of any term
    span = 2 * r + 1
    power = np.zeros((span, n))
    y_b1 = np.zeros((span, n))
    y_d = np.zeros((span, n))
    work = np.zeros((span, n))
    ed = np.zeros((span, n))
    qd = np.zeros((span, n))
    idd = np.zeros((span, n))
    for i in range(n):
        power[r, i] = 1.0
        ed[r, i] = 1.0
        for c in range(max(0, i - reach_b), min(n, i + reach_b + 1)):
            k = c - i + r
            delta = b1[i, c] - b0[i, c]
            y_b1[k, i] = b1[i, c]
            y_d[k, i] = delta
            qd[k, i] = s * b1[i, c] - 0.5 * s * s * inv_h * delta
            idd[k, i] = s * delta
    reach_e = 0
    factorial = 1.0
    for p in range(1, order + 1):
        factorial *= p
        _diagonal_step(band, width, power, reach_e, r, work)
        reach_e = min(reach_e + width, r)
        for k in range(r - reach_e, r + reach_e + 1):
            power[k, :] = work[k, :]
        wide = min(reach_b + width, r)
        _diagonal_step(band, width, y_b1, reach_b, r, work)
        _symmetrised(work, wide, r, y_b1)
        _diagonal_step(band, width, y_d, reach_b, r, work)
        _symmetrised(work, wide, r, y_d)
        reach_b = wide
        e_coef = s**p / factorial
        i0_coef = s ** (p + 1) / (factorial * (p + 1))
        d_coef = s ** (p + 2) / (factorial * (p + 2)) * inv_h
        for k in range(r - reach_e, r + reach_e + 1):
            dst, src = ed[k], power[k]
            for i in range(n):
                dst[i] += e_coef * src[i]
        for k in range(r - reach_b, r + reach_b + 1):
            dq, di, sb, sd = qd[k], idd[k], y_b1[k], y_d[k]
            for i in range(n):
                dq[i] += i0_coef * sb[i] - d_coef * sd[i]
                di[i] += i0_coef * sd[i]
    reach = max(reach_e, reach_b)
    for i in range(n):
        lo[i], hi[i] = max(0, i - reach), min(n, i + reach + 1)
        for c in range(lo[i], hi[i]):
            k = c - i + r
            v = ed[k, i]
            e[i, c] = v if abs(v) >= TINY else 0.0
            v = qd[k, i]
            q[i, c] = v if abs(v) >= TINY else 0.0
            v = idd[k, i]
            i0[i, c] = v if abs(v) >= TINY else 0.0


@njit(cache=True)
def phi_base(band, width, s, v, order, p0, p1):
    """``p0 = sum_p s^{p+1} / (p+1)! J^p v`` and ``p1 = sum_p s^{p+2} / (p! (p+2)) J^p v`` for
    the columns of v (n x m), up to the term ``p = order`` (each ``J term`` by
    :func:`_band_product`)."""
    n, cols = v.shape
    term = v.copy()
    work = np.empty((n, cols))
    for i in range(n):
        for c in range(cols):
            p0[i, c] = s * v[i, c]
            p1[i, c] = 0.5 * s * s * v[i, c]
    factorial = 1.0
    for p in range(1, order + 1):
        factorial *= p
        _band_product(band, width, term, work)
        term[:, :] = work
        c0 = s ** (p + 1) / (factorial * (p + 1))
        c1 = s ** (p + 2) / (factorial * (p + 2))
        for i in range(n):
            for c in range(cols):
                p0[i, c] += c0 * term[i, c]
                p1[i, c] += c1 * term[i, c]


@njit(cache=True)
def flush(a):
    """Set the entries of the 2-D array a below ``TINY`` in magnitude to 0, in place."""
    n, m = a.shape
    for i in range(n):
        for c in range(m):
            if abs(a[i, c]) < TINY:
                a[i, c] = 0.0


# ---------------------------------------------------------------------------- envelopes
# A matrix "on its envelope": a dense array whose row i is read only on the columns
# [lo[i], hi[i]) (lo[i] == hi[i] for an empty row); what lies outside is undefined until
# ``clear_outside`` sets it to 0, so the kernels need no zeroed output arrays.  The
# propagators of a compacting column are such matrices with narrow rows in the slow bulk and a
# dense corner at the fast, dilute top, so their products cost a small fraction of dense ones.


@njit(cache=True)
def trim(a, lo, hi, tol):
    """Shrink the envelope of a in place: entries below ``tol`` times the largest in magnitude
    (and below ``TINY``) are set to 0, and each row's ``[lo, hi)`` narrowed to the entries
    kept.  Returns the largest magnitude."""
    n = a.shape[0]
    top = 0.0
    for i in range(n):
        for c in range(lo[i], hi[i]):
            v = abs(a[i, c])
            if v > top:
                top = v
    cut = max(tol * top, TINY)
    for i in range(n):
        first, last = hi[i], lo[i] - 1
        for c in range(lo[i], hi[i]):
            if abs(a[i, c]) < cut:
                a[i, c] = 0.0
            else:
                if first == hi[i]:
                    first = c
                last = c
        if last < first:
            lo[i], hi[i] = 0, 0
        else:
            lo[i], hi[i] = first, last + 1
    return top


@njit(cache=True)
def envelope_product(a, alo, ahi, b, blo, bhi, out, olo, ohi):
    """``out = a @ b`` for a, b on their envelopes; out gets the envelope of the product (the
    union of the rows of b that each row of a reaches)."""
    n = a.shape[0]
    for i in range(n):
        first, last = b.shape[1], 0
        for j in range(alo[i], ahi[i]):
            if a[i, j] != 0.0 and blo[j] < bhi[j]:
                first = min(first, blo[j])
                last = max(last, bhi[j])
        if last <= first:
            olo[i], ohi[i] = 0, 0
            continue
        olo[i], ohi[i] = first, last
        for c in range(first, last):
            out[i, c] = 0.0
        for j in range(alo[i], ahi[i]):
            x = a[i, j]
            if x == 0.0 or blo[j] >= bhi[j]:
                continue
            dst = out[i, blo[j] : bhi[j]]
            src = b[j, blo[j] : bhi[j]]
            for c in range(dst.size):
                dst[c] += x * src[c]


@njit(cache=True)
def envelope_matvec(a, lo, hi, v, out):
    """``out = a @ v`` for a on its envelope and a few dense columns v (n x m): each entry a
    sum over the row's envelope in increasing column order."""
    n, m = v.shape
    for i in range(n):
        for c in range(m):
            out[i, c] = 0.0
        for j in range(lo[i], hi[i]):
            x = a[i, j]
            if x == 0.0:
                continue
            for c in range(m):
                out[i, c] += x * v[j, c]


@njit(cache=True)
def envelope_transpose(a, lo, hi, out, tlo, thi):
    """``out = a^T`` with its envelope."""
    n, m = a.shape
    for c in range(m):
        tlo[c], thi[c] = n, 0
    for i in range(n):
        for c in range(lo[i], hi[i]):
            if i < tlo[c]:
                tlo[c] = i
            thi[c] = i + 1
    for c in range(m):
        if thi[c] <= tlo[c]:
            tlo[c], thi[c] = 0, 0
        for i in range(tlo[c], thi[c]):
            out[c, i] = 0.0
    for i in range(n):
        for c in range(lo[i], hi[i]):
            out[c, i] = a[i, c]


@njit(cache=True)
def envelope_add(a, alo, ahi, b, blo, bhi, beta, out, olo, ohi):
    """``out = a + beta b`` on the union of the envelopes."""
    n = a.shape[0]
    for i in range(n):
        if alo[i] == ahi[i]:
            first, last = blo[i], bhi[i]
        elif blo[i] == bhi[i]:
            first, last = alo[i], ahi[i]
        else:
            first, last = min(alo[i], blo[i]), max(ahi[i], bhi[i])
        olo[i], ohi[i] = first, last
        for c in range(first, last):
            out[i, c] = 0.0
        for c in range(alo[i], ahi[i]):
            out[i, c] = a[i, c]
        for c in range(blo[i], bhi[i]):
            out[i, c] += beta * b[i, c]


@njit(cache=True)
def add_envelope(out, a, lo, hi):
    """``out += a`` on a's envelope (in place)."""
    for i in range(out.shape[0]):
        dst = out[i, lo[i] : hi[i]]
        src = a[i, lo[i] : hi[i]]
        for c in range(dst.size):
            dst[c] += src[c]


@njit(cache=True)
def clear_outside(a, lo, hi):
    """Set a to 0 outside its envelope (in place)."""
    n, m = a.shape
    for i in range(n):
        for c in range(0, lo[i]):
            a[i, c] = 0.0
        for c in range(hi[i], m):
            a[i, c] = 0.0


# ---------------------------------------------------------------------------- RK4 substeps
@njit(cache=True)
def _lyapunov_pass(band, width, x, lo, hi, rate, base, coef, weight, nxt, acc):
    """One stage of RK4 on ``S' = J S + S J^T + B``: with ``F = J x + x J^T + B`` (B = sum of
    ``rate (e_lo - e_hi)(e_lo - e_hi)^T``), ``nxt = base + coef F`` (if coef != 0) and
    ``acc += weight F``."""
    n = x.shape[0]
    f = np.empty(n)
    for i in range(n):
        for c in range(n):
            f[c] = 0.0
        _band_row(band, width, x, i, f)
        for o in range(-width, width + 1):  # (x J^T)[i, c] = sum_o x[i, c + o] J[c, c + o]
            w = band[width + o]
            lo_c, hi_c = max(0, -o), min(n, n - o)
            for c in range(lo_c, hi_c):
                f[c] += x[i, c + o] * w[c]
        if coef != 0.0:
            for c in range(n):
                nxt[i, c] = base[i, c] + coef * f[c]
        for c in range(n):
            acc[i, c] += weight * f[c]
    # the noise, on its few entries
    for b in range(lo.size):
        p, q, r = lo[b], hi[b], rate[b]
        if coef != 0.0:
            nxt[p, p] += coef * r
            nxt[q, q] += coef * r
            nxt[p, q] -= coef * r
            nxt[q, p] -= coef * r
        acc[p, p] += weight * r
        acc[q, q] += weight * r
        acc[p, q] -= weight * r
        acc[q, p] -= weight * r


@njit(cache=True)
def rk4_sigma(sigma, bands, width, lo, hi, rates, dt, x2, x3, x4, out):
    """One classical RK4 substep of ``S' = J S + S J^T + B`` with J and B at the substep's
    start, midpoint and end (``bands[0..2]``, ``rates[0..2]``): the stage states x2, x3, x4
    (for the source of the correction) and ``out = S(dt)``."""
    n = sigma.shape[0]
    for i in range(n):
        for c in range(n):
            out[i, c] = 0.0
    _lyapunov_pass(bands[0], width, sigma, lo, hi, rates[0], sigma, 0.5 * dt, 1.0, x2, out)
    _lyapunov_pass(bands[1], width, x2, lo, hi, rates[1], sigma, 0.5 * dt, 2.0, x3, out)
    _lyapunov_pass(bands[1], width, x3, lo, hi, rates[1], sigma, dt, 2.0, x4, out)
    _lyapunov_pass(bands[2], width, x4, lo, hi, rates[2], sigma, 0.0, 1.0, x4, out)
    for i in range(n):
        for c in range(n):
            out[i, c] = sigma[i, c] + (dt / 6.0) * out[i, c]


@njit(cache=True)
def project(m, species, n_species, planes, out):
    """``out = sym(P m P)`` with P removing each species' total (``P = I - sum_i c_i c_i^T /
    planes``, ``c_i`` the indicator of species i; ``species[a]`` the species of variable a):
    with ``x = (m + m^T) / 2``, ``out[a, b] = x[a, b] - (u[a, s(b)] + u[b, s(a)]) / K + T[s(a),
    s(b)] / K^2``, u the sums of x's rows over each species and T those of u over the rows of
    each species; x is built in ``out`` tile by tile (a cache-friendly transpose)."""
    n = m.shape[0]
    tile = 32
    for ia in range(0, n, tile):
        for ib in range(ia, n, tile):
            for a in range(ia, min(ia + tile, n)):
                for b in range(max(ib, a), min(ib + tile, n)):
                    v = 0.5 * (m[a, b] + m[b, a])
                    out[a, b] = v
                    out[b, a] = v
    u = np.zeros((n, n_species))
    for a in range(n):
        row = out[a]
        if n_species == 1:
            acc = 0.0
            for b in range(n):
                acc += row[b]
            u[a, 0] = acc
        else:
            for b in range(n):
                u[a, species[b]] += row[b]
    total = np.zeros((n_species, n_species))
    for a in range(n):
        for t in range(n_species):
            total[species[a], t] += u[a, t]
    k = float(planes)
    half = np.empty((n_species, n_species))
    for s in range(n_species):
        for t in range(n_species):
            half[s, t] = (total[s, t] + total[t, s]) / (2.0 * k * k)
    own = np.empty(n)  # u[b, s(a)] / k for the row's species
    for a in range(n):
        s = species[a]
        row = out[a]
        if n_species == 1:
            ub = u[:, 0]
            ua, h0 = ub[a], half[0, 0]
            for b in range(n):
                row[b] -= (ua + ub[b]) / k - h0
        else:
            for b in range(n):
                own[b] = (u[a, species[b]] + u[b, s]) / k - half[s, species[b]]
            for b in range(n):
                row[b] -= own[b]


@njit(cache=True)
def _combine_rows(coef, first, last, rows, start, stop, out):
    """``out[start:stop] = sum_j coef[j] rows[j, start:stop]`` over ``first <= j < last``
    (zero coefficients skipped), on contiguous views."""
    dst = out[start:stop]
    for k in range(dst.size):
        dst[k] = 0.0
    for j in range(first, last):
        v = coef[j]
        if v == 0.0:
            continue
        src = rows[j, start:stop]
        for k in range(dst.size):
            dst[k] += v * src[k]


@njit(cache=True)
def sandwich_symmetric(e, lo, hi, x, y, w, out):
    """``out = e x e^T`` (dense, exactly symmetric) for e on its envelope and a dense symmetric
    x, in three passes on contiguous rows: ``y = e x``, ``w = y^T``, then the upper triangle
    row by row, ``out[a, b] = sum_c e[a, c] w[c, b]`` for ``b >= a`` over row a's envelope,
    mirrored.  That upper triangle reads ``y[b, c]`` only for columns c below ``reach[b] =
    max_{a <= b} hi[a]``, so only those are made: about ``w n^2`` multiply-adds in all for
    envelopes of w columns (against ``2 w n^2`` for the two products)."""
    n = x.shape[0]
    reach = np.empty(n, np.int64)
    top = 0
    for b in range(n):
        top = max(top, hi[b])
        reach[b] = top
    for b in range(n):
        _combine_rows(e[b], lo[b], hi[b], x, 0, reach[b], y[b])
    tile = 32
    for b0 in range(0, n, tile):
        for c0 in range(0, reach[min(b0 + tile, n) - 1], tile):
            for b in range(b0, min(b0 + tile, n)):
                for c in range(c0, min(c0 + tile, reach[b])):
                    w[c, b] = y[b, c]
    for a in range(n):
        _combine_rows(e[a], lo[a], hi[a], w, a, n, out[a])
    for a in range(n):
        for b in range(a):
            out[a, b] = out[b, a]
