"""Segregation of big grains on top of small ones in the bidisperse model (paper Fig. 1).

Big grains occupy ``alpha = 2`` sites and are more frustrated, ``D^b = (D^s)^alpha``
(paper Eq. (9)).  The unique stationary state (paper Eq. (12)) is

    rho^b_k / rho^s_k = h0 h(rho_k),   h = D^b / D^s = (1-rho)^(alpha-1) exp(-(alpha-1)/(1-rho)),

with ``rho_k = rho^s_k + alpha rho^b_k``: dense (low) planes hold small grains, dilute (high)
planes big ones.  The study draws the paper's figure, rho^b_k and rho^s_k against rho_k, from
three independent sources: the exact stationary profile (:func:`kinetic.stationary_profile`),
the long-time state of the master equation (:func:`kinetic.solve_master`, paper Eq. (9)) and a late
KMC ensemble; follows the segregation index ``(<k>_b - <k>_s) / (<k>_b + <k>_s + 1)`` in time
from a mixed start; and maps its stationary sign over separate gravity ratios
(x_small, x_big) for the two species (the "rich phase space" the paper mentions after
paper Eq. (12)): big grains end on top (index > 0) unless they feel a much stronger gravity.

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
``summary.csv``
    One row: stationary, ODE and KMC indices, h0 and its spread over planes, the largest
    deviation of the ODE's last state from the stationary profile, KMC settings.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from kinetic import (
    Model,
    centre_of_mass,
    counts_from_density,
    segregation_index,
    solve_master,
    standard_error,
    stationary_profile,
    z_score,
)
from kinetic.workflow.config import (
    Algorithm,
    EnsembleConfig,
    OdeTable,
    TimesTable,
)
from kinetic.workflow.runs import RunContext
from kinetic.workflow.schema import setting

DESCRIPTION = (
    "Bidisperse segregation (paper Fig. 1): rho^b, rho^s vs rho from stationary, ODE and KMC; "
    "index in time; sign over (x_small, x_big)"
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
class Config(EnsembleConfig):
    """The segregation study's config."""

    ode: OdeTable = setting(factory=OdeTable, doc="master-equation tolerances")
    kmc: KmcTable = setting(factory=KmcTable, doc="the KMC ensemble")
    gravity_grid: GravityGridTable = setting(
        factory=GravityGridTable, doc="stationary segregation over separate gravities"
    )

    def validate(self) -> None:
        if self.model.kind != "bidisperse":
            raise ValueError("[model] kind must be 'bidisperse' for the segregation study")
        super().validate()


def run(ctx: RunContext) -> None:
    """Run the study: profiles, index in time, gravity grid (see the module docstring)."""
    cfg: Config = ctx.settings
    model = cfg.model.build()
    # the KMC starts from whole grains; the ODE and the stationary state from that state too
    counts = counts_from_density(model, cfg.initial.build(model), cfg.kmc.capacity)
    rho0 = counts / cfg.kmc.capacity
    masses = rho0.sum(axis=-1)
    times = cfg.times.build()
    ode_cfg = cfg.ode
    kmc_cfg = cfg.kmc
    kmc_times = kmc_cfg.times.build()
    times = np.union1d(times, kmc_times)  # the ODE is observed at the KMC times too
    batches = [f"kmc_batch{b}" for b in range(kmc_cfg.batches)]
    ctx.plan(batches + [f"grid_{i}" for i in range(len(cfg.gravity_grid.x_small))])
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
                task, model, counts, times, capacity=capacity, replicas=int(size),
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
            record = {"events": kmc.stats["events"], "wall_time": kmc.stats["wall_time"],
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
