"""Continuum limit: master-equation profiles at several eps collapse onto the PDE.

Reproduces the diffusive limit of the paper (Eqs. (19), (20), (21)).  The PDE

    d_tau u = d_X (D(u) d_X mu),   D = f g,   mu = beta X - log(g/f)(u)

is solved on ``0 <= X <= height`` with zero flux at the floor and the lid, once
(:func:`kinetic.solve_continuum` with ``eps`` = the finest spacing, whose discrete model fixes
beta and height; a fine grid of ``reference_cells`` cells).  For every eps the discrete model
of ``K = height/eps`` planes with ``p_down - p_up = eps beta / 2``, i.e.
``x = (1 - eps beta/2)/(1 + eps beta/2)``, is integrated with :func:`kinetic.solve_master`
(paper Eq. (16) with f = rho and the mobility of paper Eq. (2)) from ``u0(X_k)`` and observed at
master time ``t = 2 tau / eps^2``; plane k sits at the cell centre ``X_k = eps (k + 1/2)``
(the floor condition is the face X = 0, the lid the face X = height), which makes the two agree
to O(eps^2) (with ``X = eps k`` only to O(eps); see :mod:`kinetic.continuum`).
:func:`kinetic.continuum_on_planes` gives the PDE at those X_k and times.

Free energies.  The PDE's is ``F[u] = int (beta u X - S(u)) dX`` (paper Eq. (20)), evaluated by
:func:`kinetic.continuum_free_energy` on its grid.  The discrete Lyapunov functional
``F_K = sum_k (gamma k rho_k - S(rho_k))`` (paper Eqs. (3), (17); gamma = log(1/x))
is mapped as

    F_mapped = eps F_K + gamma eps M / 2 = eps sum_k ((gamma/eps) X_k rho_k - S(rho_k)),

the midpoint rule of F with ``beta`` replaced by ``gamma/eps = beta (1 + (eps beta)^2/12 +
...)``: it differs from F[u] by O(eps^2) and, being the discrete Lyapunov functional up to the
factor eps and a constant (M is conserved), it never increases.  Its rate is
``dF_mapped/dtau = eps (dt/dtau) dF_K/dt = (2/eps) dF_K/dt`` (:func:`kinetic.free_energy_rate`);
the PDE's is :func:`kinetic.continuum_dissipation` (paper Eq. (21)).

Outputs: ``profiles.csv`` (eps, tau, X, u_discrete, u_pde: the PDE interpolated by a cubic
spline at X_k), ``free_energy.csv`` (solver = master | pde, eps (the grid spacing for the PDE),
tau, time (master time), F, dF_dtau, F_raw (the unmapped F_K)), ``convergence.csv`` (eps,
n_planes, x, max_error (max of |u_discrete - u_pde| over the planes and the profile taus > 0,
i.e. over the rows of profiles.csv), f_error (max over all taus of |F_mapped - F|), slope,
slope_stderr, f_slope, f_slope_stderr: least-squares log-log slopes against eps).  The profile
taus avoid tau <~ 1e-2, where the sharp initial front (width comparable to the coarsest eps)
makes the convergence pre-asymptotic: there the error falls more slowly than eps^2 between the
coarse grids.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from kinetic import (
    continuum_dissipation,
    continuum_free_energy,
    continuum_on_planes,
    free_energy,
    free_energy_rate,
    solve_continuum,
    solve_master,
)
from kinetic.fits import loglog_slope
from kinetic.workflow.config import ModelTable, StudyConfig
from kinetic.workflow.runs import RunContext
from kinetic.workflow.schema import setting

DESCRIPTION = "Master equation at several eps against the continuum PDE: profiles, F(tau), O(eps^2)"


def initial_profile(density: float, front: float, width: float):
    """``u0(X) = density (1 - tanh((X - front)/width)) / 2``: a smooth loose block."""

    def u0(X):
        return 0.5 * density * (1.0 - np.tanh((np.asarray(X, dtype=float) - front) / width))

    return u0


def discrete_x(eps: float, beta: float) -> float:
    """``x = p_up/p_down`` with ``p_down - p_up = eps beta / 2`` and ``p_up + p_down = 1``."""
    return (1.0 - 0.5 * eps * beta) / (1.0 + 0.5 * eps * beta)


@dataclass(frozen=True, kw_only=True)
class ContinuumTable:
    """``[continuum]``: the scaling limit and the PDE reference."""

    beta: float = setting(1.0, "scaled gravity: p_down - p_up = eps beta / 2")
    height: float = setting(2.0, "column height: 0 <= X <= height", gt=0.0)
    eps: tuple[float, ...] = setting(
        (0.2, 0.1, 0.05), "lattice spacings (each divides height; at least two)", gt=0.0
    )
    reference_cells: int = setting(2000, "cells of the PDE grid (second order)", ge=3)
    profile_tau: tuple[float, ...] = setting(
        (0.0, 0.1, 1.0), "scaled times tau = eps^2 t / 2 of the profiles", ge=0.0
    )
    free_energy_tau_min: float = setting(1e-3, "F(tau) on a log grid from here", gt=0.0)
    free_energy_tau_max: float = setting(10.0, "... to here", gt=0.0)
    free_energy_tau_count: int = setting(21, "... with this many points", ge=2)
    initial_density: float = setting(
        0.6, "u0(X) = density (1 - tanh((X - front)/width)) / 2", gt=0.0, lt=1.0
    )
    initial_front: float | None = setting(None, "front of u0 (default: height / 2)")
    initial_width: float | None = setting(None, "width of u0 (default: height / 10)", gt=0.0)

    def validate(self) -> None:
        if len(self.eps) < 2:
            raise ValueError("needs at least two eps values")
        for e in self.eps:
            n = self.height / e
            if abs(n - round(n)) > 1e-9 or round(n) < 3:
                raise ValueError(f"eps = {e} must divide height = {self.height} (>= 3 planes)")
            if not 0.0 < 0.5 * e * abs(self.beta) < 1.0:
                raise ValueError(f"eps beta / 2 must be in (0, 1), got {0.5 * e * self.beta}")
        if self.height / self.reference_cells >= min(self.eps):
            raise ValueError("reference_cells must resolve the smallest eps")
        if not self.free_energy_tau_min < self.free_energy_tau_max:
            raise ValueError("needs free_energy_tau_min < free_energy_tau_max")


@dataclass(frozen=True, kw_only=True)
class Config(StudyConfig):
    """The continuum study's config."""

    model: ModelTable = setting(
        doc="the mobilities f and g (n_planes and x are set per eps by the study)"
    )
    continuum: ContinuumTable = setting(factory=ContinuumTable, doc="the scaling limit")


def _settings(cfg: Config) -> dict:
    table = cfg.continuum
    height = table.height
    profile_tau = np.asarray(table.profile_tau, dtype=float)
    f_tau = np.geomspace(
        table.free_energy_tau_min, table.free_energy_tau_max, table.free_energy_tau_count
    )
    front = 0.5 * height if table.initial_front is None else table.initial_front
    width = 0.1 * height if table.initial_width is None else table.initial_width
    return {
        "beta": table.beta,
        "height": height,
        "eps": sorted(table.eps, reverse=True),
        "cells": table.reference_cells,
        "profile_tau": np.unique(profile_tau),
        "taus": np.unique(np.concatenate([[0.0], profile_tau, f_tau])),
        "u0": initial_profile(table.initial_density, front, width),
    }


def run(ctx: RunContext) -> None:
    """PDE reference, master equation per eps, profiles, free energies and convergence.

    Parameters
    ----------
    ctx : RunContext
        Reads ``[model]`` (f and g; x and n_planes are set per eps) and ``[continuum]`` (beta,
        height, eps, reference_cells, profile_tau, free_energy_tau_min/max/count and the
        initial block initial_density, initial_front, initial_width).
    """
    cfg: Config = ctx.settings
    s = _settings(cfg)
    beta, height, taus, u0 = s["beta"], s["height"], s["taus"], s["u0"]
    base = cfg.model.build()

    # The PDE does not depend on eps: solve it once, from the finest discrete model (its
    # x and n_planes fix beta and height; times are that model's t = 2 tau / eps^2).
    def discrete_model(eps: float):
        return cfg.model.build(n_planes=round(height / eps), x=discrete_x(eps, beta))

    finest = s["eps"][-1]
    ctx.begin()
    pde = solve_continuum(
        discrete_model(finest), u0, 2.0 * taus / finest**2, eps=finest, time_unit="t",
        n_cells=s["cells"], rtol=1e-12, atol=1e-14,
    )  # fmt: skip
    if not pde.success:
        raise RuntimeError(f"continuum solver failed: {pde.status}")
    f_pde = continuum_free_energy(base, pde.density, beta=beta, height=height)
    rate_pde = continuum_dissipation(base, pde.density, beta=beta, height=height)
    energies = [pd.DataFrame({
        "solver": "pde", "eps": height / s["cells"], "tau": taus, "time": np.nan,
        "F": f_pde, "dF_dtau": rate_pde, "F_raw": np.nan,
    })]  # fmt: skip

    profiles, rows = [], []
    show = np.isin(taus, s["profile_tau"])
    for eps in s["eps"]:
        model = discrete_model(eps)
        # The PDE at this model's planes X = eps (k + 1/2) and times t = 2 tau / eps^2.
        on_planes = continuum_on_planes(model, pde)
        X, u_pde = on_planes.coordinates, on_planes.density[:, 0, :]
        master = solve_master(
            model, u0(X), on_planes.times, rtol=1e-12, atol=1e-14, top_tolerance=1.0
        )  # the lid is part of the model: the PDE has its zero-flux face at X = height
        if not master.success:
            raise RuntimeError(f"master equation failed at eps = {eps}: {master.status}")
        u = master.density[:, 0, :]
        for i in np.flatnonzero(show):
            profiles.append(pd.DataFrame({
                "eps": eps, "tau": taus[i], "X": X, "u_discrete": u[i], "u_pde": u_pde[i],
            }))  # fmt: skip
        gamma = float(model.gamma[0])
        f_raw = free_energy(model, master.density)
        f_mapped = eps * f_raw + 0.5 * gamma * eps * u.sum(axis=-1)
        rate = (2.0 / eps) * free_energy_rate(model, master.density)
        energies.append(pd.DataFrame({
            "solver": "master", "eps": eps, "tau": taus, "time": master.times,
            "F": f_mapped, "dF_dtau": rate, "F_raw": f_raw,
        }))  # fmt: skip
        rows.append({
            "eps": eps,
            "n_planes": model.n_planes,
            "x": float(model.species[0].x),
            "max_error": float(np.abs(u - u_pde)[show & (taus > 0.0)].max()),
            "f_error": float(np.abs(f_mapped - f_pde).max()),
        })  # fmt: skip
    convergence = pd.DataFrame(rows)
    slope, stderr = loglog_slope(convergence["eps"], convergence["max_error"])
    f_slope, f_stderr = loglog_slope(convergence["eps"], convergence["f_error"])
    convergence["slope"], convergence["slope_stderr"] = slope, stderr
    convergence["f_slope"], convergence["f_slope_stderr"] = f_slope, f_stderr
    ctx.write_csv("profiles.csv", pd.concat(profiles, ignore_index=True))
    ctx.write_csv("free_energy.csv", pd.concat(energies, ignore_index=True))
    ctx.write_csv("convergence.csv", convergence)
    ctx.info["pde_mass_error"] = float(pde.stats.mass_error)
