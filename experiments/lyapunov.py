"""The Lyapunov functional of the bidisperse model and its stationary temperature.

The free energy of paper Eq. (10) with the entropy of paper Eq. (11),

    F = sum_k [ sum_i gamma_i k rho^i_k - S(rho^s_k, rho^b_k) ],   gamma_i = log(1/x_i),

(the energy counts grains: physics notes "Lyapunov functional") decreases along the
master equation (paper Eq. (9)) with the exact rate ``dF/dt = -sum (A - B) log(A/B) <= 0``
(:func:`kinetic.free_energy_rate`) and is minimal, at fixed masses, in the stationary state
(:func:`kinetic.stationary_profile`).  There
``dS/dE = S'_i(k+1) - S'_i(k) = log(1/x)`` on every bond and for both species (paper Eqs. (14),
(15)): ``log(1/x)`` plays the part of an inverse temperature.

The study follows F(t) and dF/dt along the ODE and for KMC ensembles at several plane
capacities L: the mean over replicas of F(replica density), which stays above the ODE by a
fluctuation excess ~ 1/L (every replica conserves both masses, so F(replica) >= F_stationary),
and F of the ensemble-mean density, which follows the ODE.  It then measures dS/dE at
stationarity against log(1/x) for several x, and along the ODE in time (it is made uniform as
the system relaxes, the paper's "equilibration").

Outputs
-------
``free_energy.csv``
    source (ode, kmc), capacity (KMC), time, F (KMC: mean over replicas), F_sem, F_of_mean
    (F of the ensemble-mean density), F_of_mean_sem (jackknife), dF_dt (ODE: exact rate; KMC:
    finite differences of F_of_mean in t) and dF_dt_sem (jackknife).
``entropy_slope.csv``
    source (stationary, ode), x, log_inv_x, species, dS_dE_mean, dS_dE_min, dS_dE_max,
    n_bonds: dS/dE over the bonds where both species are present on both planes.
``entropy_slope_time.csv``
    The same statistics along the ODE of the main model: time, species, log_inv_x, ...
``summary.csv``
    Per capacity: the late-time excesses L (<F> - F_ode) and L (F(<rho>) - F_ode), the
    equipartition estimate of the first (``excess_predicted``), F of the stationary profile,
    KMC events and wall time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy.special import xlogy
from scipy.stats import poisson

from kinetic import (
    Model,
    counts_from_density,
    entropy_slope,
    free_energy,
    free_energy_rate,
    solve_master,
    standard_error,
    stationary_profile,
)
from kinetic.comparison import standard_error_of_moments
from kinetic.workflow.config import (
    Algorithm,
    EnsembleConfig,
    OdeTable,
)
from kinetic.workflow.runs import RunContext
from kinetic.workflow.schema import setting

DESCRIPTION = (
    "Lyapunov functional (paper Eq. (10)): F(t), dF/dt <= 0 for ODE and KMC; "
    "stationary dS/dE = log(1/x) for both species (paper Eq. (15))"
)


@dataclass(frozen=True, kw_only=True)
class KmcTable:
    """``[kmc]``: KMC ensembles whose free energy is compared with the ODE's."""

    capacities: tuple[int, ...] = setting((50, 200), "plane capacities L (sites)", ge=1)
    replicas: int = setting(16, "replicas per capacity", ge=2)
    stop: float | None = setting(
        None, "the KMC observes the times <= stop (default: all of [times])", gt=0.0
    )
    late: float | None = setting(
        None, "times >= late count as stationary (default: the last KMC time)", gt=0.0
    )
    algorithm: Algorithm = setting("tree", "KMC event selection (same law, different speed)")


@dataclass(frozen=True, kw_only=True)
class EntropySlopeTable:
    """``[entropy_slope]``: the stationary dS/dE at several x."""

    x: tuple[float, ...] = setting((0.3, 0.5, 0.7), "gravities x (both species)", gt=0.0, lt=1.0)
    n_planes: int | None = setting(
        None, "planes of the taller column (default: [model] n_planes)", ge=2
    )
    t_stop: float = setting(1e13, "the master equation runs to this time", gt=0.0)
    min_density: float = setting(
        1e-8, "a bond counts when both species exceed this on both planes", gt=0.0
    )


@dataclass(frozen=True, kw_only=True)
class Config(EnsembleConfig):
    """The lyapunov study's config."""

    ode: OdeTable = setting(factory=OdeTable, doc="master-equation tolerances")
    kmc: KmcTable = setting(factory=KmcTable, doc="the KMC ensembles")
    entropy_slope: EntropySlopeTable = setting(
        factory=EntropySlopeTable, doc="the stationary temperature dS/dE = log(1/x)"
    )

    def validate(self) -> None:
        super().validate()
        times = self.times.build()
        stop = times[-1] if self.kmc.stop is None else self.kmc.stop
        if not np.any(times <= stop):
            raise ValueError("[kmc] stop must be >= the first of [times]")
        if self.kmc.late is not None and self.kmc.late > stop:
            raise ValueError(f"[kmc] late must be <= stop ({stop:g})")
        planes = self.entropy_slope.n_planes
        if planes is not None and planes < self.model.n_planes:
            raise ValueError("[entropy_slope] n_planes must be >= [model] n_planes")


def run(ctx: RunContext) -> None:
    """Run the study: F along ODE and KMC, dS/dE at stationarity and in time."""
    cfg: Config = ctx.settings
    model = cfg.model.build()
    rho0 = cfg.initial.build(model)
    masses = tuple(float(m) for m in rho0.sum(axis=-1))
    times = cfg.times.build()
    tolerances = {"rtol": cfg.ode.rtol, "atol": cfg.ode.atol}
    for capacity in cfg.kmc.capacities:  # a capacity too small is bad input: refused here
        counts_from_density(model, rho0, capacity=capacity)
    ctx.plan(f"kmc_L{capacity}" for capacity in cfg.kmc.capacities)
    ctx.begin()

    ode = solve_master(model, rho0, times, **tolerances)
    f_ode = free_energy(model, ode.density)
    f_stationary = float(free_energy(model, stationary_profile(model, masses)))
    ode_frame = pd.DataFrame({
        "source": "ode", "capacity": np.nan, "time": times, "F": f_ode, "F_sem": np.nan,
        "F_of_mean": f_ode, "F_of_mean_sem": np.nan,
        "dF_dt": free_energy_rate(model, ode.density), "dF_dt_sem": np.nan,
    })  # fmt: skip

    kmc_cfg = cfg.kmc
    capacities, replicas = kmc_cfg.capacities, kmc_cfg.replicas
    kmc_times = times[times <= (times[-1] if kmc_cfg.stop is None else kmc_cfg.stop)]
    late = kmc_times[-1] if kmc_cfg.late is None else kmc_cfg.late
    frames, summary = [ode_frame], []
    for capacity in capacities:
        task, part = f"kmc_L{capacity}", f"parts/free_energy_L{capacity}.csv"
        # the KMC starts from whole grains; its reference starts from exactly that state
        counts = counts_from_density(model, rho0, capacity=capacity)
        if np.array_equal(counts, rho0 * capacity):
            f_reference, final = f_ode, ode.final
        else:
            start = solve_master(model, counts / capacity, times, **tolerances)
            f_reference, final = free_energy(model, start.density), start.final

        def ensemble(task=task, part=part, capacity=capacity, counts=counts):
            kmc = ctx.kmc(
                task, model, counts=counts, times=kmc_times, capacity=capacity, replicas=replicas,
                algorithm=kmc_cfg.algorithm,
            )  # fmt: skip
            record = {"events": kmc.stats.events, "wall_time": kmc.stats.wall_time,
                      "capacity": capacity, "replicas": replicas, "status": kmc.status}  # fmt: skip
            return {part: _kmc_free_energy(model, kmc.times, kmc.replicas, capacity)}, record

        frame = ctx.task(task, ensemble)[part]
        frames.append(frame)
        reference = np.interp(frame["time"], times, f_reference)
        stationary = frame["time"] >= late
        record = ctx.info["tasks"][task]
        summary.append({
            "capacity": capacity,
            "replicas": record["replicas"],
            "late_from": late,
            "excess_mean_F": float(capacity * (frame["F"] - reference)[stationary].mean()),
            "excess_mean_F_sem": float(capacity * frame["F_sem"][stationary].mean()),
            "excess_F_of_mean": float(
                capacity * (frame["F_of_mean"] - reference)[stationary].mean()
            ),
            "excess_predicted": _fluctuation_excess(final, capacity),
            "F_stationary": f_stationary,
            "F_ode_final": float(f_ode[-1]),
            "events": record["events"],
            "wall_time": record["wall_time"],
        })  # fmt: skip
    ctx.write_csv("free_energy.csv", pd.concat(frames, ignore_index=True))
    ctx.write_csv("summary.csv", pd.DataFrame(summary))

    min_density = cfg.entropy_slope.min_density
    ctx.write_csv(
        "entropy_slope_time.csv", _slope_in_time(model, ode.times, ode.density, min_density)
    )
    ctx.write_csv("entropy_slope.csv", _slope_sweep(cfg, model, rho0, tolerances))


# ---------------------------------------------------------------------------- free energy
def _kmc_free_energy(model: Model, times, replicas: np.ndarray, capacity: int) -> pd.DataFrame:
    """F per replica (mean, sem), F of the mean density and its t-derivative (jackknife sems).

    ``replicas`` has shape (R, T, S, K).  The jackknife recomputes F and dF/dt of the
    leave-one-out mean densities; it is what an error bar of a nonlinear function of the
    ensemble mean needs.
    """
    n_rep = replicas.shape[0]
    per_replica = free_energy(model, replicas)  # (R, T)
    mean = replicas.mean(axis=0)
    f_of_mean = free_energy(model, mean)
    leave_one_out = (replicas.sum(axis=0)[None] - replicas) / (n_rep - 1)
    f_loo = free_energy(model, leave_one_out)  # (R, T)
    rate = np.gradient(f_of_mean, times)
    rate_loo = np.gradient(f_loo, times, axis=1)

    def jackknife(samples):
        # sqrt((n - 1)/n sum (s - mean)^2) is n - 1 times the samples' standard error; taken
        # through standard_error_of_moments, leave-one-out values equal to round-off (every
        # replica in one state) give exactly 0, not a few ulps
        mean = samples.mean(axis=0)
        m2 = ((samples - mean) ** 2).sum(axis=0)
        return (n_rep - 1) * standard_error_of_moments(n_rep, m2, mean)

    return pd.DataFrame({
        "source": "kmc", "capacity": capacity, "time": times,
        "F": per_replica.mean(axis=0),
        "F_sem": standard_error(per_replica),
        "F_of_mean": f_of_mean, "F_of_mean_sem": jackknife(f_loo),
        "dF_dt": rate, "dF_dt_sem": jackknife(rate_loo),
    })  # fmt: skip


def _fluctuation_excess(density: np.ndarray, capacity: int) -> float:
    """Leading-order L (<F(replica)> - F(rho)) of a stationary ensemble at capacity L.

    Expanding F(rho + delta) to second order, the linear term averages out and, because the
    stationary measure is ~ exp(-L F), every Gaussian mode contributes 1/2 (equipartition);
    dilute planes are not Gaussian, but there exclusion is negligible and the counts n are
    Poisson with mean lambda = L rho, contributing E[n log n] - lambda log lambda (from the
    rho log rho of S; it tends to 1/2 for lambda >> 1 and to 0 for an empty plane).  Summed
    over planes and species, minus 1/2 per species for its conserved mass.
    """
    total = 0.0
    for lam in capacity * np.asarray(density, dtype=float).ravel():
        if lam <= 0.0:
            continue
        n = np.arange(int(lam + 12.0 * np.sqrt(lam) + 30.0))
        total += float(np.sum(poisson.pmf(n, lam) * xlogy(n, n)) - xlogy(lam, lam))
    return total - 0.5 * density.shape[0]


# ---------------------------------------------------------------------------- dS/dE
def _slope_stats(model: Model, density: np.ndarray, min_density: float) -> list[dict]:
    """dS/dE (paper Eq. (14)) per species over the bonds where both species are present on both
    planes (above ``min_density``, so that tail round-off does not enter)."""
    slope = entropy_slope(model, density)  # (S, K-1)
    present = np.all(density > min_density, axis=0)
    bonds = present[:-1] & present[1:]
    rows = []
    for i, name in enumerate(model.species_names):
        values = slope[i, bonds]
        rows.append({
            "species": name, "log_inv_x": float(model.gamma[i]),
            "dS_dE_mean": float(values.mean()) if values.size else np.nan,
            "dS_dE_min": float(values.min()) if values.size else np.nan,
            "dS_dE_max": float(values.max()) if values.size else np.nan,
            "n_bonds": int(values.size),
        })  # fmt: skip
    return rows


def _slope_in_time(model: Model, times, density, min_density: float) -> pd.DataFrame:
    rows = []
    for t, profile in zip(times, density, strict=True):
        rows.extend({"time": t, **row} for row in _slope_stats(model, profile, min_density))
    return pd.DataFrame(rows)


def _slope_sweep(cfg: Config, model: Model, rho0: np.ndarray, tolerances) -> pd.DataFrame:
    """Stationary dS/dE for every x of ``[entropy_slope]``: from the exact stationary profile
    and from the master equation run to ``t_stop`` from the initial block (same masses, on a
    column of ``n_planes`` planes)."""
    table = cfg.entropy_slope
    n_planes = model.n_planes if table.n_planes is None else table.n_planes
    t_stop, min_density = table.t_stop, table.min_density
    initial = np.pad(rho0, ((0, 0), (0, n_planes - model.n_planes)))
    masses = tuple(float(m) for m in initial.sum(axis=-1))
    rows = []
    for x in table.x:
        sweep = cfg.model.build(n_planes=n_planes, x=x, x_big=x)
        exact = stationary_profile(sweep, masses)
        late = solve_master(sweep, initial, [t_stop], **tolerances).final
        for source, profile in (("stationary", exact), ("ode", late)):
            for row in _slope_stats(sweep, profile, min_density):
                rows.append({"source": source, "x": x, **row})
    columns = ["source", "x", "log_inv_x", "species", "dS_dE_mean", "dS_dE_min", "dS_dE_max"]
    frame = pd.DataFrame(rows)
    return frame[[*columns, "n_bonds"]]
