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
    """``out[U] = c / max(V, reservoir * min(m, n_max))``: :func:`bond_tables` without the
    conductance and capacitance tables."""
    fire = np.zeros(out.size)
    cap = np.zeros(out.size)
    bond_tables(act, mob, size, p_up, p_down, reservoir, out, fire, cap)


@njit(cache=True, nogil=True)
def bond_tables(act, mob, size, p_up, p_down, reservoir, out, fire_out, cap_out):
    """``out[U] = c / max(V, reservoir * min(m, n_max))`` of a one-species bond holding
    ``m = U // size`` grains, U = 0..2L (``n_max = L // size`` grains fill a plane).

    ``act`` and ``mob`` are one species' rows of the rate tables (length L+1).  Entries are
    0 where the bond cannot relax (no grain, a single possible split, x = 0, or an activity
    that vanishes for a non-empty plane, whose law the formula does not cover).  With
    ``reservoir = 0`` the entry is the relaxation rate c/V of the bond alone; with
    ``reservoir > 0`` it is at most the rate at which the bond's hops charge a reservoir
    holding that fraction of the bond's grains (at most of a plane's capacity) per unit of
    chemical potential (see :mod:`kinetic.acceleration`).  ``fire_out[U]`` is the bond's
    equilibrium hop rate ``c`` (its conductance) and ``cap_out[U]`` the variance ``V`` of its
    split (its capacitance), both 0 where ``out`` is 0.
    """
    capacity = act.size - 1
    n_max = capacity // size  # grains one plane can hold
    out[:] = 0.0
    fire_out[:] = 0.0
    cap_out[:] = 0.0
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
            fire_out[u] = fire
            cap_out[u] = var


@njit(cache=True, nogil=True)
def _delay(fire, beyond, lo, hi, per_bond, mu):
    """``sum_k D_k / g_k`` over bonds lo..hi with the conductances ``g_k = min(c_k,
    max(sqrt(mu D_k), per_bond_k))`` (``D_k = beyond[k]``)."""
    total = 0.0
    for b in range(lo, hi + 1):
        g = min(fire[b], max(math.sqrt(mu * beyond[b]), per_bond[b]))
        total += beyond[b] / g
    return total


@njit(cache=True, nogil=True)
def stretch_allowances(rate, fire, cap, age, margin, collective_margin, out):
    """Collective relaxation of runs of scaled bonds in series (:mod:`kinetic.acceleration`).

    ``rate``, ``fire``, ``cap`` (K-1): every bond's relaxation rate ``Lambda`` (with the
    reservoir floor), its conductance ``c`` and the variance ``V`` of its split
    (:func:`bond_tables`), in a reference column; ``age`` and ``margin`` as in the per-bond
    rule, whose factor is ``sigma_k = min(1, margin / (age Lambda_k))``.  ``out[k] >= 1``
    (inf: not scaled) is the allowance of bond k: its factor becomes
    ``min(1, out[k] sigma_k)``.

    Linearised, a maximal run S of consecutive bonds the per-bond rule would scale
    (``age Lambda > margin``) is an RC ladder: resistances ``1/g_k`` (``g_k = s_k c_k``, the
    scaled conductance) between planes of capacitance ``2 V`` (a plane's susceptibility: a
    bond between two equal planes splits with variance half of it).  Driven from one end by
    the slow column, its slowest time constant is at most the Elmore delay of its far end,
    ``T = sum_k D_k / g_k`` with ``D_k`` the capacitance beyond bond k (Elmore 1948;
    Rubinstein, Penfield & Horowitz 1983: ``T`` is the sum of all the ladder's time
    constants).  The far end is a free end where nothing lies beyond the run (the top or
    bottom of the column, or only empty bonds); a run with capacitance on both sides relays
    current between them and also charges the smaller side (the exchange of two capacitors
    through a resistor relaxes with their series capacitance, below the smaller one), with
    either end driving (``D_k`` the larger of the two directions).

    The run is scaled only as far as ``T <= age / collective_margin``.  The conductances
    that meet it with the fewest hops (minimise ``sum g_k`` at fixed ``sum D_k / g_k``:
    Lagrange) are
    ``g_k = sqrt(mu D_k)``, bounded below by the per-bond rule's ``sigma_k c_k`` and above by
    ``c_k`` (unscaled); ``mu`` is found by bisection (to 1e-9 relative) and the allowance is
    ``g_k / (sigma_k c_k)``.  Where even the unscaled run is slower (it is not
    quasi-equilibrated itself) its end bond on the driven side (with both or no free ends:
    the end of smaller ``Lambda``) is left unscaled and the rest tried again, down to
    nothing.
    """
    n = rate.size
    out[:] = np.inf
    per_bond = np.zeros(n)
    for b in range(n):
        if rate[b] > 0.0:
            per_bond[b] = min(1.0, margin / (age * rate[b])) * fire[b]
    beyond = np.zeros(n)
    total = 0.0
    for b in range(n):
        total += 2.0 * cap[b]
    budget = age / collective_margin
    k = 0
    while k < n:
        if not (rate[k] > 0.0 and age * rate[k] > margin):
            k += 1
            continue
        first = k
        while k + 1 < n and rate[k + 1] > 0.0 and age * rate[k + 1] > margin:
            k += 1
        last = k
        k += 1
        lo, hi = first, last
        while lo <= hi:
            below = 0.0
            for b in range(lo):
                below += 2.0 * cap[b]
            inside = 0.0
            for b in range(lo, hi + 1):
                inside += 2.0 * cap[b]
            above = max(0.0, total - inside - below)
            free_bottom = below <= 0.0
            free_top = above <= 0.0
            outer = min(below, above)
            # D_k: driven from below (free top) the capacitance above bond k, from above the
            # capacitance below it, either way the larger
            up = outer
            for b in range(hi, lo - 1, -1):
                up += 2.0 * cap[b]
                beyond[b] = up if not (free_bottom and not free_top) else 0.0
            down = outer
            for b in range(lo, hi + 1):
                down += 2.0 * cap[b]
                if not (free_top and not free_bottom):
                    beyond[b] = max(beyond[b], down)
            mu_high = 0.0  # from this mu on nothing is scaled
            for b in range(lo, hi + 1):
                mu_high = max(mu_high, fire[b] ** 2 / beyond[b])
            if _delay(fire, beyond, lo, hi, per_bond, mu_high) <= budget:
                if _delay(fire, beyond, lo, hi, per_bond, 0.0) <= budget:
                    mu_high = 0.0
                else:
                    mu_low = mu_high * 1e-30
                    while _delay(fire, beyond, lo, hi, per_bond, mu_low) <= budget:
                        mu_low *= 1e-10
                    while mu_high > mu_low * (1.0 + 1e-9):
                        mu = math.sqrt(mu_low * mu_high)
                        if _delay(fire, beyond, lo, hi, per_bond, mu) <= budget:
                            mu_high = mu
                        else:
                            mu_low = mu
                for b in range(lo, hi + 1):
                    g = max(math.sqrt(mu_high * beyond[b]), per_bond[b])
                    if g < fire[b]:
                        out[b] = g / per_bond[b]
                break
            if free_top and not free_bottom:
                lo += 1
            elif free_bottom and not free_top:
                hi -= 1
            elif rate[lo] <= rate[hi]:
                lo += 1
            else:
                hi -= 1


@njit(cache=True, nogil=True)
def mean_field_bond_factors(y, sizes, capacity, sigma, allow, out):
    """The factors of :func:`kinetic._kernels.kmc.bond_factor` on a mean-field column
    (:mod:`kinetic.scaling_error`): ``y`` (K, S) densities, ``sigma`` (S, 2L+1) the stage's
    tables, interpolated linearly in the bond's occupied sites ``U = L (u_k + u_{k+1})``;
    a species counts on a bond holding half a grain of it or more; 1 where none does."""
    n_planes, n_species = y.shape
    top = sigma.shape[1] - 1
    for k in range(n_planes - 1):
        occ = 0.0
        for i in range(n_species):
            occ += sizes[i] * (y[k, i] + y[k + 1, i])
        sites = min(max(capacity * occ, 0.0), float(top))
        j = min(int(sites), top - 1)
        w = sites - j
        best = 0.0
        for i in range(n_species):
            if capacity * (y[k, i] + y[k + 1, i]) >= 0.5:
                s = sigma[i, j] * (1.0 - w) + sigma[i, j + 1] * w
                if s > best:
                    best = s
        if best <= 0.0:
            out[k] = 1.0
        else:
            best *= allow[k]
            out[k] = best if best < 1.0 else 1.0


@njit(cache=True, nogil=True)
def scaled_rate_of_change(act, mob, p_up, p_down, factors, out):
    """Master equation right-hand side (K, S) with the net current across bond k multiplied
    by ``factors[k]``; ``act`` and ``mob`` (K, S) the activities f_i(rho^i_k) and mobilities
    g_i(u_k)."""
    n_planes, n_species = act.shape
    for k in range(n_planes):
        for i in range(n_species):
            out[k, i] = 0.0
    for k in range(n_planes - 1):
        for i in range(n_species):
            net = p_up[i] * act[k, i] * mob[k + 1, i] - p_down[i] * act[k + 1, i] * mob[k, i]
            net *= factors[k]
            out[k, i] -= net
            out[k + 1, i] += net


@njit(cache=True, nogil=True)
def frustrated_bond_derivatives(y, sizes, p_up, p_down, mob, dmob, lower, upper):
    """``lower[i, j, k] = dJ^i_k / d rho^j_k``, ``upper[i, j, k] = dJ^i_k / d rho^j_{k+1}`` of
    the net currents ``J^i_k = p_up rho^i_k g_i(u_{k+1}) - p_down rho^i_{k+1} g_i(u_k)``
    (identity activities; ``mob``, ``dmob`` (K, S) the mobilities and their slopes)."""
    n_planes, n_species = y.shape
    for b in range(n_planes - 1):
        for i in range(n_species):
            for j in range(n_species):
                lo = -p_down[i] * y[b + 1, i] * dmob[b, i] * sizes[j]
                up = p_up[i] * y[b, i] * dmob[b + 1, i] * sizes[j]
                if i == j:
                    lo += p_up[i] * mob[b + 1, i]
                    up -= p_down[i] * mob[b, i]
                lower[i, j, b] = lo
                upper[i, j, b] = up


@njit(cache=True, nogil=True)
def scaled_banded_jacobian(lower, upper, factors, band, ab):
    """The Jacobian of :func:`scaled_rate_of_change` at frozen factors, packed plane-major
    (row ``k S + i``) in LSODA's banded form ``ab[band + r - c, c] = J[r, c]``, from the
    bonds' current derivatives (:func:`frustrated_bond_derivatives`)."""
    n_species = lower.shape[0]
    ab[:, :] = 0.0
    for b in range(lower.shape[2]):
        f = factors[b]
        for i in range(n_species):
            for j in range(n_species):
                lo = lower[i, j, b] * f
                up = upper[i, j, b] * f
                above, below = b * n_species + i, (b + 1) * n_species + i  # rows
                left, right = b * n_species + j, (b + 1) * n_species + j  # columns
                ab[band + below - left, left] += lo  # rho_{b+1}' gains J_b
                ab[band + below - right, right] += up
                ab[band + above - left, left] -= lo  # rho_b' loses it
                ab[band + above - right, right] -= up
