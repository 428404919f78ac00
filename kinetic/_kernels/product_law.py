"""Kernels of the product-form stationary law of the one-species particle chain.

The law is ``pi(n) ∝ prod_k w_k(n_k)`` on ``sum_k n_k = N``, with
``log w_k(n) = base[n] + n * slope[k]`` (``base`` the plane-independent part, ``slope[k]`` the
gravity term ``k log x`` plus a tilt ``log z`` that leaves the canonical law unchanged).

The canonical sums are convolutions over planes.  They run in linear space on weights that are
renormalised to a maximum of 1 after every plane (the log scales are dropped: every quantity
returned is a ratio in which they cancel); entries below ``TINY`` of their vector's maximum are
set to 0 and trimmed from its support.  With the tilt at the grand-canonical fugacity the
entries that carry the canonical law sit near each vector's maximum, so what is dropped weighs
less than ~1e-280 of the result.  Supports are tracked as ``[lo, hi]`` index ranges.
"""

from __future__ import annotations

import numpy as np
from numba import njit

TINY = 1e-280


@njit(cache=True, nogil=True, inline="always")
def _log_peak(base, slope):
    """max over n of ``base[n] + n slope``: the log-weight every plane is normalised by."""
    top = -np.inf
    for n in range(base.shape[0]):
        value = base[n] + n * slope
        if value > top:
            top = value
    return top


@njit(cache=True, nogil=True)
def plane_weights(base, slope, out, support):
    """``out[k, n] = exp(log w_k(n) - max_n log w_k(n))``; ``support[k] = (lo, hi)``."""
    n_planes = slope.shape[0]
    size = base.shape[0]
    for k in range(n_planes):
        top = _log_peak(base, slope[k])
        lo, hi = size, -1
        for n in range(size):
            value = base[n] + n * slope[k] - top
            w = np.exp(value) if value > -700.0 else 0.0
            if w < TINY:
                w = 0.0
            out[k, n] = w
            if w > 0.0:
                if n < lo:
                    lo = n
                hi = n
        support[k, 0] = lo
        support[k, 1] = hi


@njit(cache=True, nogil=True, inline="always")
def _normalise(row, lo, hi):
    """Scale row[lo..hi] to a maximum of 1, zero what falls below TINY; return the new (lo, hi)."""
    top = 0.0
    for m in range(lo, hi + 1):
        if row[m] > top:
            top = row[m]
    if top <= 0.0:
        for m in range(lo, hi + 1):
            row[m] = 0.0
        return 1, 0
    new_lo, new_hi = hi + 1, lo - 1
    for m in range(lo, hi + 1):
        v = row[m] / top
        if v < TINY:
            v = 0.0
        row[m] = v
        if v > 0.0:
            if m < new_lo:
                new_lo = m
            new_hi = m
    return new_lo, new_hi


@njit(cache=True, nogil=True)
def partial_sums(weights, support, grains, order, out, out_support):
    """Convolve the planes' weights cumulatively.

    ``order = +1``: ``out[k, m]`` ∝ the weight of planes 0..k holding m grains (forward pass);
    ``order = -1``: of planes k..K-1 (backward pass).  Only m <= grains is kept.  Each row is
    normalised to a maximum of 1; ``out_support[k] = (lo, hi)``, empty as ``lo > hi``.
    Cost: sum over planes of (support of the row) x (support of the plane), at most K N L.
    """
    n_planes = weights.shape[0]
    out[:, :] = 0.0
    for step in range(n_planes):
        k = step if order > 0 else n_planes - 1 - step
        wlo, whi = support[k, 0], support[k, 1]
        if step == 0:
            lo, hi = wlo, min(whi, grains)
            for m in range(lo, hi + 1):
                out[k, m] = weights[k, m]
        else:
            prev = k - order
            plo, phi = out_support[prev, 0], out_support[prev, 1]
            lo, hi = plo + wlo, min(phi + whi, grains)
            row = out[k]
            prow = out[prev]
            wrow = weights[k]
            for m in range(lo, hi + 1):
                a_lo = max(plo, m - whi)
                a_hi = min(phi, m - wlo)
                acc = 0.0
                for a in range(a_lo, a_hi + 1):
                    acc += prow[a] * wrow[m - a]
                row[m] = acc
        if lo > hi:
            out_support[k, 0], out_support[k, 1] = 1, 0
            continue
        lo, hi = _normalise(out[k], lo, hi)
        out_support[k, 0], out_support[k, 1] = lo, hi


@njit(cache=True, nogil=True, inline="always")
def _rest(forward, fsup, backward, bsup, below, above, grains, total):
    """``sum_a F[below, a] B[above, total - a]`` (planes < below+1 and > above-1 hold the
    rest of the grains); ``below = -1`` or ``above = K`` stand for an empty set of planes."""
    n_planes = forward.shape[0]
    if below < 0 and above >= n_planes:
        return 1.0 if total == 0 else 0.0
    if below < 0:
        if total < bsup[above, 0] or total > bsup[above, 1]:
            return 0.0
        return backward[above, total]
    if above >= n_planes:
        if total < fsup[below, 0] or total > fsup[below, 1]:
            return 0.0
        return forward[below, total]
    a_lo = max(fsup[below, 0], total - bsup[above, 1])
    a_hi = min(fsup[below, 1], total - bsup[above, 0])
    acc = 0.0
    for a in range(a_lo, a_hi + 1):
        acc += forward[below, a] * backward[above, total - a]
    return acc


@njit(cache=True, nogil=True)
def marginals(weights, support, forward, fsup, backward, bsup, grains, occupancy, moments):
    """Per-plane law of the occupancy: ``occupancy[k, n] = P(n_k = n)`` and
    ``moments[k] = (E n_k, Var n_k)``.  Cost at most K N L."""
    n_planes, size = weights.shape
    for k in range(n_planes):
        occupancy[k, :] = 0.0
        total = 0.0
        wlo, whi = support[k, 0], support[k, 1]
        for n in range(wlo, min(whi, grains) + 1):
            if weights[k, n] == 0.0:
                continue
            p = weights[k, n] * _rest(
                forward, fsup, backward, bsup, k - 1, k + 1, grains, grains - n
            )
            occupancy[k, n] = p
            total += p
        mean = 0.0
        for n in range(size):
            occupancy[k, n] /= total
            mean += n * occupancy[k, n]
        var = 0.0
        for n in range(size):
            var += (n - mean) ** 2 * occupancy[k, n]
        moments[k, 0] = mean
        moments[k, 1] = var


@njit(cache=True, nogil=True)
def neighbour_products(weights, support, forward, fsup, backward, bsup, grains, out):
    """``out[k] = E[n_k n_{k+1}]`` for the K-1 bonds.  Cost at most K (2 N L + L^2)."""
    n_planes = weights.shape[0]
    size = weights.shape[1]
    rest = np.zeros(2 * size - 1)
    for k in range(n_planes - 1):
        lo1, hi1 = support[k, 0], min(support[k, 1], grains)
        lo2, hi2 = support[k + 1, 0], min(support[k + 1, 1], grains)
        for s in range(lo1 + lo2, min(hi1 + hi2, grains) + 1):
            rest[s] = _rest(forward, fsup, backward, bsup, k - 1, k + 2, grains, grains - s)
        z = 0.0
        acc = 0.0
        for n in range(lo1, hi1 + 1):
            w1 = weights[k, n]
            if w1 == 0.0:
                continue
            for m in range(lo2, min(hi2, grains - n) + 1):
                p = w1 * weights[k + 1, m] * rest[n + m]
                z += p
                acc += p * n * m
        out[k] = acc / z


@njit(cache=True, nogil=True)
def grand_moments(base, slope, moments):
    """Independent planes, ``P_k(n) ∝ exp(base[n] + n slope[k])``: ``moments[k] = (mean, var)``.
    Cost K L."""
    n_planes = slope.shape[0]
    size = base.shape[0]
    for k in range(n_planes):
        top = _log_peak(base, slope[k])
        z = 0.0
        s1 = 0.0
        for n in range(size):
            value = base[n] + n * slope[k] - top
            if value > -745.0:
                w = np.exp(value)
                z += w
                s1 += w * n
        mean = s1 / z
        s2 = 0.0
        for n in range(size):
            value = base[n] + n * slope[k] - top
            if value > -745.0:
                s2 += np.exp(value) * (n - mean) ** 2
        moments[k, 0] = mean
        moments[k, 1] = s2 / z
