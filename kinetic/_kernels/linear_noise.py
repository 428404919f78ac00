"""Taylor series of the frozen-Jacobian propagators of the linear-noise expansion.

For a banded J (``band[width + o, i] = J[i, i + o]``) and a step s with ``||s J||`` of order 1,
the sums

    E  = sum_p (s J)^p / p!
    I0 = sum_p s^{p+1} / (p+1)! L^p(dB)
    Q  = sum_p [s^{p+1} / (p+1)! L^p(B1) - s^{p+2} / (p! (p+2) h) L^p(dB)]

with ``L(Y) = J Y + Y J^T``, each term a product with the band (``O(width n^2)``).  Entries
below 1e-250 in magnitude are set to 0 as they are made: subnormal numbers make every later
product orders of magnitude slower, and entries that small carry nothing here.
"""

from __future__ import annotations

import numpy as np
from numba import njit

TINY = 1e-250


@njit(cache=True)
def _band_row(band, width, x, i, f, lo, hi, reach):
    """``f[c] += (J x)[i, c]`` for the columns ``lo <= c < hi``, row i of the product of the
    banded J and an x that is 0 wherever ``|row - column| > reach``."""
    n = x.shape[0]
    for o in range(-width, width + 1):
        j = i + o
        if j < 0 or j >= n:
            continue
        a = band[width + o, i]
        if a == 0.0:
            continue
        for c in range(max(lo, j - reach), min(hi, j + reach + 1)):
            f[c] += a * x[j, c]


@njit(cache=True)
def _band_product(band, width, x, out):
    """out = J x for the banded J and a dense x with n rows (tiny entries flushed)."""
    n, cols = x.shape
    for i in range(n):
        for c in range(cols):
            out[i, c] = 0.0
        _band_row(band, width, x, i, out[i], 0, cols, n + cols)
        for c in range(cols):
            if abs(out[i, c]) < TINY:
                out[i, c] = 0.0


@njit(cache=True)
def _band_square(band, width, x, reach, out):
    """out = J x for the banded J and an n x n x that is 0 wherever ``|row - column| >
    reach``; only the band ``|row - column| <= reach + width`` of out is written (the product
    is 0 outside it; tiny entries flushed)."""
    n = x.shape[0]
    new = reach + width
    for i in range(n):
        lo, hi = max(0, i - new), min(n, i + new + 1)
        for c in range(lo, hi):
            out[i, c] = 0.0
        _band_row(band, width, x, i, out[i], lo, hi, reach)
        for c in range(lo, hi):
            if abs(out[i, c]) < TINY:
                out[i, c] = 0.0


@njit(cache=True)
def taylor_base(band, width, s, inv_h, b1, delta, order, e, q, i0):
    """Fill e, q, i0 (n x n) with the sums above, up to the term ``p = order``.

    Every term is banded (``J^p`` within ``p width`` of the diagonal, ``L^p(B)`` within ``p
    width`` more than B), so each is built and summed on its band only: ``O(order^2 width^2
    n)`` work while the bands are narrower than n, the same sums (bit for bit) as on the full
    matrices."""
    n = b1.shape[0]
    reach_b = 0  # B1 and dB are 0 beyond this distance from the diagonal
    for i in range(n):
        for c in range(n):
            if b1[i, c] != 0.0 or delta[i, c] != 0.0:
                reach_b = max(reach_b, abs(i - c))
    power = np.zeros((n, n))
    y_b1 = np.zeros((n, n))
    y_d = np.zeros((n, n))
    work = np.zeros((n, n))
    for i in range(n):
        power[i, i] = 1.0
        for c in range(n):
            e[i, c] = 0.0
            q[i, c] = 0.0
            i0[i, c] = 0.0
        e[i, i] = 1.0
        for c in range(max(0, i - reach_b), min(n, i + reach_b + 1)):
            y_b1[i, c] = b1[i, c]
            y_d[i, c] = delta[i, c]
            q[i, c] = s * b1[i, c] - 0.5 * s * s * inv_h * delta[i, c]
            i0[i, c] = s * delta[i, c]
    reach_e = 0
    factorial = 1.0
    for p in range(1, order + 1):
        factorial *= p
        _band_square(band, width, power, reach_e, work)
        reach_e += width
        for i in range(n):
            for c in range(max(0, i - reach_e), min(n, i + reach_e + 1)):
                power[i, c] = work[i, c]
        _band_square(band, width, y_b1, reach_b, work)
        wide = reach_b + width
        for i in range(n):
            for c in range(max(0, i - wide), min(n, i + wide + 1)):
                v = work[i, c] + work[c, i]
                y_b1[i, c] = v if abs(v) >= TINY else 0.0
        _band_square(band, width, y_d, reach_b, work)
        for i in range(n):
            for c in range(max(0, i - wide), min(n, i + wide + 1)):
                v = work[i, c] + work[c, i]
                y_d[i, c] = v if abs(v) >= TINY else 0.0
        reach_b = wide
        e_coef = s**p / factorial
        i0_coef = s ** (p + 1) / (factorial * (p + 1))
        d_coef = s ** (p + 2) / (factorial * (p + 2)) * inv_h
        for i in range(n):
            for c in range(max(0, i - reach_e), min(n, i + reach_e + 1)):
                e[i, c] += e_coef * power[i, c]
            for c in range(max(0, i - reach_b), min(n, i + reach_b + 1)):
                q[i, c] += i0_coef * y_b1[i, c] - d_coef * y_d[i, c]
                i0[i, c] += i0_coef * y_d[i, c]
    for i in range(n):
        for c in range(n):
            if abs(e[i, c]) < TINY:
                e[i, c] = 0.0
            if abs(q[i, c]) < TINY:
                q[i, c] = 0.0
            if abs(i0[i, c]) < TINY:
                i0[i, c] = 0.0


@njit(cache=True)
def phi_base(band, width, s, v, order, p0, p1):
    """``p0 = sum_p s^{p+1} / (p+1)! J^p v`` and ``p1 = sum_p s^{p+2} / (p! (p+2)) J^p v`` for
    the columns of v (n x m), up to the term ``p = order``."""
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
            if x == 0.0:
                continue
            for c in range(blo[j], bhi[j]):
                out[i, c] += x * b[j, c]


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
        _band_row(band, width, x, i, f, 0, n, 2 * n)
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
    ``(P m P)[a, b] = m[a, b] - C[s(a), b] / K - R[a, s(b)] / K + T[s(a), s(b)] / K^2`` with
    the column sums C, row sums R and block totals T of m over each species."""
    n = m.shape[0]
    cols = np.zeros((n_species, n))
    rows = np.zeros((n, n_species))
    for a in range(n):
        s = species[a]
        for b in range(n):
            cols[s, b] += m[a, b]
    for a in range(n):
        for b in range(n):
            rows[a, species[b]] += m[a, b]
    total = np.zeros((n_species, n_species))
    for a in range(n):
        for t in range(n_species):
            total[species[a], t] += rows[a, t]
    k = float(planes)
    # corr[a, b] = C[s(a), b] + R[a, s(b)] (a symmetric correction once averaged)
    for a in range(n):
        s = species[a]
        for b in range(a, n):
            t = species[b]
            both = m[a, b] + m[b, a]
            corr = cols[s, b] + rows[a, t] + cols[t, a] + rows[b, s]
            v = 0.5 * (both - corr / k + (total[s, t] + total[t, s]) / (k * k))
            out[a, b] = v
            out[b, a] = v
