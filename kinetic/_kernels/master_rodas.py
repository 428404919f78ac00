"""Rosenbrock integrator (RODAS4) for the master equation with built-in mobilities.

The right-hand side is the flux form of the N-planes master equation (paper Eqs. (1), (9))
with identity activities and frustrated mobilities ``g_i(u) = d0_i (1-u)^p_i exp(-a_i/(1-u))``.
The Jacobian is block tridiagonal (S x S blocks, S species) and is factorised by block
Thomas elimination.  The stage equations ``(I/(h gamma) - J) k_i = f(...) + sum_j C_ij k_j / h``
preserve every linear invariant with zero column sums of J, so each species' mass is conserved
to round-off.

Method: RODAS4, E. Hairer and G. Wanner, *Solving Ordinary Differential Equations II*, 2nd ed.
(Springer 1996), Sec. VI.4: 6 stages, order 4 with an embedded order-3 error estimate,
L-stable and stiffly accurate.  Autonomous form (the protocol makes x piecewise constant).
"""

from __future__ import annotations

import numpy as np
from numba import njit

GAMMA = 0.25
# Transformed coefficients a_ij (stage arguments) and C_ij (stage couplings), Hairer-Wanner.
A21 = 1.544
A31, A32 = 0.9466785280815826, 0.2557011698983284
A41, A42, A43 = 3.314825187068521, 2.896124015972201, 0.9986419139977817
A51, A52, A53, A54 = 1.221224509226641, 6.019134481288629, 12.53708332932087, -0.6878860361058950
C21 = -5.6688
C31, C32 = -2.430093356833875, -0.2063599157091915
C41, C42, C43 = -0.1073529058151375, -9.594562251023355, -20.47028614809616
C51, C52, C53, C54 = 7.496443313967647, -10.24680431464352, -33.99990352819905, 11.70890893206160
C61, C62, C63 = 8.083246795921522, -7.981132988064893, -31.52159432874371
C64, C65 = 16.31930543123136, -6.058818238834054

OK, MAX_STEPS, STEP_UNDERFLOW, NOT_FINITE = 0, 1, 2, 3


@njit(cache=True)
def mobilities(y, sizes, log_d0, alpha, power, mob, dmob):
    """g_i(u_k) and g_i'(u_k) for every plane k and species i (u clipped to [0, 1])."""
    n_planes, n_species = y.shape
    for k in range(n_planes):
        u = 0.0
        for i in range(n_species):
            u += sizes[i] * y[k, i]
        if u < 0.0:
            u = 0.0
        hole = 1.0 - u
        for i in range(n_species):
            if hole <= 0.0:
                mob[k, i] = 0.0
                dmob[k, i] = 0.0
            else:
                if power[i] == 1.0:
                    g = hole * np.exp(log_d0[i] - alpha[i] / hole)
                else:
                    g = np.exp(log_d0[i] + power[i] * np.log(hole) - alpha[i] / hole)
                mob[k, i] = g
                dmob[k, i] = -g * (power[i] / hole + alpha[i] / (hole * hole))


@njit(cache=True)
def rate_of_change(y, sizes, p_up, p_down, log_d0, alpha, power, mob, dmob, out):
    """out = d y/dt; y and out have shape (n_planes, n_species)."""
    n_planes, n_species = y.shape
    mobilities(y, sizes, log_d0, alpha, power, mob, dmob)
    for i in range(n_species):
        out[0, i] = 0.0
    for k in range(n_planes - 1):
        for i in range(n_species):
            net = p_up[i] * y[k, i] * mob[k + 1, i] - p_down[i] * y[k + 1, i] * mob[k, i]
            out[k, i] -= net
            out[k + 1, i] = net


@njit(cache=True)
def _invert_small(work, out):
    """out = inverse of the small square matrix ``work`` (Gauss-Jordan, partial pivoting).

    ``work`` is destroyed.
    """
    n = work.shape[0]
    for r in range(n):
        for c in range(n):
            out[r, c] = 1.0 if r == c else 0.0
    for c in range(n):
        pivot = c
        for r in range(c + 1, n):
            if abs(work[r, c]) > abs(work[pivot, c]):
                pivot = r
        if pivot != c:
            for q in range(n):
                work[c, q], work[pivot, q] = work[pivot, q], work[c, q]
                out[c, q], out[pivot, q] = out[pivot, q], out[c, q]
        inv = 1.0 / work[c, c]
        for q in range(n):
            work[c, q] *= inv
            out[c, q] *= inv
        for r in range(n):
            if r != c:
                factor = work[r, c]
                if factor != 0.0:
                    for q in range(n):
                        work[r, q] -= factor * work[c, q]
                        out[r, q] -= factor * out[c, q]


@njit(cache=True)
def factorise(y, sizes, p_up, p_down, mob, dmob, shift, sub, dinv, sup, lfac):
    """Block-Thomas factors of W = shift*I - J at state y (mob, dmob already evaluated at y).

    ``sub[m]`` and ``sup[m]`` are the blocks (m, m-1) and (m, m+1) of W, ``dinv[m]`` the
    inverted pivot blocks and ``lfac[m] = sub[m] @ dinv[m-1]``.
    """
    n_planes, n_species = y.shape
    if n_species == 1:
        _factorise_scalar(y, p_up[0], p_down[0], mob, dmob, shift, sub, dinv, sup, lfac)
        return
    diag = np.zeros((n_species, n_species))
    tmp = np.zeros((n_species, n_species))
    for m in range(n_planes):
        for i in range(n_species):
            for j in range(n_species):
                diag[i, j] = shift if i == j else 0.0
                sub[m, i, j] = 0.0
                sup[m, i, j] = 0.0
        for i in range(n_species):
            for j in range(n_species):
                kron = 1.0 if i == j else 0.0
                if m >= 1:
                    # bond (m-1, m): lower-plane and upper-plane derivatives of J^i_{m-1}
                    low = (
                        kron * p_up[i] * mob[m, i] - p_down[i] * y[m, i] * dmob[m - 1, i] * sizes[j]
                    )
                    up = (
                        p_up[i] * y[m - 1, i] * dmob[m, i] * sizes[j]
                        - kron * p_down[i] * mob[m - 1, i]
                    )
                    sub[m, i, j] = -low
                    diag[i, j] -= up
                if m <= n_planes - 2:
                    low = (
                        kron * p_up[i] * mob[m + 1, i]
                        - p_down[i] * y[m + 1, i] * dmob[m, i] * sizes[j]
                    )
                    up = (
                        p_up[i] * y[m, i] * dmob[m + 1, i] * sizes[j] - kron * p_down[i] * mob[m, i]
                    )
                    diag[i, j] += low
                    sup[m, i, j] = up
        if m >= 1:
            # lfac[m] = sub[m] dinv[m-1];  diag -= lfac[m] sup[m-1]
            for i in range(n_species):
                for j in range(n_species):
                    acc = 0.0
                    for q in range(n_species):
                        acc += sub[m, i, q] * dinv[m - 1, q, j]
                    lfac[m, i, j] = acc
            for i in range(n_species):
                for j in range(n_species):
                    acc = 0.0
                    for q in range(n_species):
                        acc += lfac[m, i, q] * sup[m - 1, q, j]
                    diag[i, j] -= acc
        _invert_small(diag, tmp)
        dinv[m] = tmp


@njit(cache=True)
def _factorise_scalar(y, p_up, p_down, mob, dmob, shift, sub, dinv, sup, lfac):
    """One species: the tridiagonal special case of :func:`factorise`."""
    n_planes = y.shape[0]
    for m in range(n_planes):
        diag = shift
        if m >= 1:
            low = p_up * mob[m, 0] - p_down * y[m, 0] * dmob[m - 1, 0]
            up = p_up * y[m - 1, 0] * dmob[m, 0] - p_down * mob[m - 1, 0]
            sub[m, 0, 0] = -low
            diag -= up
        if m <= n_planes - 2:
            low = p_up * mob[m + 1, 0] - p_down * y[m + 1, 0] * dmob[m, 0]
            up = p_up * y[m, 0] * dmob[m + 1, 0] - p_down * mob[m, 0]
            diag += low
            sup[m, 0, 0] = up
        if m >= 1:
            lfac[m, 0, 0] = sub[m, 0, 0] * dinv[m - 1, 0, 0]
            diag -= lfac[m, 0, 0] * sup[m - 1, 0, 0]
        dinv[m, 0, 0] = 1.0 / diag


@njit(cache=True)
def _solve_scalar(dinv, sup, lfac, rhs):
    n_planes = rhs.shape[0]
    for m in range(1, n_planes):
        rhs[m, 0] -= lfac[m, 0, 0] * rhs[m - 1, 0]
    rhs[n_planes - 1, 0] *= dinv[n_planes - 1, 0, 0]
    for m in range(n_planes - 2, -1, -1):
        rhs[m, 0] = dinv[m, 0, 0] * (rhs[m, 0] - sup[m, 0, 0] * rhs[m + 1, 0])


@njit(cache=True)
def solve(dinv, sup, lfac, rhs):
    """Overwrite rhs (n_planes, n_species) with W^{-1} rhs using the block-Thomas factors."""
    n_planes, n_species = rhs.shape
    if n_species == 1:
        _solve_scalar(dinv, sup, lfac, rhs)
        return
    tmp = np.zeros(n_species)
    for m in range(1, n_planes):
        for i in range(n_species):
            acc = 0.0
            for q in range(n_species):
                acc += lfac[m, i, q] * rhs[m - 1, q]
            tmp[i] = acc
        for i in range(n_species):
            rhs[m, i] -= tmp[i]
    for m in range(n_planes - 1, -1, -1):
        if m < n_planes - 1:
            for i in range(n_species):
                acc = 0.0
                for q in range(n_species):
                    acc += sup[m, i, q] * rhs[m + 1, q]
                tmp[i] = rhs[m, i] - acc
        else:
            for i in range(n_species):
                tmp[i] = rhs[m, i]
        for i in range(n_species):
            acc = 0.0
            for q in range(n_species):
                acc += dinv[m, i, q] * tmp[q]
            rhs[m, i] = acc


@njit(cache=True)
def integrate(
    y,
    t,
    t_end,
    obs_times,
    obs_out,
    obs_index,
    sizes,
    p_up,
    p_down,
    log_d0,
    alpha,
    power,
    rtol,
    atol,
    h,
    max_steps,
    counters,
):
    """Advance y (n_planes, n_species) from t to t_end with RODAS4 and adaptive steps.

    Steps land exactly on every observation time in (t, t_end]; the state there is copied to
    ``obs_out[obs_index]`` and ``obs_index`` advances.  Returns ``(status, obs_index, h)`` with
    h the step size proposed for the next call.  ``counters`` accumulates accepted steps,
    rejected steps and right-hand-side evaluations.
    """
    n_planes, n_species = y.shape
    mob = np.empty((n_planes, n_species))
    dmob = np.empty((n_planes, n_species))
    sub = np.empty((n_planes, n_species, n_species))
    sup = np.empty((n_planes, n_species, n_species))
    dinv = np.empty((n_planes, n_species, n_species))
    lfac = np.zeros((n_planes, n_species, n_species))
    f0 = np.empty((n_planes, n_species))
    k1 = np.empty_like(f0)
    k2 = np.empty_like(f0)
    k3 = np.empty_like(f0)
    k4 = np.empty_like(f0)
    k5 = np.empty_like(f0)
    k6 = np.empty_like(f0)
    stage = np.empty_like(f0)
    ynew = np.empty_like(f0)
    n_obs = obs_times.size
    steps = 0
    while t < t_end:
        if steps >= max_steps:
            return MAX_STEPS, obs_index, h
        target = t_end
        if obs_index < n_obs and obs_times[obs_index] < target:
            target = obs_times[obs_index]
        h_try = h
        landing = False
        if t + h_try >= target or (target - t - h_try) <= 1e-3 * h_try:
            h_try = target - t
            landing = True
        if h_try <= 1e-300 or t + h_try == t:
            return STEP_UNDERFLOW, obs_index, h
        rate_of_change(y, sizes, p_up, p_down, log_d0, alpha, power, mob, dmob, f0)
        factorise(y, sizes, p_up, p_down, mob, dmob, 1.0 / (h_try * GAMMA), sub, dinv, sup, lfac)
        inv_h = 1.0 / h_try
        # stage 1
        k1[:, :] = f0
        solve(dinv, sup, lfac, k1)
        # stage 2
        for k in range(n_planes):
            for i in range(n_species):
                stage[k, i] = y[k, i] + A21 * k1[k, i]
        rate_of_change(stage, sizes, p_up, p_down, log_d0, alpha, power, mob, dmob, k2)
        for k in range(n_planes):
            for i in range(n_species):
                k2[k, i] += C21 * k1[k, i] * inv_h
        solve(dinv, sup, lfac, k2)
        # stage 3
        for k in range(n_planes):
            for i in range(n_species):
                stage[k, i] = y[k, i] + A31 * k1[k, i] + A32 * k2[k, i]
        rate_of_change(stage, sizes, p_up, p_down, log_d0, alpha, power, mob, dmob, k3)
        for k in range(n_planes):
            for i in range(n_species):
                k3[k, i] += (C31 * k1[k, i] + C32 * k2[k, i]) * inv_h
        solve(dinv, sup, lfac, k3)
        # stage 4
        for k in range(n_planes):
            for i in range(n_species):
                stage[k, i] = y[k, i] + A41 * k1[k, i] + A42 * k2[k, i] + A43 * k3[k, i]
        rate_of_change(stage, sizes, p_up, p_down, log_d0, alpha, power, mob, dmob, k4)
        for k in range(n_planes):
            for i in range(n_species):
                k4[k, i] += (C41 * k1[k, i] + C42 * k2[k, i] + C43 * k3[k, i]) * inv_h
        solve(dinv, sup, lfac, k4)
        # stage 5
        for k in range(n_planes):
            for i in range(n_species):
                stage[k, i] = (
                    y[k, i] + A51 * k1[k, i] + A52 * k2[k, i] + A53 * k3[k, i] + A54 * k4[k, i]
                )
        rate_of_change(stage, sizes, p_up, p_down, log_d0, alpha, power, mob, dmob, k5)
        for k in range(n_planes):
            for i in range(n_species):
                k5[k, i] += (
                    C51 * k1[k, i] + C52 * k2[k, i] + C53 * k3[k, i] + C54 * k4[k, i]
                ) * inv_h
        solve(dinv, sup, lfac, k5)
        # stage 6 (stiffly accurate: the stage-6 argument is the embedded solution)
        for k in range(n_planes):
            for i in range(n_species):
                stage[k, i] += k5[k, i]
        rate_of_change(stage, sizes, p_up, p_down, log_d0, alpha, power, mob, dmob, k6)
        for k in range(n_planes):
            for i in range(n_species):
                k6[k, i] += (
                    C61 * k1[k, i]
                    + C62 * k2[k, i]
                    + C63 * k3[k, i]
                    + C64 * k4[k, i]
                    + C65 * k5[k, i]
                ) * inv_h
        solve(dinv, sup, lfac, k6)
        counters[2] += 6
        err = 0.0
        for k in range(n_planes):
            for i in range(n_species):
                ynew[k, i] = stage[k, i] + k6[k, i]
                scale = atol + rtol * max(abs(y[k, i]), abs(ynew[k, i]))
                ratio = k6[k, i] / scale
                err += ratio * ratio
        err = np.sqrt(err / (n_planes * n_species))
        steps += 1
        if not np.isfinite(err):
            counters[1] += 1
            h = 0.2 * h_try
            continue
        fac = 0.9 * err ** (-0.25) if err > 0.0 else 6.0
        fac = min(6.0, max(0.2, fac))
        if err <= 1.0:
            counters[0] += 1
            y[:, :] = ynew
            t = target if landing else t + h_try
            h_new = h_try * fac
            # a step shortened to land on an output does not shrink the next one
            h = max(h_new, h) if landing else h_new
            if obs_index < n_obs and t == obs_times[obs_index]:
                obs_out[obs_index] = y
                obs_index += 1
        else:
            counters[1] += 1
            h = h_try * fac
    return OK, obs_index, h
