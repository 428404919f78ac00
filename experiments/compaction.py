"""Compaction from a loose packing (paper Eqs. (1), (2)): fifteen decades at small x.

Three protocols from the same loose start: fixed x, x = 0 (the relaxation phase of a tap) and
taps (x = x0 for tau0, then x = 0 for ``rest``, observed at the end of each rest).  The ODE
(master equation) runs over the whole configured window (15 decades).  At fixed x the KMC runs
twice: the exact chain until its wall-clock budget is spent, and the chain with bond-symmetric
rate scaling (:class:`kinetic.BondScaling`, ``[accelerated]`` and its ``bond_scaling``
sub-table) to the last time, both
following every grain (tracer mean-square displacement and mean height).  The x = 0 and taps
protocols run the exact chain only: at x = 0 no bond is in equilibrium and a tap is too short
for any to be scaled, so acceleration would change nothing.  The KMC starts from whole grains
(:func:`kinetic.counts_from_density`) and every ODE starts from exactly that state.

Observables: bottom density rho_0, mean of the lowest planes, bulk density M/(2<k>+1),
energy sum k rho_k and the Lyapunov functional F (paper Eq. (3); undefined at x = 0, left
empty); for the ODE, ``mean_height`` is the centre of mass sum k rho_k / M, which the tracers'
mean height estimates.

Fits (``fits.csv``) with standard errors from ``scipy.optimize.curve_fit`` of Knight et al.'s
law, a KWW stretched exponential and the Ei law (exact for the bottom plane at x = 0 under a
full plane; 1 - rho ~ alpha/(ln t + ln ln t)) to rho_0(t) and to the bulk density, over
t >= ``[fits] t_min``.  These laws fit the model only approximately; compare their residuals.

The ODE is the L -> infinity mean field; at fixed x the ODE rows also carry the chain's mean
at the KMC's capacity L to O(1/L^2), the linear observables of :func:`kinetic.linear_noise`
(ODE + its 1/L correction, ``<name>_linear_noise``).

Outputs: ``observables.csv`` (protocol, solver = ode | kmc | kmc_accelerated, time, tap,
observable means and sems, the linear-noise prediction), ``tracers.csv`` (fixed x: solver,
time, msd, mean_height and their sems, in planes), ``kmc_reach.csv`` (per KMC run: plane
capacity, replicas, time requested and reached, status, events, wall time in s, the
acceleration settings and its estimated scaling error, :mod:`kinetic.scaling_error`),
``fits.csv``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from kinetic import (
    Protocol,
    bottom_density,
    bulk_density,
    centre_of_mass,
    counts_from_density,
    energy,
    free_energy,
    linear_noise,
    lowest_planes_density,
    solve_master,
    standard_error,
    z_score,
)
from kinetic.fits import fit_compaction_laws
from kinetic.workflow.config import AcceleratedTable, Algorithm, EnsembleConfig
from kinetic.workflow.runs import RunContext, kmc_record
from kinetic.workflow.schema import setting

DESCRIPTION = (
    "long compaction at small x (fixed x to t = 1e12 with accelerated KMC, x = 0, taps): "
    "rho_0, bulk density, E, F, tracers; law fits"
)

OBSERVABLES = ("bottom_density", "lowest_planes_density", "bulk_density", "energy", "free_energy")
TRACERS = ("msd", "mean_height")


def observables(model, density: np.ndarray, lowest: int) -> dict[str, np.ndarray]:
    """Observables of densities with shape (..., n_species, n_planes)."""
    values = {
        "bottom_density": bottom_density(model, density),
        "lowest_planes_density": lowest_planes_density(model, density, lowest),
        "bulk_density": bulk_density(model, density),
        "energy": energy(model, density),
    }
    if np.all(model.x > 0):
        values["free_energy"] = free_energy(model, density)
    else:
        values["free_energy"] = np.full(values["energy"].shape, np.nan)
    return values


@dataclass(frozen=True, kw_only=True)
class TapsTable:
    """``[taps]``: the tapping protocol (x = x0 for tau0, then x = 0 for rest, n_taps times)."""

    x0: float | None = setting(None, "gravity during a tap (default: the model's x)", ge=0, le=1)
    tau0: float = setting(1.0, "duration of a tap", gt=0.0)
    rest: float = setting(10.0, "rest at x = 0 after each tap", gt=0.0)
    n_taps: int = setting(100, "number of taps (one output row each)", ge=1)


@dataclass(frozen=True, kw_only=True)
class KmcTable:
    """``[kmc]``: the exact chain, every protocol, until its wall-clock budget runs out."""

    capacity: int = setting(1000, "plane capacity L (sites per plane)", ge=1)
    replicas: int = setting(2, "replicas (<= workers, so a budget stops all at once)", ge=1)
    budget: float = setting(60.0, "wall-clock seconds per protocol, for the whole run", gt=0.0)
    algorithm: Algorithm = setting("tree", "KMC event selection (same law, different speed)")


@dataclass(frozen=True, kw_only=True)
class FitsTable:
    """``[fits]``: the compaction-law fits."""

    t_min: float = setting(10.0, "the fit window starts here (after the transient)", gt=0.0)
    lowest_planes: int = setting(10, "planes averaged in the lowest-planes density", ge=1)


@dataclass(frozen=True, kw_only=True)
class Config(EnsembleConfig):
    """The compaction study's config."""

    taps: TapsTable = setting(factory=TapsTable, doc="the tapping protocol")
    kmc: KmcTable = setting(factory=KmcTable, doc="the exact KMC")
    accelerated: AcceleratedTable = setting(
        factory=AcceleratedTable,
        doc="fixed x again with bond-scaling acceleration, to the last time "
        "(acceleration = 'bond-scaling'; its settings in [accelerated.bond_scaling])",
    )
    fits: FitsTable = setting(factory=FitsTable, doc="fits of the compaction laws")

    def validate(self) -> None:
        super().validate()
        if self.model.kind != "monodisperse":
            raise ValueError("[model] the compaction study takes kind = 'monodisperse'")
        if self.fits.lowest_planes > self.model.n_planes:
            raise ValueError("[fits] lowest_planes must be <= [model] n_planes")


def _protocols(cfg: Config, model, times):
    table = cfg.taps
    x0 = float(model.x[0]) if table.x0 is None else table.x0
    taps = Protocol.taps(x0, table.tau0, table.rest, table.n_taps)
    return {
        "fixed_x": (model, None, times),
        "x_zero": (model.with_x(0.0), None, times),
        "taps": (model, taps, taps.rest_ends()),
    }


def run(ctx: RunContext) -> None:
    cfg: Config = ctx.settings
    model = cfg.model.build()
    capacity, algorithm = cfg.kmc.capacity, cfg.kmc.algorithm
    # the KMC starts from whole grains; every reference starts from exactly that state
    loose = cfg.initial.build(model)
    counts = counts_from_density(model, loose, capacity=capacity)
    rho0 = counts / capacity
    times = cfg.times.build()
    lowest = cfg.fits.lowest_planes
    fast = cfg.accelerated
    runs = {  # KMC runs per protocol: solver -> simulate_kmc settings
        "kmc": {"replicas": cfg.kmc.replicas, "max_wall_time": cfg.kmc.budget},
        "kmc_accelerated": {
            "replicas": fast.replicas, "max_wall_time": fast.budget,
            "acceleration": fast.acceleration_settings(),
        },
    }  # fmt: skip
    protocols = _protocols(cfg, model, times)
    ctx.plan(
        f"{solver}_{name}" for name in protocols for solver in runs
        if solver != "kmc_accelerated" or name == "fixed_x"
    )  # fmt: skip
    ctx.begin()
    frames, tracers, reach = [], [], []
    for name, (proto_model, protocol, obs_times) in protocols.items():
        ode = solve_master(proto_model, rho0, obs_times, protocol=protocol)
        values = observables(proto_model, ode.density, lowest)
        frame = pd.DataFrame({"protocol": name, "solver": "ode", "time": obs_times, **values})
        if name == "fixed_x":  # the finite-L prediction the KMC should sit on
            theory = ctx.task("linear_noise_fixed_x", lambda m=proto_model, t=obs_times: (
                _linear_noise_part(m, counts, t, capacity, lowest)))  # fmt: skip
            part = theory["parts/linear_noise_fixed_x.csv"]
            for column in part.columns.drop("time"):
                frame[column] = part[column].to_numpy()
        frames.append(_with_taps(frame, protocol))
        if name == "fixed_x":
            tracers.append(pd.DataFrame({
                "solver": "ode", "time": obs_times,
                "mean_height": centre_of_mass(proto_model, ode.density)[:, 0],
            }))  # fmt: skip
        for solver, settings_for in runs.items():
            if solver == "kmc_accelerated" and name != "fixed_x":
                continue
            task = f"{solver}_{name}"
            part = f"parts/{task}.csv"
            tracer_part = f"parts/{task}.tracers.csv"
            track = name == "fixed_x"

            def ensemble(task=task, part=part, tracer_part=tracer_part, name=name, solver=solver,
                         proto_model=proto_model, protocol=protocol, obs_times=obs_times,
                         track=track, settings_for=settings_for):  # fmt: skip
                kmc = ctx.kmc(
                    task, proto_model, counts=counts, times=obs_times, protocol=protocol,
                    capacity=capacity, algorithm=algorithm, track_grains=track, **settings_for,
                )  # fmt: skip
                frame = _kmc_frame(name, solver, proto_model, kmc, lowest)
                out = {part: _with_taps(frame, protocol)}
                if track:
                    out[tracer_part] = _tracer_frame(solver, kmc)
                return out, {"protocol": name, "solver": solver, **kmc_record(kmc)}

            results = ctx.task(task, ensemble)
            frames.append(results[part])
            if track:
                tracers.append(results[tracer_part])
            record = ctx.info["tasks"][task]
            reach.append(_reach_row(name, solver, record, float(obs_times[-1]), capacity,
                                    settings_for["replicas"]))  # fmt: skip
    replicas = {solver: settings["replicas"] for solver, settings in runs.items()}
    data = _with_z(pd.concat(frames, ignore_index=True), capacity, replicas)
    ctx.write_csv("observables.csv", data)
    ctx.write_csv("tracers.csv", pd.concat(tracers, ignore_index=True))
    ctx.write_csv("kmc_reach.csv", pd.DataFrame(reach))
    ctx.write_csv("fits.csv", _fits(data, model, cfg.fits.t_min))


def _linear_noise_part(model, counts, times, capacity: int, lowest: int):
    """``<name>_linear_noise``: the observables linear in the densities (so their means are
    those of the mean) of :func:`kinetic.linear_noise`'s mean (ODE + its 1/L correction, the
    chain's mean to O(1/L^2)) at the KMC's capacity, from the KMC's start."""
    theory = linear_noise(model, counts=counts, times=times, capacity=capacity)
    mean = theory.mean
    frame = pd.DataFrame({
        "time": times,
        "bottom_density_linear_noise": bottom_density(model, mean),
        "lowest_planes_density_linear_noise": lowest_planes_density(model, mean, lowest),
        "energy_linear_noise": energy(model, mean),
    })  # fmt: skip
    record = {"wall_time": theory.stats.wall_time, "steps": theory.stats.steps}
    return {"parts/linear_noise_fixed_x.csv": frame}, record


def _kmc_frame(protocol: str, solver: str, model, kmc, lowest: int) -> pd.DataFrame:
    """Ensemble means and sems of the observables of every replica, at the times reached."""
    reached = kmc.observed  # a budget-stopped run's later rows are NaN: not written
    frame = pd.DataFrame({"protocol": protocol, "solver": solver, "time": kmc.times[:reached]})
    for key, value in observables(model, kmc.replicas[:, :reached], lowest).items():
        frame[key] = value.mean(axis=0)
        frame[f"{key}_sem"] = standard_error(value)
    return frame


def _with_z(data: pd.DataFrame, capacity: int, replicas: dict[str, int]) -> pd.DataFrame:
    """``<name>_z`` of every KMC row: (KMC mean - ODE) / sem at the same protocol and time
    (:func:`kinetic.z_score`, whose sem = 0 case - no replica has moved yet - uses the
    resolution of one grain in the run's replicas, 1 / (L R)); NaN on the ODE's rows and from
    fewer than ``kinetic.comparison.MIN_REPLICAS_FOR_Z`` replicas (the exact chain's 2)."""
    ode = data[data["solver"] == "ode"].set_index(["protocol", "time"])
    kmc = (data["solver"] != "ode").to_numpy()
    at = pd.MultiIndex.from_frame(data.loc[kmc, ["protocol", "time"]])
    counts = data.loc[kmc, "solver"].map(replicas).to_numpy()
    resolution = 1.0 / (capacity * counts)
    out = data.copy()
    for key in [c[: -len("_sem")] for c in data.columns if c.endswith("_sem")]:
        z = np.full(len(out), np.nan)
        mean, sem = out.loc[kmc, key].to_numpy(), out.loc[kmc, f"{key}_sem"].to_numpy()
        reference = ode[key].reindex(at).to_numpy()
        z[kmc] = z_score(mean, reference, sem, resolution=resolution, replicas=counts)
        out[f"{key}_z"] = z
    return out


def _tracer_frame(solver: str, kmc) -> pd.DataFrame:
    reached = kmc.observed
    frame = pd.DataFrame({"solver": solver, "time": kmc.times[:reached]})
    for key in TRACERS:
        frame[key] = kmc.tracers[key][:reached, 0]
        frame[f"{key}_sem"] = kmc.tracers[f"{key}_sem"][:reached, 0]
    return frame


def _reach_row(
    protocol: str, solver: str, record: dict, requested: float, capacity: int, replicas: int
) -> dict:
    settings = record.get("acceleration") or {}
    return {
        "protocol": protocol,
        "solver": solver,
        "capacity": capacity,
        "replicas": replicas,
        "time_requested": requested,
        "time_reached": record["time_reached"],
        "events": record["events"],
        "wall_time": record["wall_time"],
        "status": record["status"],
        "acceleration": settings.get("method", "none"),
        **{f"bond_scaling_{k}": v for k, v in settings.items() if k != "method"},
        "guard_trips": record.get("guard_trips", 0),
        # the estimated scaling error (kinetic.scaling_error): 0 for the exact chain; NaN for
        # a record without it (written by an older version, or not estimated)
        "scaling_error": _or_nan(record.get("scaling_error_max")) if settings else 0.0,
        "scaling_error_margin": _or_nan(record.get("scaling_error_margin")) if settings else np.nan,
    }


def _or_nan(value) -> float:
    return np.nan if value is None else float(value)


def _with_taps(frame: pd.DataFrame, protocol) -> pd.DataFrame:
    frame = frame.copy()
    frame["tap"] = np.arange(1, len(frame) + 1) if protocol is not None else np.nan
    return frame


def _fits(data: pd.DataFrame, model, t_min: float) -> pd.DataFrame:
    alpha = float(model.parameters.get("alpha", 1.0))
    rows = []
    for (protocol, solver), group in data.groupby(["protocol", "solver"]):
        # taps: fit against the number of taps, the natural clock of a tapping experiment
        clock = group["tap"] if protocol == "taps" else group["time"]
        window = clock >= (1.0 if protocol == "taps" else t_min)
        for observable in ("bottom_density", "bulk_density"):
            t, y = clock[window].to_numpy(float), group[observable][window].to_numpy(float)
            if np.count_nonzero(np.isfinite(y)) < 5:
                continue
            fits = fit_compaction_laws(t, y, alpha=alpha)
            fits.insert(0, "observable", observable)
            fits.insert(0, "clock", "taps" if protocol == "taps" else "time")
            fits.insert(0, "solver", solver)
            fits.insert(0, "protocol", protocol)
            rows.append(fits)
    return pd.concat(rows, ignore_index=True) if rows else pd.DataFrame()
