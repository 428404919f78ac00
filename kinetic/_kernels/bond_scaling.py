"""Kernels of bond-symmetric rate scaling (:mod:`kinetic.acceleration`).

:func:`bond_relaxation_rates` tabulates the rate of one bond over its invariants (once per
run and gravity ratio); the factors themselves are kept up to date inside the event loop by
:func:`kinetic._kernels.kmc.bond_factor` and its neighbours, in the same file as the kernels
that inline them (Numba's cache follows a function's own file only).

The rate of one bond.

Two neighbouring planes k, k+1 of one species hold m grains between them; hops across the
bond move grains from one to the other and keep m.  With every other bond frozen, the split
``n = n_k`` is a birth-death chain whose stationary law follows from detailed balance (the
product measure of the column restricted to the two planes; the factor ``x^(k m)`` drops out,
so the law is the same for every bond):

    P(n | m) ∝ x^(-n) W(n) W(m - n),    W(n) = prod_{j=1..n} mob(size (j-1)) / act(j)

with the kernels' tables ``act[n] = L f(n/L)`` and ``mob[u] = g(u/L)``.  Its equilibrium
firing rate is ``c(m) = E[act(n) p_up mob(size (m-n))]`` (up = down), its variance
``V(m) = Var(n)``, and ``c/V`` is the Dirichlet form of the identity over its variance: an
upper bound of the chain's spectral gap (Poincare), equal to it for independent grains (one
grain: c/V = g(0) exactly) and close to it for these log-concave laws.  ``c/V`` is the bond's
relaxation rate used by :mod:`kinetic.acceleration`, which also bounds it by the rate at
which the bond's hops charge a reservoir of a fraction of its grains.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def bond_relaxation_rates(act, mob, size, p_up, p_down, reservoir, out):
    """``out[U] = c / max(V, reservoir * min(m, n_max))`` of a one-species bond holding
    ``m = U // size`` grains, U = 0..2L (``n_max = L // size`` grains fill a plane).

    ``act`` and ``mob`` are one species' rows of the rate tables (length L+1).  Entries are
    0 where the bond cannot relax (no grain, a single possible split, x = 0, or an activity
    that vanishes for a non-empty plane, whose law the formula does not cover).  With
    ``reservoir = 0`` the entry is the relaxation rate c/V of the bond alone; with
    ``reservoir > 0`` it is at most the rate at which the bond's hops charge a reservoir
    holding that fraction of the bond's grains (at most of a plane's capacity) per unit of
    chemical potential (see :mod:`kinetic.acceleration`).
    """
    capacity = act.size - 1
    n_max = capacity // size  # grains one plane can hold
    out[:] = 0.0
    if p_up <= 0.0 or p_down <= 0.0:
        return
    for n in range(1, n_max + 1):
        if act[n] <= 0.0:
            return
    log_w = np.empty(n_max + 1)  # log W(n); -inf beyond the reachable occupancy
    log_w[0] = 0.0
    for n in range(1, n_max + 1):
        m_prev = mob[size * (n - 1)]
        if m_prev > 0.0 and log_w[n - 1] > -np.inf:
            log_w[n] = log_w[n - 1] + math.log(m_prev) - math.log(act[n])
        else:
            log_w[n] = -np.inf
    log_x = math.log(p_up / p_down)
    logp = np.empty(n_max + 1)
    for u in range(out.size):
        m = u // size
        low = max(0, m - n_max)
        high = min(m, n_max)
        if high <= low:
            continue
        top = -np.inf
        for n in range(low, high + 1):
            v = -n * log_x + log_w[n] + log_w[m - n]
            logp[n] = v
            if v > top:
                top = v
        if top == -np.inf:
            continue
        norm = 0.0
        mean = 0.0
        for n in range(low, high + 1):
            d = logp[n] - top
            w = math.exp(d) if d > -80.0 else 0.0  # below 1e-34 of the mode: nothing
            logp[n] = w
            norm += w
            mean += w * n
        mean /= norm
        var = 0.0
        fire = 0.0
        for n in range(low, high + 1):
            w = logp[n] / norm
            var += w * (n - mean) ** 2
            fire += w * act[n] * p_up * mob[size * (m - n)]
        if var > 0.0 and fire > 0.0:
            out[u] = fire / max(var, reservoir * min(m, n_max))
