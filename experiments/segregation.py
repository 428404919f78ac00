"""Segregation of big grains on top of small ones in the bidisperse model.

Big grains occupy ``alpha = 2`` sites and are more frustrated, ``D^b = (D^s)^alpha``
(paper Eq. (9)).  The unique stationary state (paper Eq. (12)) is

    rho^b_k / rho^s_k = h0 h(rho_k),   h = D^b / D^s = (1-rho)^(alpha-1) exp(-(alpha-1)/(1-rho)),

with ``rho_k = rho^s_k + alpha rho^b_k``: dense (low) planes hold small grains, dilute (high)
planes big ones.  The study draws rho^b_k and rho^s_k against rho_k (the same kind of plot as
the paper's Fig. 1, at other parameters) from three independent sources: the exact stationary
profile (:func:`kinetic.stationary_profile`), the long-time state of the master equation
(:func:`kinetic.solve_master`, paper Eq. (9)) and a late KMC ensemble; follows the segregation
index ``(<k>_b - <k>_s) / (<k>_b + <k>_s + 1)`` in time from a mixed start; and maps its
stationary sign over separate gravity ratios (x_small, x_big) for the two species (the "rich
phase space" the paper mentions after paper Eq. (12)): big grains end on top (index > 0)
unless they feel a much stronger gravity.

The long-time protocol (``[long]``) repeats the mixed start at a small x for both species,
where the master equation is still segregating at t = 1e10: the ODE, the exact KMC until its
wall budget is spent and the KMC with bond-symmetric rate scaling
(:class:`kinetic.BondScaling`) to t = 1e12, and the error of the scaled chain against the
exact one wherever both reached (the bidisperse chain is reversible only up to O(1/L), so the
scaling keeps its stationary law only to that order).

Outputs
-------
``profiles.csv``
    source (stationary, ode, kmc, solution), plane, rho_total, rho_small, rho_big and their
    ``*_sem`` (KMC only).  ``solution`` is the continuous curve of paper Eq. (12) with the h0
    of the stationary profile (plane empty); ``kmc`` the ensemble at its last time.
``segregation_time.csv``
    source (ode, kmc), time, segregation_index, sem (KMC only).
``gravity_grid.csv``
    x_small, x_big, segregation_index, big_on_top, centre_small, centre_big, top_volume
    (occupied fraction of the top plane: small means the lid is irrelevant).
``long_time.csv``
    The long-time protocol: source (ode, kmc, kmc_accelerated), time, segregation_index,
    centre_small, centre_big and, for the KMC, their sems and z against the ODE.
``kmc_reach.csv``
    How far each KMC run of the long-time protocol got, its events, wall time and settings.
``scaling_error.csv``
    Accelerated - exact KMC per observable at every time both reached, its sem and z.
``summary.csv``
    One row: stationary, ODE and KMC indices, h0 and its spread over planes, the largest
    deviation of the ODE's last state from the stationary profile, KMC settings, and the
    long-time protocol's ``long_*`` figures.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from kinetic import (
    Model,
    centre_of_mass,
    counts_from_density,
    linear_noise_stationary,
    segregation_index,
    solve_master,
    standard_error,
    stationary_profile,
    z_score,
)
from kinetic.workflow.config import (
    AcceleratedTable,
    Algorithm,
    EnsembleConfig,
    OdeTable,
    TimesTable,
)
from kinetic.workflow.runs import RunContext, kmc_record
from kinetic.workflow.schema import setting

DESCRIPTION = (
    "Bidisperse segregation: rho^b, rho^s vs rho (as in paper Fig. 1) from stationary, ODE and "
    "KMC; index in time; sign over (x_small, x_big); small x to t = 1e12 (accelerated KMC)"
)


@dataclass(frozen=True, kw_only=True)
class KmcTable:
    """``[kmc]``: the KMC ensemble of the mixed start."""

    capacity: int = setting(100, "plane capacity L (sites per plane)", ge=1)
    replicas: int = setting(16, "replicas in all", ge=2)
    batches: int = setting(1, "resumable tasks the replicas are split into (<= replicas)", ge=1)
    algorithm: Algorithm = setting("tree", "KMC event selection (same law, different speed)")
    times: TimesTable = setting(
        factory=lambda: TimesTable(start=0.1, stop=1e5, count=13),
        doc="observation times of the KMC (the ODE is observed there too)",
    )

    def validate(self) -> None:
        if self.batches > self.replicas:
            raise ValueError(f"batches must be <= replicas ({self.replicas}), got {self.batches}")


@dataclass(frozen=True, kw_only=True)
class GravityGridTable:
    """``[gravity_grid]``: the stationary segregation index over (x_small, x_big)."""

    n_planes: int | None = setting(None, "column height (default: [model] n_planes)", ge=2)
    x_small: tuple[float, ...] = setting(
        (0.2, 0.5, 0.8), "gravities of the small grains", gt=0.0, le=1.0
    )
    x_big: tuple[float, ...] = setting((0.2, 0.5, 0.8), "gravities of the big grains", gt=0, le=1)


@dataclass(frozen=True, kw_only=True)
class LongExactTable:
    """``[long.exact]``: the exact chain of the small-x protocol, until its budget runs out."""

    replicas: int = setting(8, "replicas (z needs >= 8)", ge=2)
    budget: float = setting(60.0, "wall-clock seconds for the whole ensemble", gt=0.0)


@dataclass(frozen=True, kw_only=True)
class LongAcceleratedTable(AcceleratedTable):
    """``[long.accelerated]``: the small-x protocol with bond-scaling acceleration (its
    settings in ``[long.accelerated.bond_scaling]``)."""

    replicas: int = setting(16, "replicas of the accelerated KMC", ge=2)


@dataclass(frozen=True, kw_only=True)
class LongTable:
    """``[long]``: the small-x protocol, segregation over many decades of time."""

    x: float = setting(0.15, "gravity ratio of both species", gt=0.0, le=1.0)
    capacity: int = setting(20, "plane capacity L of both KMC runs", ge=1)
    algorithm: Algorithm = setting("tree", "KMC event selection (same law, different speed)")
    times: TimesTable = setting(
        factory=lambda: TimesTable(start=0.1, stop=1e12, count=27),
        doc="observation times of the ODE and both KMC runs",
    )
    exact: LongExactTable = setting(factory=LongExactTable, doc="the exact KMC")
    accelerated: LongAcceleratedTable = setting(
        factory=LongAcceleratedTable,
        doc="the accelerated KMC (acceleration = 'bond-scaling'; its settings in "
        "[long.accelerated.bond_scaling])",
    )


@dataclass(frozen=True, kw_only=True)
class Config(EnsembleConfig):
    """The segregation study's config."""

    ode: OdeTable = setting(factory=OdeTable, doc="master-equation tolerances")
    kmc: KmcTable = setting(factory=KmcTable, doc="the KMC ensemble")
    gravity_grid: GravityGridTable = setting(
        factory=GravityGridTable, doc="stationary segregation over separate gravities"
    )
    long: LongTable = setting(factory=LongTable, doc="the small-x protocol to long times")

    def validate(self) -> None:
        if self.model.kind != "bidisperse":
            raise ValueError("[model] kind must be 'bidisperse' for the segregation study")
        super().validate()


def run(ctx: RunContext) -> None:
    """Run the study: profiles, index in time, gravity grid (see the module docstring)."""
    cfg: Config = ctx.settings
    model = cfg.model.build()
    # the KMC starts from whole grains; the ODE and the stationary state from that state too
    counts = counts_from_density(model, cfg.initial.build(model), capacity=cfg.kmc.capacity)
    rho0 = counts / cfg.kmc.capacity
    masses = rho0.sum(axis=-1)
    times = cfg.times.build()
    ode_cfg = cfg.ode
    kmc_cfg = cfg.kmc
    kmc_times = kmc_cfg.times.build()
    times = np.union1d(times, kmc_times)  # the ODE is observed at the KMC times too
    batches = [f"kmc_batch{b}" for b in range(kmc_cfg.batches)]
    ctx.plan(
        batches + [f"grid_{i}" for i in range(len(cfg.gravity_grid.x_small))] + list(LONG_RUNS)
    )
    ctx.begin()

    stationary = stationary_profile(model, (float(masses[0]), float(masses[1])))
    ode = solve_master(
        model, rho0, times, rtol=ode_cfg.rtol, atol=ode_cfg.atol
    )  # fmt: skip
    kmc_times, kmc_index, kmc_final = _kmc_ensemble(ctx, model, counts, kmc_times)

    frames = [
        _profile_frame("stationary", model, stationary),
        _profile_frame("ode", model, ode.final),
        _kmc_profile_frame(model, kmc_final),
    ]
    h0, h0_spread = _h0(model, stationary)
    if model.x[0] == model.x[1]:
        frames.append(_solution_curve(model, h0, float(model.volume_fraction(stationary)[0])))
    ctx.write_csv("profiles.csv", pd.concat(frames, ignore_index=True))

    index_ode = segregation_index(model, ode.density)
    n_rep = kmc_index.shape[0]
    kmc_mean, kmc_sem = kmc_index.mean(axis=0), standard_error(kmc_index)
    # the ODE is observed at every KMC time: the discrepancy in standard errors
    kmc_z = z_score(kmc_mean, index_ode[np.searchsorted(times, kmc_times)], kmc_sem, replicas=n_rep)
    time_frame = pd.concat([
        pd.DataFrame({"source": "ode", "time": times, "segregation_index": index_ode,
                      "sem": np.nan, "z": np.nan}),
        pd.DataFrame({"source": "kmc", "time": kmc_times, "segregation_index": kmc_mean,
                      "sem": kmc_sem, "z": kmc_z}),
    ], ignore_index=True)  # fmt: skip
    ctx.write_csv("segregation_time.csv", time_frame)

    ctx.write_csv("gravity_grid.csv", _gravity_grid(ctx, cfg, masses))
    long_summary = _long_protocol(ctx, cfg)

    centre = centre_of_mass(model, stationary)
    summary = {
        "m_small": masses[0],
        "m_big": masses[1],
        "stationary_index": float(segregation_index(model, stationary)),
        "stationary_centre_small": centre[0],
        "stationary_centre_big": centre[1],
        "stationary_rho0": float(model.volume_fraction(stationary)[0]),
        "h0": h0,
        "h0_rel_spread": h0_spread,
        "ode_final_index": float(index_ode[-1]),
        "ode_final_time": float(times[-1]),
        "ode_max_abs_deviation": float(np.max(np.abs(ode.final - stationary))),
        "kmc_final_index": float(kmc_index[:, -1].mean()),
        "kmc_final_index_sem": float(kmc_sem[-1]),
        "kmc_final_index_z": float(kmc_z[-1]),
        "kmc_final_time": float(kmc_times[-1]),
        "kmc_capacity": kmc_cfg.capacity,
        "kmc_replicas": n_rep,
        **long_summary,
    }
    ctx.write_csv("summary.csv", pd.DataFrame([summary]))


# ---------------------------------------------------------------------------- KMC
def _kmc_ensemble(ctx: RunContext, model: Model, counts: np.ndarray, times: np.ndarray):
    """The KMC ensemble from grain ``counts`` observed at ``times``, in resumable batches.

    Returns the KMC observation times, the per-replica segregation index (replicas, times)
    and the per-replica densities at the last time (replicas, species, planes).
    """
    table: KmcTable = ctx.settings.kmc
    capacity, replicas, batches = table.capacity, table.replicas, table.batches
    algorithm = table.algorithm
    sizes = np.full(batches, replicas // batches)
    sizes[: replicas % batches] += 1
    first = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    index_parts, final_parts = [], []
    for batch, (start, size) in enumerate(zip(first, sizes, strict=True)):
        task = f"kmc_batch{batch}"
        index_part = f"parts/kmc_index_b{batch}.csv"
        final_part = f"parts/kmc_final_b{batch}.csv"

        def ensemble(task=task, index_part=index_part, final_part=final_part, start=start,
                     size=size):  # fmt: skip
            kmc = ctx.kmc(
                task, model, counts=counts, times=times, capacity=capacity, replicas=int(size),
                algorithm=algorithm,
            )  # fmt: skip
            per_replica = kmc.replicas  # (R, T, S, K)
            ids = start + np.arange(size)
            index = segregation_index(model, per_replica)  # (R, T)
            final = per_replica[:, -1]
            frames = {
                index_part: pd.DataFrame({
                    "replica": np.repeat(ids, times.size),
                    "time": np.tile(kmc.times, size),
                    "segregation_index": index.ravel(),
                }),
                final_part: pd.DataFrame({
                    "replica": np.repeat(ids, model.n_planes),
                    "plane": np.tile(np.arange(model.n_planes), size),
                    "rho_small": final[:, 0].ravel(),
                    "rho_big": final[:, 1].ravel(),
                }),
            }  # fmt: skip
            record = {"events": kmc.stats.events, "wall_time": kmc.stats.wall_time,
                      "capacity": capacity, "replicas": int(size),
                      "status": kmc.status}  # fmt: skip
            return frames, record

        frames = ctx.task(task, ensemble)
        index_parts.append(frames[index_part])
        final_parts.append(frames[final_part])
    index = pd.concat(index_parts).pivot(
        index="replica", columns="time", values="segregation_index"
    )
    final = pd.concat(final_parts).sort_values(["replica", "plane"])
    n_rep = final["replica"].nunique()
    final_density = np.stack([
        final["rho_small"].to_numpy().reshape(n_rep, model.n_planes),
        final["rho_big"].to_numpy().reshape(n_rep, model.n_planes),
    ], axis=1)  # fmt: skip
    if index.shape[1] != times.size:
        raise ValueError("the KMC parts do not match [kmc.times]; rerun without --resume")
    return times, index.to_numpy(float), final_density


# ---------------------------------------------------------------------------- long times
LONG_RUNS = {"long_kmc": "kmc", "long_kmc_accelerated": "kmc_accelerated"}  # task -> solver
LONG_OBSERVABLES = ("segregation_index", "centre_small", "centre_big")


def _long_observables(model: Model, density: np.ndarray) -> dict[str, np.ndarray]:
    """Segregation index and both centres of mass (planes) of densities (..., S, K)."""
    centre = centre_of_mass(model, density)
    return {
        "segregation_index": segregation_index(model, density),
        "centre_small": centre[..., 0],
        "centre_big": centre[..., 1],
    }


def _long_protocol(ctx: RunContext, cfg: Config) -> dict:
    """The small-x protocol: ODE, exact KMC (until its wall budget is spent) and accelerated
    KMC (to the last time) from the mixed start, at ``[long] x`` for both species.

    Writes ``long_time.csv`` (every source over all times), ``kmc_reach.csv`` (how far each
    KMC run got) and ``scaling_error.csv`` (accelerated - exact where both reached); returns
    the summary's ``long_*`` entries.
    """
    table: LongTable = cfg.long
    model = cfg.model.build(x=table.x, x_big=None)
    capacity = table.capacity
    counts = counts_from_density(model, cfg.initial.build(model), capacity=capacity)
    masses = (counts / capacity).sum(axis=-1)
    times = table.times.build()
    ode = solve_master(model, counts / capacity, times, rtol=cfg.ode.rtol, atol=cfg.ode.atol)
    stationary = stationary_profile(model, (float(masses[0]), float(masses[1])))
    frames = [pd.DataFrame({"source": "ode", "time": times,
                            **_long_observables(model, ode.density)})]  # fmt: skip
    settings = {
        "long_kmc": {"replicas": table.exact.replicas, "max_wall_time": table.exact.budget},
        "long_kmc_accelerated": {
            "replicas": table.accelerated.replicas, "max_wall_time": table.accelerated.budget,
            "acceleration": table.accelerated.acceleration_settings(),
        },
    }  # fmt: skip
    reach, kmc = [], {}
    for task, solver in LONG_RUNS.items():
        part = f"parts/{task}.csv"

        def ensemble(task=task, part=part, solver=solver):
            run = ctx.kmc(task, model, counts=counts, times=times, capacity=capacity,
                          algorithm=table.algorithm, **settings[task])  # fmt: skip
            return {part: _long_kmc_frame(solver, model, run)}, kmc_record(run)

        frame = ctx.task(task, ensemble)[part]
        kmc[solver] = frame
        record = ctx.info["tasks"][task]
        accel = record.get("acceleration") or {}
        reach.append({
            "solver": solver, "x": table.x, "capacity": capacity,
            "replicas": settings[task]["replicas"], "time_requested": float(times[-1]),
            "time_reached": record["time_reached"], "events": record["events"],
            "wall_time": record["wall_time"], "status": record["status"],
            "acceleration": accel.get("method", "none"),
            **{f"bond_scaling_{k}": v for k, v in accel.items() if k != "method"},
            "guard_trips": record.get("guard_trips", 0),
        })  # fmt: skip
    frames += [kmc["kmc"], kmc["kmc_accelerated"]]
    data = _long_with_z(pd.concat(frames, ignore_index=True), capacity, {
        solver: settings[task]["replicas"] for task, solver in LONG_RUNS.items()})  # fmt: skip
    ctx.write_csv("long_time.csv", data)
    ctx.write_csv("kmc_reach.csv", pd.DataFrame(reach))
    error = _scaling_error(kmc["kmc_accelerated"], kmc["kmc"], capacity)
    ctx.write_csv("scaling_error.csv", error)

    # the chain's stationary mean at capacity L, ODE + its 1/L correction (to O(1/L^2))
    theory = linear_noise_stationary(model, (float(masses[0]), float(masses[1])),
                                     capacity=capacity)  # fmt: skip
    finite_l = _long_observables(model, np.asarray(theory.mean).reshape(stationary.shape))
    index_ode = data.loc[data["source"] == "ode", "segregation_index"].to_numpy()
    at_1e10 = int(np.argmin(np.abs(np.log10(times) - 10.0)))
    fast = kmc["kmc_accelerated"]
    both = error["z"].to_numpy(float)
    both = both[np.isfinite(both)]
    return {
        "long_x": table.x,
        "long_capacity": capacity,
        "long_stationary_index": float(segregation_index(model, stationary)),
        **{
            f"long_stationary_{k}": float(v)
            for k, v in _long_observables(model, stationary).items()
            if k != "segregation_index"
        },
        **{f"long_linear_noise_{k}": float(v) for k, v in finite_l.items()},
        "long_ode_index_1e10": float(index_ode[at_1e10]),
        "long_ode_final_index": float(index_ode[-1]),
        "long_ode_final_time": float(times[-1]),
        "long_kmc_time_reached": float(reach[0]["time_reached"]),
        "long_accelerated_time_reached": float(reach[1]["time_reached"]),
        "long_accelerated_final_index": float(fast["segregation_index"].iloc[-1]),
        "long_accelerated_final_index_sem": float(fast["segregation_index_sem"].iloc[-1]),
        "long_scaling_error_max_abs_z": float(np.max(np.abs(both))) if both.size else np.nan,
        "long_scaling_error_rms_z": float(np.sqrt(np.mean(both**2))) if both.size else np.nan,
    }


def _long_kmc_frame(solver: str, model: Model, run) -> pd.DataFrame:
    """Replica means and sems of the long observables at the times the run reached."""
    reached = run.observed  # a budget-stopped run's later rows are NaN: not written
    frame = pd.DataFrame({"source": solver, "time": run.times[:reached]})
    for key, value in _long_observables(model, run.replicas[:, :reached]).items():
        frame[key] = value.mean(axis=0)
        frame[f"{key}_sem"] = standard_error(value)
    return frame


def _long_with_z(data: pd.DataFrame, capacity: int, replicas: dict[str, int]) -> pd.DataFrame:
    """``<name>_z`` on the KMC rows: (KMC - ODE at the same time) / sem (``kinetic.z_score``;
    sem = 0 - nobody moved yet - uses one grain's change of a centre in R replicas, 1 / (L R)
    of a plane per unit mass, as the resolution); NaN on the ODE rows."""
    ode = data[data["source"] == "ode"].set_index("time")
    kmc = (data["source"] != "ode").to_numpy()
    counts = data.loc[kmc, "source"].map(replicas).to_numpy()
    out = data.copy()
    for key in LONG_OBSERVABLES:
        z = np.full(len(out), np.nan)
        mean, sem = out.loc[kmc, key].to_numpy(), out.loc[kmc, f"{key}_sem"].to_numpy()
        reference = ode[key].reindex(out.loc[kmc, "time"]).to_numpy()
        z[kmc] = z_score(mean, reference, sem, resolution=1.0 / (capacity * counts),
                         replicas=counts)  # fmt: skip
        out[f"{key}_z"] = z
    return out


def _scaling_error(fast: pd.DataFrame, exact: pd.DataFrame, capacity: int) -> pd.DataFrame:
    """Accelerated - exact KMC at every time both reached, per observable: the difference,
    its sem (the two ensembles are independent), z = difference / sem and L * difference (the
    coefficient of an O(1/L) error)."""
    both = fast.merge(exact, on="time", suffixes=("_accelerated", "_exact"))
    rows = []
    for key in LONG_OBSERVABLES:
        difference = both[f"{key}_accelerated"] - both[f"{key}_exact"]
        sem = np.hypot(both[f"{key}_sem_accelerated"], both[f"{key}_sem_exact"])
        with np.errstate(divide="ignore", invalid="ignore"):
            z = np.where(sem > 0, difference / sem, np.nan)
        rows.append(pd.DataFrame({
            "observable": key, "time": both["time"], "accelerated": both[f"{key}_accelerated"],
            "exact": both[f"{key}_exact"], "difference": difference, "sem": sem, "z": z,
            "capacity_times_difference": capacity * difference,
        }))  # fmt: skip
    return pd.concat(rows, ignore_index=True)


# ---------------------------------------------------------------------------- profiles
def _profile_frame(source: str, model: Model, density: np.ndarray) -> pd.DataFrame:
    return pd.DataFrame({
        "source": source,
        "plane": np.arange(model.n_planes),
        "rho_total": model.volume_fraction(density),
        "rho_small": density[0],
        "rho_big": density[1],
    })  # fmt: skip


def _kmc_profile_frame(model: Model, final: np.ndarray) -> pd.DataFrame:
    """Ensemble mean and sem over replicas of the last KMC profile."""
    total = model.volume_fraction(final)  # (R, K)
    frame = _profile_frame("kmc", model, final.mean(axis=0))
    frame["rho_total"] = total.mean(axis=0)
    frame["rho_total_sem"] = standard_error(total)
    frame["rho_small_sem"] = standard_error(final[:, 0])
    frame["rho_big_sem"] = standard_error(final[:, 1])
    return frame


def _log_h(model: Model, rho: np.ndarray) -> np.ndarray:
    """``log h(rho) = log D^b(rho) - log D^s(rho)`` (paper Eq. (12))."""
    small, big = model.species
    with np.errstate(divide="ignore"):
        return big.mobility.log(rho) - small.mobility.log(rho)


def _h0(model: Model, stationary: np.ndarray) -> tuple[float, float]:
    """h0 of paper Eq. (12) on every plane holding grains, and its relative spread.

    ``h0 = rho^b_k / (rho^s_k h(rho_k))`` must not depend on k when the two species feel the
    same gravity; with ``x_big != x_small`` it varies like ``(x_big/x_small)^k``.
    """
    rho = model.volume_fraction(stationary)
    ok = (stationary[0] > 1e-250) & (stationary[1] > 1e-250)
    log_h0 = np.log(stationary[1, ok]) - np.log(stationary[0, ok]) - _log_h(model, rho[ok])
    h0 = float(np.exp(np.median(log_h0)))
    return h0, float(np.max(np.abs(np.expm1(log_h0 - np.log(h0)))))


def _solution_curve(model: Model, h0: float, rho_max: float, n: int = 400) -> pd.DataFrame:
    """paper Eq. (12) as a curve: ``rho^b = rho h0 h / (1 + alpha h0 h)``, ``rho^s = rho - alpha
    rho^b``, for rho in (0, rho_max]."""
    alpha = float(model.sizes[1])
    rho = np.linspace(rho_max / n, rho_max, n)
    ratio = h0 * np.exp(_log_h(model, rho))
    big = rho * ratio / (1.0 + alpha * ratio)
    return pd.DataFrame({
        "source": "solution", "plane": np.nan, "rho_total": rho,
        "rho_small": rho - alpha * big, "rho_big": big,
    })  # fmt: skip


# ---------------------------------------------------------------------------- gravity grid
def _gravity_grid(ctx: RunContext, cfg: Config, masses: np.ndarray) -> pd.DataFrame:
    """Stationary segregation index over separate gravity ratios, one resumable task per x_small.

    The masses are those of the main run; the column height is ``[gravity_grid] n_planes``.
    """
    grid = cfg.gravity_grid
    n_planes = cfg.model.n_planes if grid.n_planes is None else grid.n_planes
    xs_small, xs_big = grid.x_small, grid.x_big
    parts = []
    for i, x_small in enumerate(xs_small):
        task, part = f"grid_{i}", f"parts/gravity_grid_{i}.csv"

        def row(part=part, x_small=x_small):
            rows = []
            for x_big in xs_big:
                model = cfg.model.build(n_planes=n_planes, x=x_small, x_big=x_big)
                profile = stationary_profile(model, (float(masses[0]), float(masses[1])))
                index = float(segregation_index(model, profile))
                centre = centre_of_mass(model, profile)
                rows.append({
                    "x_small": x_small, "x_big": x_big, "segregation_index": index,
                    "big_on_top": index > 0, "centre_small": centre[0], "centre_big": centre[1],
                    "top_volume": float(model.volume_fraction(profile)[-1]),
                })  # fmt: skip
            return {part: pd.DataFrame(rows)}, {"x_small": x_small, "n_planes": n_planes}

        parts.append(ctx.task(task, row)[part])
    return pd.concat(parts, ignore_index=True)
