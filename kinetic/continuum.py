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

decreases: ``dF/dtau = int mu d_tau u dX = -int D (d_X mu)^2 dX <= 0`` (paper Eqs. (21), (22),
after an integration by parts that the zero flux at both ends makes exact; the paper's Eq. (22)
prints ``-D (dF/du)^2``, without the integral and the ``d_X``), and the stationary states are
``(f/g)(u) = C exp(-beta X)``.  The equation is a gradient flow of F with mobility D: S and beta
alone fix the stationary state, D only how fast it is reached (the paper's conclusion).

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
import warnings
from collections.abc import Callable

import numpy as np
import scipy.sparse as sp
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicSpline
from scipy.optimize import brentq
from scipy.special import expit

from . import _validate
from .model import Model
from .solver_stats import ContinuumStats
from .trajectory import Trajectory

__all__ = [
    "cell_centres",
    "continuum_dissipation",
    "continuum_free_energy",
    "continuum_on_planes",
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
    eps: float | None = None,
    beta: float | None = None,
    height: float | None = None,
    n_cells: int | None = None,
    time_unit: str | None = None,
    rtol: float = 1e-8,
    atol: float = 1e-12,
    method: str = "BDF",
) -> Trajectory:
    """Integrate the continuum equation (paper Eqs. (19), (20)) from time 0.

    Conservative finite volumes with the exponentially fitted face flux of the module docstring
    and zero flux ``Phi = 0`` through the floor ``X = 0`` and the lid ``X = height``; a stiff
    implicit integrator (scipy ``solve_ivp``) with the analytic sparse tridiagonal Jacobian.

    Two parameterisations, exclusive:

    * ``eps`` (the continuum limit of a discrete model): ``model``'s ``x`` and ``n_planes`` fix
      ``beta = (2/eps) (1 - x)/(1 + x)`` (i.e. ``p_down - p_up = eps beta / 2``) and
      ``height = eps n_planes``; the equation is integrated in ``tau = eps^2 t / 2``.
      :func:`continuum_on_planes` then reads the result at the planes' ``X = eps (k + 1/2)``,
      comparable with ``solve_master(model, ...).density``;
    * ``beta`` and ``height`` (the PDE on its own): ``model`` supplies only f and g.

    One time variable per call, named by ``time_unit`` and recorded in the result's
    ``metadata["time_unit"]``: ``times`` (given and returned) are the discrete model's time t
    (one move attempt per grain, as in :func:`kinetic.solve_master`) with ``time_unit="t"``,
    the default with ``eps``; the continuum time tau with ``time_unit="tau"``, the default and
    the only choice without ``eps`` (no plane spacing relates tau to a t).  Either way the
    continuum time of row i is ``metadata["tau_scale"] * times[i]``.

    Parameters
    ----------
    model : Model
        A one-species model (monodisperse or general); ``f`` is the species' activity and ``g``
        its mobility.  Bidisperse models are refused.  With ``eps``, its ``x`` must be > 0
        (``eps beta / 2 = (1 - x)/(1 + x) < 1``).
    initial : array_like, shape (n_cells,) or (1, n_cells), or callable
        Cell averages of u at time 0, in [0, 1]; or a vectorised function of X whose cell
        averages are taken by 4-point Gauss-Legendre quadrature on every cell.  To start from
        the discrete model's plane densities (``solve_master``'s ``initial``), pass
        ``n_cells=n_planes``: one cell per plane.
    times : array_like
        Strictly increasing observation times >= 0, in ``time_unit``.
    eps : float, optional
        Plane spacing > 0 of the discrete model that ``model`` describes.
    beta : float, optional
        Scaled gravity ``beta = 2 (p_down - p_up) / eps``, any finite real (> 0 pulls mass
        down); only without ``eps``.
    height : float, optional
        Column height > 0; the domain is ``0 <= X <= height``; only without ``eps``.
    n_cells : int, optional
        Number of cells >= 3 (``h = height / n_cells``); required without ``eps``.  With
        ``eps`` the default is ``5 n_planes``: an odd multiple of ``n_planes``, so every plane's
        ``X = eps (k + 1/2)`` is a cell centre, and the grid error (O((eps/5)^2)) is small next
        to the O(eps^2) distance between the discrete model and the PDE.
    time_unit : {"t", "tau"}, optional
        The time of ``times``: ``"t"``, the discrete model's (only with ``eps``; its default),
        or ``"tau"``, the continuum equation's (the default without ``eps``).
    rtol, atol : float
        Tolerances of the integrator (``atol`` applies to u).
    method : {"BDF", "Radau"}
        Implicit scipy integrator; both use the sparse analytic Jacobian.

    Returns
    -------
    Trajectory
        ``times`` as given, in ``metadata["time_unit"]``; ``density`` of shape
        (n_times, 1, n_cells): cell averages, clipped to [0, 1] (the largest excursion removed
        is ``stats["clipped"]``); ``coordinates`` holds the cell centres X, for plotting u(X).
        ``status`` is ``"success"`` or ``"failed at t = ...: <integrator message>"`` (``tau =``
        with ``time_unit="tau"``; later rows are NaN).  ``metadata`` holds ``beta``,
        ``height``, ``n_cells``, ``eps`` (``None`` without it), ``time_unit`` and
        ``tau_scale``: the continuum time of every row is ``tau = tau_scale * times``
        (``eps^2 / 2`` for times in t, 1 for times in tau).
        ``stats["mass_error"]`` is the largest relative deviation of ``h sum_j u_j`` from its
        initial value; ``stats`` also holds ``nfev``, ``njev``, ``nlu`` and ``wall_time``.

    Raises
    ------
    ValueError
        For a bidisperse ``model``; ``eps <= 0``, ``model.x = 0``, or ``beta`` or ``height``
        given with ``eps``; without ``eps``, a missing ``beta``, ``height`` or ``n_cells``, or
        ``time_unit="t"``; a ``time_unit`` other than ``"t"`` or ``"tau"``;
        ``n_cells < 3``, ``height <= 0``, a non-finite ``beta``, an ``initial`` state with NaN
        or values outside [0, 1], non-increasing ``times``, or an unknown ``method``.

    Notes
    -----
    The discrete model of K planes with ``p_down - p_up = eps beta / 2`` and the PDE with
    ``height = K eps`` agree to O(eps^2) when plane k is read at the cell centre
    ``X = eps (k + 1/2)`` (the floor's zero flux sits on the face below plane 0, the lid's on
    the face above plane K-1) at ``t = 2 tau / eps^2``.  Placing plane k at ``X = eps k``
    instead shifts the column by half a plane and gives only O(eps).
    """
    _check_model(model)
    beta, height, n_cells, eps = _scaling(model, eps, beta, height, n_cells)
    obs = _validate.times("times", times)
    rtol = _validate.real("rtol", rtol, low=0.0, low_open=True, high=1.0)
    atol = _validate.real("atol", atol, low=0.0, low_open=True)
    if method not in _METHODS:
        raise ValueError(f"method must be one of {_METHODS}, got {method!r}")
    scheme = _ContinuumScheme(model, beta, height, n_cells)
    planes = None if eps is None else model.n_planes  # with eps, cells may be planes
    u0 = _initial_state(initial, scheme.centres, scheme.h, planes)
    time_name = _time_unit(time_unit, eps)
    tau_scale = 0.5 * eps**2 if time_name == "t" else 1.0
    taus = tau_scale * obs

    start = _time.perf_counter()
    out = np.full((obs.size, 1, n_cells), np.nan)
    status, nfev, njev, nlu = "success", 0, 0, 0
    code = Trajectory.STATUS_SUCCESS
    if taus[-1] == 0.0:
        out[0, 0] = u0
    else:
        result = solve_ivp(
            scheme.rhs,
            (0.0, taus[-1]),
            u0,
            method=method,
            t_eval=taus,
            rtol=rtol,
            atol=atol,
            jac=scheme.jacobian,
        )
        nfev, njev, nlu = result.nfev, result.njev, result.nlu
        got = result.y.shape[1]
        out[:got, 0, :] = result.y.T
        if not result.success:
            last = result.t[-1] / tau_scale if result.t.size else 0.0
            status = f"failed at {time_name} = {last:.6g}: {result.message}"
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
        "eps": eps,
        "beta": beta,
        "height": height,
        "n_cells": n_cells,
        "time_unit": time_name,
        "tau_scale": tau_scale,
        "rtol": rtol,
        "atol": atol,
        "method": method,
        "scheme": "finite volume, log-mean face mobility (exponentially fitted flux), Phi = 0 "
        "at X = 0 and X = height",
    }
    stats = ContinuumStats(
        nfev=nfev,
        njev=njev,
        nlu=nlu,
        wall_time=_time.perf_counter() - start,
        mass_error=mass_error,
        clipped=max(0.0, below, above),
        clipped_below=max(0.0, below),
        clipped_above=max(0.0, above),
    )
    return Trajectory(
        obs,
        out,
        model.species_names,
        status,
        metadata,
        stats=stats,
        coordinates=scheme.centres.copy(),
        status_code=code,
        model=model,
    )


def continuum_on_planes(model: Model, pde: Trajectory) -> Trajectory:
    """The continuum solution read at the planes of a discrete model: compare with solve_master.

    ``model`` has K = ``n_planes`` planes filling the PDE's column, so its spacing is
    ``eps = height / K``, plane k sits at ``X = eps (k + 1/2)`` and its time is
    ``t = 2 tau / eps^2``.  The PDE's cell values are interpolated there by a cubic spline
    through the cell centres (exact, to round-off, where a plane's X is a centre: ``n_cells``
    an odd multiple of K, as by default in :func:`solve_continuum` with ``eps``).  So, with
    ``pde = solve_continuum(model, u0, times, eps=eps)``,
    ``continuum_on_planes(model, pde).density`` is comparable, row by row, with
    ``solve_master(model, u0(X_k), times).density``; they agree to O(eps^2).

    Parameters
    ----------
    model : Model
        A one-species discrete model with the PDE's f and g and gravity: its x must give the
        PDE's ``beta = (2/eps) (1 - x)/(1 + x)`` (relative tolerance 1e-9), and
        ``n_planes <= n_cells`` (the grid must resolve the planes).  Its K may differ from the
        model the PDE was solved with: the result is then at that K's planes and time t.
    pde : Trajectory
        A result of :func:`solve_continuum` (either parameterisation, either ``time_unit``).
        The old order ``continuum_on_planes(pde, model)`` still works, with a
        ``DeprecationWarning``, for one release.

    Returns
    -------
    Trajectory
        ``times``: the discrete model's t of every row of ``pde``; ``density`` of shape
        (n_times, 1, n_planes) (NaN rows stay NaN); ``coordinates``: the planes'
        ``X = eps (k + 1/2)``; ``status`` and ``stats`` of ``pde``; ``metadata`` of ``pde``
        with ``solver = "continuum_on_planes"``, the model and its ``eps``, ``time_unit = "t"``
        and ``tau_scale``.

    Raises
    ------
    ValueError
        If ``pde`` is not a continuum result, ``model`` is not one-species, has other f or g
        (its description, apart from ``n_planes`` and ``x``, differs), another gravity, or
        more planes than the PDE has cells.
    """
    if isinstance(model, Trajectory) and isinstance(pde, Model):
        warnings.warn(
            "continuum_on_planes(pde, model) is deprecated and stops working in the next "
            "release: write continuum_on_planes(model, pde)",
            DeprecationWarning,
            stacklevel=2,
        )
        model, pde = pde, model
    meta = pde.metadata if isinstance(pde, Trajectory) else {}
    if meta.get("solver") != "continuum" or pde.coordinates is None:
        raise ValueError("pde must be a Trajectory returned by kinetic.solve_continuum")
    _check_model(model)
    n_planes, height, beta = model.n_planes, float(meta["height"]), float(meta["beta"])

    def functions(described: dict) -> dict:
        return {k: v for k, v in described.items() if k not in ("n_planes", "x")}

    solved = pde.model.describe() if pde.model is not None else meta["model"]
    if functions(model.describe()) != functions(solved):
        raise ValueError(
            f"model must have the PDE's f and g: it is {functions(model.describe())}, the PDE's "
            f"{functions(solved)}"
        )
    if n_planes > pde.n_planes:
        raise ValueError(
            f"model has n_planes = {n_planes} > the PDE's n_cells = {pde.n_planes}: the grid "
            f"must resolve the planes"
        )
    eps = height / n_planes
    x = float(model.species[0].x)
    model_beta = 2.0 / eps * (1.0 - x) / (1.0 + x)
    if not np.isclose(model_beta, beta, rtol=1e-9, atol=1e-12):
        raise ValueError(
            f"model.x = {x:.12g} gives beta = (2/eps)(1 - x)/(1 + x) = {model_beta:.12g} at "
            f"eps = height/n_planes = {eps:.6g}; the PDE has beta = {beta:.12g} "
            f"(x = {_x_of(beta, eps):.12g})"
        )
    planes = eps * (np.arange(n_planes) + 0.5)
    out = np.full((pde.times.size, 1, n_planes), np.nan)
    done = np.all(np.isfinite(pde.density[:, 0, :]), axis=-1)
    if np.any(done):
        spline = CubicSpline(pde.coordinates, pde.density[done, 0, :], axis=1)
        out[done, 0, :] = np.clip(spline(planes), 0.0, 1.0)
    tau_scale = 0.5 * eps**2
    metadata = {
        **meta,
        "solver": "continuum_on_planes",
        "model": model.describe(),
        "eps": eps,
        "time_unit": "t",
        "tau_scale": tau_scale,
        "pde_tau_scale": meta["tau_scale"],
    }
    return Trajectory(
        pde.times * (meta["tau_scale"] / tau_scale),
        out,
        model.species_names,
        pde.status,
        metadata,
        stats=pde.stats,
        coordinates=planes,
        status_code=pde.status_code,
        observed=pde.observed,
        model=model,
    )


def continuum_free_energy(
    model: Model,
    u: np.ndarray | Trajectory,
    *,
    beta: float | None = None,
    height: float | None = None,
) -> float | np.ndarray:
    """Free energy ``F[u] = int (beta u X - S(u)) dX`` (paper Eq. (20)) on the scheme's grid.

    The midpoint rule on the cell centres, ``F_h = h sum_j (beta u_j X_j - S(u_j))``, is the
    functional that the semi-discrete scheme dissipates exactly (see
    :func:`continuum_dissipation`).  ``S`` is ``model.entropy`` (``S' = log(g/f)``, ``S(0) = 0``).

    Parameters
    ----------
    model : Model
        A one-species model.
    u : Trajectory, or array_like of shape (n_cells,), (1, n_cells), (n_times, n_cells) or
        (..., 1, n_cells)
        A :func:`solve_continuum` result (one value per time, ``beta`` and ``height`` from its
        metadata), or cell values in [0, 1]; a length-1 axis -2 is the species axis (as in
        :func:`kinetic.free_energy`), so a :attr:`Trajectory.density` gives one value per time.
    beta, height : float, optional
        As in :func:`solve_continuum` (required with an array); ``n_cells`` is ``u.shape[-1]``.
        With a Trajectory they may be left out, or repeat its values (to 1e-12 relative).

    Returns
    -------
    float or ndarray
        A float for a single profile, else an array of the leading shape.
    """
    _check_model(model)
    u, beta, height = _grid_of(u, beta, height)
    profile = _profile(u)
    n = profile.shape[-1]
    h = height / n
    centres = (np.arange(n) + 0.5) * h
    entropy = model.entropy(profile[..., None, :])
    value = h * np.sum(beta * profile * centres - entropy, axis=-1)
    return float(value) if np.ndim(value) == 0 else value


def continuum_dissipation(
    model: Model,
    u: np.ndarray | Trajectory,
    *,
    beta: float | None = None,
    height: float | None = None,
) -> float | np.ndarray:
    """``dF/dtau = -int D (d_X mu)^2 dX`` (paper Eqs. (21), (22)) as the scheme dissipates it.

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
    u : Trajectory or array_like
        A :func:`solve_continuum` result or cell values in [0, 1], as in
        :func:`continuum_free_energy`.
    beta, height : float, optional
        As in :func:`continuum_free_energy`.

    Returns
    -------
    float or ndarray
        ``<= 0``; a float for a single profile, else an array of the leading shape.  The rate
        is per unit continuum time tau; per unit of a trajectory's own times (its
        ``metadata["time_unit"]``) it is ``metadata["tau_scale"] * dF/dtau``.
    """
    _check_model(model)
    u, beta, height = _grid_of(u, beta, height)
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
def _x_of(beta: float, eps: float) -> float:
    """``x = (1 - eps beta/2)/(1 + eps beta/2)``: the inverse of ``beta = (2/eps)(1-x)/(1+x)``."""
    return (1.0 - 0.5 * eps * beta) / (1.0 + 0.5 * eps * beta)


def _scaling(
    model: Model,
    eps: object,
    beta: object,
    height: object,
    n_cells: object,
) -> tuple[float, float, int, float | None]:
    """``(beta, height, n_cells, eps)`` of :func:`solve_continuum`'s two parameterisations."""
    if eps is None:
        for name, value in (("beta", beta), ("height", height), ("n_cells", n_cells)):
            if value is None:
                raise ValueError(
                    f"{name} is required without eps (or give eps, and beta and height follow "
                    f"from the model's x and n_planes)"
                )
        beta = _validate.real("beta", beta)
        height = _validate.real("height", height, low=0.0, low_open=True)
        return beta, height, _validate.integer("n_cells", n_cells, minimum=3), None
    for name, value in (("beta", beta), ("height", height)):
        if value is not None:
            raise ValueError(
                f"{name}: give either eps (beta and height then follow from the model's x and "
                f"n_planes) or beta and height, not both"
            )
    eps = _validate.real("eps", eps, low=0.0, low_open=True)
    x = float(model.species[0].x)
    if not x > 0.0:
        raise ValueError(
            f"model.x must be in (0, 1] for the continuum limit (eps beta / 2 = (1 - x)/(1 + x) "
            f"must be < 1), got x = {x}"
        )
    n_cells = 5 * model.n_planes if n_cells is None else n_cells
    n_cells = _validate.integer("n_cells", n_cells, minimum=3)
    return 2.0 / eps * (1.0 - x) / (1.0 + x), eps * model.n_planes, n_cells, eps


def _time_unit(time_unit: object, eps: float | None) -> str:
    """The unit of :func:`solve_continuum`'s ``times``: ``time_unit``, or its default."""
    if time_unit is None:
        return "tau" if eps is None else "t"
    if time_unit not in ("t", "tau"):
        raise ValueError(f"time_unit must be 't' or 'tau', got {time_unit!r}")
    if time_unit == "t" and eps is None:
        raise ValueError(
            "time_unit='t' needs eps (the plane spacing relating the discrete model's t to the "
            "continuum tau = eps^2 t / 2): give eps, or times in tau with time_unit='tau'"
        )
    return time_unit


def _grid_of(u, beta, height) -> tuple[np.ndarray, float, float]:
    """(cell values, beta, height) of a functional's arguments: from a solve_continuum
    Trajectory's metadata, or ``beta`` and ``height`` as given with an array."""
    if isinstance(u, Trajectory):
        meta = u.metadata
        if meta.get("solver") != "continuum":
            raise ValueError(
                "u must be a solve_continuum result or an array of cell values; got a "
                f"Trajectory of solver {meta.get('solver')!r}"
            )
        for name, given in (("beta", beta), ("height", height)):
            if given is not None and not np.isclose(given, meta[name], rtol=1e-12, atol=0.0):
                raise ValueError(
                    f"{name} = {given!r} differs from the trajectory's {name} = {meta[name]!r}; "
                    f"leave {name} out to use the trajectory's"
                )
        return u.density, meta["beta"], meta["height"]
    for name, given in (("beta", beta), ("height", height)):
        if given is None:
            raise ValueError(f"{name} is required when u is an array of cell values")
    beta = _validate.real("beta", beta)
    height = _validate.real("height", height, low=0.0, low_open=True)
    return u, beta, height


def _check_model(model: object) -> None:
    if not isinstance(model, Model):
        raise ValueError("model must be a kinetic.Model")
    if model.n_species != 1:
        raise ValueError(
            f"model must have one species (monodisperse or general) for the continuum limit, "
            f"got {model.n_species} species ({model.kind})"
        )


def _initial_state(
    initial: object, centres: np.ndarray, h: float, planes: int | None = None
) -> np.ndarray:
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
            hint = ""
            if planes is not None and u0.shape == (planes,):  # the discrete model's densities
                hint = (
                    f"; to start from one density per plane pass n_cells={planes} (one cell "
                    "per plane), or give initial as a function of X"
                )
            raise ValueError(
                f"initial must have shape (n_cells,) or (1, n_cells) with n_cells = {n}, "
                f"got {np.shape(initial)}{hint}"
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
