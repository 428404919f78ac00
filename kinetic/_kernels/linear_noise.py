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
def _band_product(band, width, x, out):
    """out = J x for the banded J and a dense x with n rows (tiny entries flushed)."""
    n, cols = x.shape
    for i in range(n):
        for c in range(cols):
            out[i, c] = 0.0
        for o in range(-width, width + 1):
            j = i + o
            if j < 0 or j >= n:
                continue
            a = band[width + o, i]
            if a == 0.0:
                continue
            for c in range(cols):
                out[i, c] += a * x[j, c]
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
        for o in range(-width, width + 1):
            j = i + o
            if j < 0 or j >= n:
                continue
            a = band[width + o, i]
            if a == 0.0:
                continue
            for c in range(max(lo, j - reach), min(hi, j + reach + 1)):
                out[i, c] += a * x[j, c]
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
