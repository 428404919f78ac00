"""Exact stationary states: the minimum of the Lyapunov functional at fixed mass.

One species (after paper Eq. (4); physics notes "Stationary states"): detailed balance on
every bond gives ``phi(rho_k) = phi(rho_0) x^k`` with ``phi = f/g``.  ``log phi`` is increasing,
so with ``lambda = log phi(rho_0)`` each plane solves ``log phi(rho_k) = lambda - gamma k`` for a
unique root, found here in the logit variable ``z = log(rho/(1-rho))`` (Newton safeguarded by
bisection for built-in mobilities, bisection otherwise); ``lambda`` is fixed from the mass by
Brent's method.

Several species (paper Eq. (12); bidisperse or hand-built, identity activities, any mobilities
``g_i = g_i(0) h^{s_i}``): ``rho^i_k = c_i x_i^k g_i(u_k)``; each plane solves
``u = sum_i s_i c_i x_i^k g_i(u)`` (increasing left side, decreasing right side) and the
``log c_i`` are fixed from the species' masses by a damped Newton iteration with the exact mass
Jacobian (the mass map is the gradient of a convex function, so its Jacobian is symmetric
positive definite), with nested Brent iterations as a fallback for two species.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import brentq
from scipy.special import expit

from .. import _validate
from ..activity_mobility import FrustratedMobility, Identity
from ..model import Model

__all__ = ["stationary_profile", "step_profile"]

_Z_LOW, _Z_HIGH = -800.0, 80.0


def stationary_profile(model: Model, mass: float | tuple[float, float]) -> np.ndarray:
    """The stationary density profile of ``model`` holding ``mass``.

    Parameters
    ----------
    model : Model
        Any model; x must be > 0 (x = 0 has the step :func:`step_profile` as its limit).
    mass : float or sequence of float
        Total mass ``M = sum_k rho_k`` in planes for one species (0 < M < n_planes); for
        several species one mass per species in grains per plane capacity (the bidisperse
        pair ``(m_small, m_big)``), with occupied volume ``sum_i s_i m_i < n_planes``.

    Returns
    -------
    ndarray, shape (n_species, n_planes)
    """
    if not isinstance(model, Model):
        raise ValueError("model must be a kinetic.Model")
    if np.any(model.x == 0.0):
        raise ValueError("x must be > 0 for a stationary profile; use step_profile for x = 0")
    if model.n_species == 1:
        total = _validate.real(
            "mass", mass, low=0.0, high=model.n_planes, low_open=True, high_open=True
        )
        return _one_species(model, total)[None, :]
    masses = np.asarray(mass, dtype=float)
    if masses.shape != (model.n_species,):
        count = "a pair" if model.n_species == 2 else f"{model.n_species} values"
        raise ValueError(
            f"mass must be {count}, one per species {model.species_names}, for the "
            f"{model.kind} model, got {mass!r}"
        )
    for i, value in enumerate(masses):
        _validate.real(f"mass[{i}]", float(value), low=0.0, low_open=True)
    volume = float(model.sizes @ masses)
    if volume >= model.n_planes:
        raise ValueError(
            f"mass: occupied volume sum_i size_i m_i (m_small + alpha m_big) = {volume:g} must "
            f"be < n_planes = {model.n_planes}"
        )
    return _several_species(model, masses)


def step_profile(model: Model | int, mass: float) -> np.ndarray:
    """The x -> 0 limit theta(M - k): full planes below M, the remainder on plane floor(M).

    Parameters
    ----------
    model : Model or int
        A one-species model, or its number of planes K >= 1.
    mass : float
        The mass M in [0, K] (densities summed over planes).

    Returns
    -------
    ndarray, shape (1, n_planes)
    """
    if isinstance(model, Model):
        if model.n_species != 1:
            raise ValueError(f"model must have one species for step_profile, got {model.n_species}")
        model = model.n_planes
    n_planes = _validate.integer("n_planes", model, minimum=1)
    mass = _validate.real("mass", mass, low=0.0, high=n_planes)
    k = np.arange(n_planes)
    return np.clip(mass - k, 0.0, 1.0)[None, :]


# ------------------------------------------------------------------ one species
def _log_phi_and_slope(model: Model, z: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """``log(f/g)`` at ``rho = expit(z)`` and, for built-in functions, its z-derivative."""
    sp = model.species[0]
    if isinstance(sp.activity, Identity) and isinstance(sp.mobility, FrustratedMobility):
        mob = sp.mobility
        # log f - log g = log rho - log d0 - p log(1-rho) + a/(1-rho), with 1/(1-rho) = 1 + e^z.
        inv_hole = 1.0 + np.exp(np.minimum(z, 700.0))
        log_rho = -np.logaddexp(0.0, -z)
        log_hole = -np.logaddexp(0.0, z)
        value = log_rho - np.log(mob.d0) - mob.power * log_hole + mob.alpha * inv_hole
        rho = expit(z)
        slope = (1.0 - rho) + mob.power * rho + mob.alpha * (inv_hole - 1.0)
        return value, slope
    rho = expit(z)
    with np.errstate(divide="ignore"):
        value = sp.activity.log(rho) - sp.mobility.log(rho)
    return value, None


def _invert_log_phi(model: Model, target: np.ndarray) -> np.ndarray:
    """Solve ``log phi(rho) = target`` per plane; returns rho."""
    lo = np.full(target.shape, _Z_LOW)
    hi = np.full(target.shape, _Z_HIGH)
    z = np.clip(target, _Z_LOW + 1.0, _Z_HIGH - 1.0)
    for _ in range(200):
        value, slope = _log_phi_and_slope(model, z)
        resid = value - target
        lo = np.where(resid < 0, z, lo)
        hi = np.where(resid >= 0, z, hi)
        if slope is not None:
            trial = z - resid / slope
            ok = (trial > lo) & (trial < hi)
            z_new = np.where(ok, trial, 0.5 * (lo + hi))
        else:
            z_new = 0.5 * (lo + hi)
        if np.all(np.abs(z_new - z) <= 1e-15 * np.maximum(1.0, np.abs(z))) or np.all(
            hi - lo <= 1e-15 * np.maximum(1.0, np.abs(z))
        ):
            z = z_new
            break
        z = z_new
    return expit(z)


def _one_species(model: Model, mass: float) -> np.ndarray:
    gamma = float(model.gamma[0])
    k = np.arange(model.n_planes)

    def profile(lam: float) -> np.ndarray:
        return _invert_log_phi(model, lam - gamma * k)

    def excess(lam: float) -> float:
        return float(np.sum(profile(lam))) - mass

    lo, hi = _bracket(excess, start=gamma * mass)
    lam = brentq(excess, lo, hi, xtol=1e-13, rtol=4 * np.finfo(float).eps, maxiter=500)
    return profile(lam)


def _bracket(fun, start: float) -> tuple[float, float]:
    """An interval [lo, hi] with fun(lo) < 0 < fun(hi) for an increasing fun."""
    lo, hi, width = start - 1.0, start + 1.0, 1.0
    for _ in range(200):
        f_lo, f_hi = fun(lo), fun(hi)
        if f_lo < 0.0 < f_hi:
            return lo, hi
        if f_lo >= 0.0:
            lo -= width
        if f_hi <= 0.0:
            hi += width
        width *= 2.0
    raise RuntimeError("could not bracket the Lagrange multiplier of the stationary profile")


# ------------------------------------------------------------------ two species
def _several_species(model: Model, masses: np.ndarray) -> np.ndarray:
    """Newton on the log c_i with the exact mass Jacobian; nested Brent as fallback (S = 2)."""
    solver = _SeveralSpecies(model)
    # The plane at the top of the packing (k ~ occupied volume V) has c_i x_i^V ~ O(1).
    volume = float(model.sizes @ masses)
    log_c = model.gamma * volume + np.log(masses / masses.sum())
    cap = max(2.0, float(np.max(model.gamma)) * model.n_planes / 4)
    rho, jac = solver.profile(log_c, jacobian=True)
    for _ in range(200):
        resid = rho.sum(axis=1) - masses
        if np.all(np.abs(resid) <= 1e-12 * masses):
            return rho
        step = np.linalg.solve(jac, -resid)
        step *= min(1.0, cap / max(np.max(np.abs(step)), 1e-300))
        norm = np.max(np.abs(resid) / masses)
        for _ in range(60):  # backtrack until the relative residual falls
            trial = log_c + step
            rho_t, jac_t = solver.profile(trial, jacobian=True)
            if np.max(np.abs(rho_t.sum(axis=1) - masses) / masses) < norm:
                break
            step *= 0.5
        else:
            # no step reduces the residual: round-off floor (dense, nearly full planes)
            if norm <= 1e-9:
                return rho
            break
        log_c, rho, jac = trial, rho_t, jac_t
    if model.n_species != 2:
        raise RuntimeError(
            f"the stationary profile of {model.n_species} species did not converge (Newton)"
        )
    return solver.nested(masses)


class _SeveralSpecies:
    """Plane-by-plane solution of ``u = sum_i s_i c_i x_i^k g_i(u)`` (paper Eq. (12))."""

    def __init__(self, model: Model):
        self.sizes = model.sizes
        self.log_x = np.log(model.x)
        self.k = np.arange(model.n_planes)
        self.mobs = [s.mobility for s in model.species]

    def _dlog_mobility(self, hole: np.ndarray) -> np.ndarray:
        """d log g_i / du at ``1 - u = hole``."""
        hole = np.maximum(hole, 1e-150)
        return np.stack(
            [
                -(m.power / hole + m.alpha / hole**2)
                if isinstance(m, FrustratedMobility)
                else m.log_derivative(1.0 - hole)
                for m in self.mobs
            ]
        )

    def volume(self, log_c: np.ndarray) -> np.ndarray:
        """logit of the occupied fraction u_k of every plane (safeguarded Newton)."""
        log_a = np.log(self.sizes)[:, None] + log_c[:, None] + self.k * self.log_x[:, None]
        lo = np.full(self.k.shape, _Z_LOW)
        hi = np.full(self.k.shape, _Z_HIGH)
        z = np.zeros(self.k.shape)
        for _ in range(300):
            u = expit(z)
            terms = np.stack([log_a[i] + m.log(u) for i, m in enumerate(self.mobs)])
            log_rhs = np.logaddexp.reduce(terms, axis=0)
            resid = -np.logaddexp(0.0, -z) - log_rhs
            lo = np.where(resid < 0, z, lo)
            hi = np.where(resid >= 0, z, hi)
            with np.errstate(invalid="ignore", over="ignore"):
                weights = np.where(np.isfinite(terms), np.exp(terms - log_rhs), 0.0)
                hole = expit(-z)
                slope = hole - u * hole * np.sum(weights * self._dlog_mobility(hole), axis=0)
                trial = z - resid / slope
            inside = np.isfinite(trial) & (trial > lo) & (trial < hi)
            z_new = np.where(inside, trial, 0.5 * (lo + hi))
            if np.all(np.abs(z_new - z) <= 1e-14 * np.maximum(1.0, np.abs(z))):
                z = z_new
                break
            z = z_new
        return z

    def profile(self, log_c: np.ndarray, jacobian: bool = False):
        z = self.volume(log_c)
        u = expit(z)
        rho = np.stack(
            [np.exp(log_c[i] + self.k * self.log_x[i] + m.log(u)) for i, m in enumerate(self.mobs)]
        )
        if not jacobian:
            return rho
        # d rho_i / d log c_j = rho_i (delta_ij + dlog g_i(u) du/dlog c_j), with
        # du/dlog c_j = s_j rho_j / (1 - sum_i s_i rho_i dlog g_i(u)) from the plane equation.
        dlog = self._dlog_mobility(expit(-z))
        denom = 1.0 - np.sum(self.sizes[:, None] * rho * dlog, axis=0)
        du = self.sizes[:, None] * rho / denom
        jac = np.einsum("ik,jk->ij", rho * dlog, du) + np.diag(rho.sum(axis=1))
        return rho, jac

    def nested(self, masses: np.ndarray) -> np.ndarray:
        """Robust fallback: Brent on log c_s inside Brent on log c_b (both monotone)."""

        def small_excess(log_cs: float, log_cb: float) -> float:
            return float(self.profile(np.array([log_cs, log_cb]))[0].sum()) - masses[0]

        def solve_small(log_cb: float) -> float:
            lo, hi = _bracket(lambda v: small_excess(v, log_cb), start=np.log(masses[0]))
            return brentq(small_excess, lo, hi, args=(log_cb,), xtol=1e-13, maxiter=500)

        def big_excess(log_cb: float) -> float:
            log_cs = solve_small(log_cb)
            return float(self.profile(np.array([log_cs, log_cb]))[1].sum()) - masses[1]

        lo, hi = _bracket(big_excess, start=np.log(masses[1]))
        log_cb = brentq(big_excess, lo, hi, xtol=1e-12, maxiter=500)
        return self.profile(np.array([solve_small(log_cb), log_cb]))
