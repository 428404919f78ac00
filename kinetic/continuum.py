"""Continuum limit of the N-planes model (paper Eqs. (19), (20), (21)).

With ``X = eps k`` (up to the half-plane offset explained at the end), ``tau = eps^2 t / 2`` (the
paper prints ``eps^2 k / 2``) and ``p_down - p_up = eps beta / 2``, the master equation (paper Eq.
(16)) of a one-species model tends to the nonlinear drift-diffusion equation

    d_tau u = d_X Phi,   Phi = beta f g + g d_X f - f d_X g = D(u) d_X mu,    (paper Eq. (19))
    D = f g,   mu = beta X - log(g/f)(u) = delta F / delta u,                 (paper Eq. (20))

on the column ``0 <= X <= height``, with the zero-flux (nonlinear Robin) condition ``Phi = 0`` at
the floor and at the lid.  ``-Phi`` is the upward mass flux: gravity (``beta > 0``) pulls mass
toward ``X = 0``.  The free energy

    F[u] = int_0^height (beta u X - S(u)) dX,   S' = log(g/f),

decreases: ``dF/dtau = -int D (d_X mu)^2 dX <= 0`` (paper Eq. (21)), and the stationary states are
``(f/g)(u) = C exp(-beta X)``.

The scheme
----------
Cell-centred finite volumes: ``n_cells`` cells of width ``h = height / n_cells``, centres
``X_j = (j + 1/2) h``, unknowns ``u_j`` (cell averages).  The face flux between cells j and j+1 is

    Phi_{j+1/2} = (a_j - b_j) / h,
    a_j = f(u_{j+1}) g(u_j) exp(+beta h / 2),   b_j = f(u_j) g(u_{j+1}) exp(-beta h / 2),

and ``du_j/dtau = (Phi_{j+1/2} - Phi_{j-1/2}) / h`` with ``Phi_{-1/2} = Phi_{n-1/2} = 0``.
Because ``log(a_j / b_j) = mu_{j+1} - mu_j`` exactly (``mu_j = beta X_j - log(g/f)(u_j)``), this is

    Phi_{j+1/2} = D_{j+1/2} (mu_{j+1} - mu_j) / h,   D_{j+1/2} = (a_j - b_j) / log(a_j / b_j),

a face mobility equal to the *logarithmic mean* of ``a_j`` and ``b_j``.  Both are
``D(u(X_{j+1/2})) (1 + O(h))`` with opposite first-order terms, so ``D_{j+1/2}`` is
``D(u(X_{j+1/2})) (1 + O(h^2))`` and, expanding ``a_j - b_j`` about the face, the flux is a
second-order approximation of ``beta f g + g f_X - f g_X`` (an exponentially fitted,
Scharfetter-Gummel-type flux).  Hence

* the discrete free energy ``F_h = h sum_j (beta u_j X_j - S(u_j))`` (midpoint rule) obeys
  ``dF_h/dtau = -sum_faces h D_{j+1/2} ((mu_{j+1} - mu_j)/h)^2 <= 0`` exactly (summation by parts
  with the zero boundary fluxes): :func:`continuum_dissipation` is this sum;
* the flux vanishes iff ``mu_{j+1} = mu_j``: the scheme's stationary states are exactly the
  continuum stationary profile sampled at the cell centres (:func:`continuum_stationary`);
* no logarithm enters the flux, so empty (u = 0) and full (u = 1) cells are harmless, and
  ``[0, 1]`` is invariant (an empty cell only receives, a full cell only gives);
* the sum of the right-hand side telescopes and every column of the analytic tridiagonal Jacobian
  sums to zero, so BDF/Radau conserve the mass ``h sum_j u_j`` to round-off.

The scheme is the master equation itself, paper Eq. (16) with ``x = exp(-beta h)`` observed at
``t = 2 cosh(beta h / 2) tau / h^2``.  Conversely the discrete model of K planes with
``x = (1 - eps beta/2) / (1 + eps beta/2)`` is, up to O(eps^2) relative changes of gravity
(``log(1/x) = beta eps (1 + O(eps^2))``) and of the time scale, this scheme with ``h = eps``:
plane k is the cell ``[eps k, eps (k + 1)]``, so it sits at ``X = eps (k + 1/2)``; the floor
condition ``J_{-1} = 0`` is the face ``X = 0`` below plane 0 and the lid ``J_{K-1} = 0`` the face
``X = K eps``.  With that identification the discrete profiles approach the PDE at O(eps^2);
with ``X = eps k`` only at O(eps).
"""

from __future__ import annotations

import time as _time
from collections.abc import Callable

import numpy as np
import scipy.sparse as sp
from scipy.integrate import solve_ivp
from scipy.optimize import brentq
from scipy.special import expit

from . import _validate
from .model import Model
from .trajectory import Trajectory

__all__ = [
    "cell_centres",
    "continuum_dissipation",
    "continuum_free_energy",
    "continuum_stationary",
    "solve_continuum",
]

_METHODS = ("BDF", "Radau")
# Gauss-Legendre rule used to turn a callable initial profile into cell averages.
_GAUSS_NODES, _GAUSS_WEIGHTS = np.polynomial.legendre.leggauss(4)


def cell_centres(height: float, n_cells: int) -> np.ndarray:
    """Cell centres ``X_j = (j + 1/2) height / n_cells`` of the finite-volume grid."""
    height = _validate.real("height", height, low=0.0, low_open=True)
    n_cells = _validate.integer("n_cells", n_cells, minimum=3)
    return (np.arange(n_cells) + 0.5) * (height / n_cells)


class _ContinuumScheme:
    """Right-hand side and tridiagonal Jacobian of the semi-discrete scheme (module docstring)."""

    def __init__(self, model: Model, beta: float, height: float, n_cells: int):
        species = model.species[0]
        self.f = species.activity
        self.g = species.mobility
        self.beta = beta
        self.n = n_cells
        self.h = height / n_cells
        self.centres = (np.arange(n_cells) + 0.5) * self.h
        self.e_down = np.exp(0.5 * beta * self.h)
        self.e_up = np.exp(-0.5 * beta * self.h)

    def face_flux(self, u: np.ndarray) -> np.ndarray:
        """``Phi_{j+1/2}`` on the n - 1 interior faces."""
        f, g = self.f(u), self.g(u)
        return (f[1:] * g[:-1] * self.e_down - f[:-1] * g[1:] * self.e_up) / self.h

    def rhs(self, t: float, u: np.ndarray) -> np.ndarray:
        phi = self.face_flux(u)
        out = np.zeros(self.n)
        out[:-1] += phi
        out[1:] -= phi
        return out / self.h

    def jacobian(self, t: float, u: np.ndarray) -> sp.csc_matrix:
        f, g = self.f(u), self.g(u)
        df, dg = self.f.derivative(u), self.g.derivative(u)
        # d Phi_{j+1/2} / d u_j and d Phi_{j+1/2} / d u_{j+1}.
        left = (f[1:] * dg[:-1] * self.e_down - df[:-1] * g[1:] * self.e_up) / self.h
        right = (df[1:] * g[:-1] * self.e_down - f[:-1] * dg[1:] * self.e_up) / self.h
        diag = np.zeros(self.n)
        diag[:-1] += left
        diag[1:] -= right
        # Every column sums to zero: (left_j - right_{j-1}) + right_{j-1} - left_j.
        return sp.diags([-left / self.h, diag / self.h, right / self.h], [-1, 0, 1], format="csc")


def solve_continuum(
    model: Model,
    initial: np.ndarray | Callable[[np.ndarray], np.ndarray],
    times: np.ndarray,
    *,
    beta: float,
    height: float,
    n_cells: int,
    rtol: float = 1e-8,
    atol: float = 1e-12,
    method: str = "BDF",
) -> Trajectory:
    """Integrate the continuum equation (paper Eqs. (19), (20)) from tau = 0.

    Conservative finite volumes with the exponentially fitted face flux of the module docstring
    and zero flux ``Phi = 0`` through the floor ``X = 0`` and the lid ``X = height``; a stiff
    implicit integrator (scipy ``solve_ivp``) with the analytic sparse tridiagonal Jacobian.

    Parameters
    ----------
    model : Model
        A one-species model (monodisperse or general); ``f`` is the species' activity and ``g``
        its mobility.  Bidisperse models are refused.
    initial : array_like, shape (n_cells,) or (1, n_cells), or callable
        Cell averages of u at tau = 0, in [0, 1]; or a vectorised function of X whose cell
        averages are taken by 4-point Gauss-Legendre quadrature on every cell.
    times : array_like
        Strictly increasing observation times tau >= 0 (the continuum time ``eps^2 t / 2``).
    beta : float
        Scaled gravity ``beta = 2 (p_down - p_up) / eps``, any finite real (> 0 pulls mass down).
    height : float
        Column height > 0; the domain is ``0 <= X <= height``.
    n_cells : int
        Number of cells >= 3 (``h = height / n_cells``).
    rtol, atol : float
        Tolerances of the integrator (``atol`` applies to u).
    method : {"BDF", "Radau"}
        Implicit scipy integrator; both use the sparse analytic Jacobian.

    Returns
    -------
    Trajectory
        ``density`` of shape (n_times, 1, n_cells): cell averages, clipped to [0, 1] (the
        largest excursion removed is ``stats["clipped"]``).  ``stats["cell_centres"]`` (and
        ``metadata["cell_centres"]``) hold the X of every cell, for plotting u(X);
        ``stats["mass_error"]`` is the largest relative deviation of ``h sum_j u_j`` from its
        initial value; ``stats`` also holds ``nfev``, ``njev``, ``nlu`` and ``wall_time``.

    Raises
    ------
    ValueError
        For a bidisperse ``model``, ``n_cells < 3``, ``height <= 0``, a non-finite ``beta``, an
        ``initial`` state with NaN or values outside [0, 1], non-increasing ``times``, or an
        unknown ``method``.

    Notes
    -----
    The model's own ``x`` and ``n_planes`` are not used: gravity enters through ``beta`` and
    the grid through ``n_cells``.  To compare with the discrete model of K planes with
    ``p_down - p_up = eps beta / 2`` (``x = (1 - eps beta/2) / (1 + eps beta/2)``), take
    ``height = K eps``, read plane k at the cell centre ``X = eps (k + 1/2)`` (the floor's zero
    flux sits on the face below plane 0, the lid's on the face above plane K-1) and master time
    ``t = 2 tau / eps^2``; the two agree to O(eps^2).  Placing plane k at ``X = eps k`` instead
    shifts the column by half a plane and gives only O(eps).
    """
    _check_model(model)
    beta = _validate.real("beta", beta)
    height = _validate.real("height", height, low=0.0, low_open=True)
    n_cells = _validate.integer("n_cells", n_cells, minimum=3)
    obs = _validate.times("times", times)
    rtol = _validate.real("rtol", rtol, low=0.0, low_open=True, high=1.0)
    atol = _validate.real("atol", atol, low=0.0, low_open=True)
    if method not in _METHODS:
        raise ValueError(f"method must be one of {_METHODS}, got {method!r}")
    scheme = _ContinuumScheme(model, beta, height, n_cells)
    u0 = _initial_state(initial, scheme.centres, scheme.h)

    start = _time.perf_counter()
    out = np.full((obs.size, 1, n_cells), np.nan)
    status, nfev, njev, nlu = "success", 0, 0, 0
    code = Trajectory.STATUS_SUCCESS
    if obs[-1] == 0.0:
        out[0, 0] = u0
    else:
        result = solve_ivp(
            scheme.rhs,
            (0.0, obs[-1]),
            u0,
            method=method,
            t_eval=obs,
            rtol=rtol,
            atol=atol,
            jac=scheme.jacobian,
        )
        nfev, njev, nlu = result.nfev, result.njev, result.nlu
        got = result.y.shape[1]
        out[:got, 0, :] = result.y.T
        if not result.success:
            last = result.t[-1] if result.t.size else 0.0
            status = f"failed at tau = {last:.6g}: {result.message}"
            code = Trajectory.STATUS_FAILED

    done = np.isfinite(out[:, 0, 0])
    with np.errstate(invalid="ignore"):
        below = float(np.nanmax(-out, initial=0.0))
        above = float(np.nanmax(out - 1.0, initial=0.0))
    np.clip(out, 0.0, 1.0, out=out)
    mass0 = scheme.h * float(np.sum(u0))
    masses = scheme.h * out[done, 0, :].sum(axis=-1)
    mass_error = float(np.max(np.abs(masses - mass0), initial=0.0)) / max(mass0, 1e-300)

    metadata = {
        "solver": "continuum",
        "model": model.describe(),
        "beta": beta,
        "height": height,
        "n_cells": n_cells,
        "cell_centres": scheme.centres.tolist(),
        "rtol": rtol,
        "atol": atol,
        "method": method,
        "scheme": "finite volume, log-mean face mobility (exponentially fitted flux), Phi = 0 "
        "at X = 0 and X = height",
    }
    stats = {
        "nfev": nfev,
        "njev": njev,
        "nlu": nlu,
        "wall_time": _time.perf_counter() - start,
        "mass_error": mass_error,
        "clipped": max(0.0, below, above),
        "clipped_below": max(0.0, below),
        "clipped_above": max(0.0, above),
        "cell_centres": scheme.centres.copy(),
    }
    return Trajectory(
        obs, out, model.species_names, status, metadata, stats=stats, status_code=code
    )


def continuum_free_energy(
    model: Model, u: np.ndarray, *, beta: float, height: float
) -> float | np.ndarray:
    """Free energy ``F[u] = int (beta u X - S(u)) dX`` (paper Eq. (20)) on the scheme's grid.

    The midpoint rule on the cell centres, ``F_h = h sum_j (beta u_j X_j - S(u_j))``, is the
    functional that the semi-discrete scheme dissipates exactly (see
    :func:`continuum_dissipation`).  ``S`` is ``model.entropy`` (``S' = log(g/f)``, ``S(0) = 0``).

    Parameters
    ----------
    model : Model
        A one-species model.
    u : array_like, shape (n_cells,), (1, n_cells), (n_times, n_cells) or (..., 1, n_cells)
        Cell values in [0, 1]; a length-1 axis -2 is the species axis (as in
        :func:`kinetic.free_energy`), so a :attr:`Trajectory.density` gives one value per time.
    beta, height : float
        As in :func:`solve_continuum`; ``n_cells`` is ``u.shape[-1]``.

    Returns
    -------
    float or ndarray
        A float for a single profile, else an array of the leading shape.
    """
    _check_model(model)
    beta = _validate.real("beta", beta)
    height = _validate.real("height", height, low=0.0, low_open=True)
    profile = _profile(u)
    n = profile.shape[-1]
    h = height / n
    centres = (np.arange(n) + 0.5) * h
    entropy = model.entropy(profile[..., None, :])
    value = h * np.sum(beta * profile * centres - entropy, axis=-1)
    return float(value) if np.ndim(value) == 0 else value


def continuum_dissipation(
    model: Model, u: np.ndarray, *, beta: float, height: float
) -> float | np.ndarray:
    """``dF/dtau = -int D (d_X mu)^2 dX`` (paper Eq. (21)) as the scheme dissipates it, exactly.

    With ``a_j, b_j`` of the module docstring and ``mu_{j+1} - mu_j = log(a_j / b_j)``,

        dF_h/dtau = -sum_j h D_{j+1/2} ((mu_{j+1} - mu_j)/h)^2
                  = -sum_j (a_j - b_j) log(a_j / b_j) / h,

    with the logarithmic-mean face mobility ``D_{j+1/2} = (a_j - b_j) / log(a_j / b_j)``.  This is
    the exact time derivative of :func:`continuum_free_energy` along the semi-discrete solution;
    it is ``-inf`` where an empty cell borders a non-empty one (infinite entropy production).

    Parameters
    ----------
    model : Model
        A one-species model.
    u : array_like, shape (n_cells,), (1, n_cells), (n_times, n_cells) or (..., 1, n_cells)
        Cell values in [0, 1], as in :func:`continuum_free_energy`.
    beta, height : float
        As in :func:`solve_continuum`; ``n_cells`` is ``u.shape[-1]``.

    Returns
    -------
    float or ndarray
        ``<= 0``; a float for a single profile, else an array of the leading shape.
    """
    _check_model(model)
    beta = _validate.real("beta", beta)
    height = _validate.real("height", height, low=0.0, low_open=True)
    profile = _profile(u)
    h = height / profile.shape[-1]
    species = model.species[0]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        log_f = species.activity.log(profile)
        log_g = species.mobility.log(profile)
        log_a = log_f[..., 1:] + log_g[..., :-1] + 0.5 * beta * h
        log_b = log_f[..., :-1] + log_g[..., 1:] - 0.5 * beta * h
        a, b = np.exp(log_a), np.exp(log_b)
        terms = np.where(a == b, 0.0, (a - b) * (log_a - log_b))
    value = -np.sum(terms, axis=-1) / h
    return float(value) if np.ndim(value) == 0 else value


def continuum_stationary(
    model: Model, mass: float, *, beta: float, height: float, n_cells: int
) -> np.ndarray:
    """Stationary profile ``(f/g)(u(X)) = C exp(-beta X)`` at the cell centres.

    ``log C`` is fixed by the 1-D root finding (Brent) of ``h sum_j u_j = mass``, the scheme's
    own (midpoint) mass; on every cell ``log(f/g)(u) = log C - beta X_j`` is inverted by
    bisection in the logit variable ``z = log(u/(1-u))`` (``log(f/g)`` is increasing from
    -inf at u = 0 to +inf at u = 1).  This is the exact stationary state of the semi-discrete
    scheme, so :func:`solve_continuum` converges to it as tau -> infinity; it differs from the
    PDE profile of the same *integral* mass by O(h^2).

    Parameters
    ----------
    model : Model
        A one-species model.
    mass : float
        ``int u dX`` in [0, height].
    beta, height, n_cells : float, float, int
        As in :func:`solve_continuum`.

    Returns
    -------
    ndarray, shape (1, n_cells)
        Like :func:`kinetic.stationary_profile` and :attr:`Trajectory.final`: (species, cells).
    """
    _check_model(model)
    beta = _validate.real("beta", beta)
    height = _validate.real("height", height, low=0.0, low_open=True)
    n_cells = _validate.integer("n_cells", n_cells, minimum=3)
    mass = _validate.real("mass", mass, low=0.0, high=height)
    h = height / n_cells
    centres = (np.arange(n_cells) + 0.5) * h
    if mass == 0.0:
        return np.zeros((1, n_cells))
    if mass == height:
        return np.ones((1, n_cells))
    species = model.species[0]

    def log_ratio(s):
        with np.errstate(divide="ignore", invalid="ignore"):
            return species.activity.log(s) - species.mobility.log(s)

    def profile(log_c):
        return _invert_increasing(log_ratio, log_c - beta * centres)[None, :]

    def excess(log_c):
        return h * float(np.sum(profile(log_c))) - mass

    # With log C - beta X_j <= log(f/g)(mass/height) on every cell, all u_j <= mass/height.
    pivot = float(log_ratio(np.array(mass / height)))
    lo = pivot + float(np.min(beta * centres))
    hi = pivot + float(np.max(beta * centres))
    f_lo, f_hi = excess(lo), excess(hi)
    if f_lo >= 0.0:
        return profile(lo)
    if f_hi <= 0.0:
        return profile(hi)
    log_c = brentq(excess, lo, hi, xtol=1e-14, rtol=4 * np.finfo(float).eps, maxiter=500)
    return profile(log_c)


# --------------------------------------------------------------------------- helpers
def _check_model(model: object) -> None:
    if not isinstance(model, Model):
        raise ValueError("model must be a kinetic.Model")
    if model.n_species != 1:
        raise ValueError(
            f"model must have one species (monodisperse or general) for the continuum limit, "
            f"got {model.n_species} species ({model.kind})"
        )


def _initial_state(initial: object, centres: np.ndarray, h: float) -> np.ndarray:
    n = centres.size
    if callable(initial):
        points = centres[:, None] + 0.5 * h * _GAUSS_NODES[None, :]
        try:
            values = np.broadcast_to(np.asarray(initial(points), dtype=float), points.shape)
        except Exception as exc:  # a user function that cannot take an array
            raise ValueError(
                f"initial must be cell values or a vectorised function of X: {exc}"
            ) from exc
        if not np.all(np.isfinite(values)) or np.any(values < 0.0) or np.any(values > 1.0):
            raise ValueError("initial must take values in [0, 1] (finite, no NaN) on [0, height]")
        u0 = 0.5 * values @ _GAUSS_WEIGHTS
    else:
        u0 = np.array(initial, dtype=float)
        if u0.ndim == 2 and u0.shape[0] == 1:
            u0 = u0[0]
        if u0.shape != (n,):
            raise ValueError(
                f"initial must have shape (n_cells,) or (1, n_cells) with n_cells = {n}, "
                f"got {np.shape(initial)}"
            )
        if not np.all(np.isfinite(u0)):
            raise ValueError("initial must be finite (no NaN or inf)")
        if np.any(u0 < 0.0) or np.any(u0 > 1.0):
            raise ValueError("initial must be in [0, 1] on every cell")
    return np.clip(u0, 0.0, 1.0)


def _profile(u: object) -> np.ndarray:
    """Cell values with the species axis dropped: (n,), (1, n), (T, n) or (..., 1, n) -> (..., n).

    The rule of :func:`kinetic.free_energy`: a length-1 axis -2 is the species axis, any other
    leading axes are kept.
    """
    arr = np.asarray(u, dtype=float)
    if arr.ndim >= 2 and arr.shape[-2] == 1:
        arr = arr[..., 0, :]
    if arr.ndim < 1 or arr.shape[-1] < 3:
        raise ValueError(f"u must hold at least 3 cells on its last axis, got shape {arr.shape}")
    with np.errstate(invalid="ignore"):
        if np.any(arr < 0.0) or np.any(arr > 1.0):
            raise ValueError("u must be in [0, 1] on every cell")
    return arr


def _invert_increasing(fun: Callable, target: np.ndarray) -> np.ndarray:
    """Solve ``fun(expit(z)) = target`` elementwise by bisection in z; return ``expit(z)``.

    ``fun`` is increasing on [0, 1] from -inf to +inf.  The bracket [-750, 40] maps to
    u = 0 (expit underflows) and u = 1 (expit rounds to 1), so it holds any finite target.
    Bisection runs until the bracket is two adjacent doubles.
    """
    target = np.asarray(target, dtype=float)
    lo = np.full(target.shape, -750.0)
    hi = np.full(target.shape, 40.0)
    for _ in range(1100):
        mid = 0.5 * (lo + hi)
        active = (mid > lo) & (mid < hi)
        if not np.any(active):
            break
        below = fun(expit(mid)) < target
        lo = np.where(active & below, mid, lo)
        hi = np.where(active & ~below, mid, hi)
    return expit(0.5 * (lo + hi))
