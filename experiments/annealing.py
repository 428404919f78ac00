"""Annealing cycles: x stepped up and down from a loose packing (Nowak et al., PRE 57, 1971 (1998)).

The column starts loose (a uniform block, physics notes "Compaction") and x follows
:meth:`kinetic.Protocol.ramp`: up through ``levels`` and back down, ``dwell`` per level, for
``cycles`` cycles.  At the end of every dwell the bulk density ``M / (2<k> + 1)``
(:func:`kinetic.bulk_density`) is recorded for the master equation (paper Eq. (1), with the
mobility of paper Eq. (2)) and for the KMC ensemble (mean and standard error over replicas).  Beside
them the bulk density of the stationary state at each level (the minimum of the Lyapunov
functional, paper Eqs. (3), (4); :func:`kinetic.stationary_profile`) at the same mass.

What the study shows: the first up-branch is irreversible (the loose packing compacts while x
rises, so its density first grows with x and then falls); once x has visited the top level,
where relaxation is fast, the memory of the loose start is erased and every later cycle
retraces the same loop.  The loop is the stationary curve where the relaxation time is shorter
than the dwell (high x) and opens into a hysteresis loop at low x, where the slow
inverse-logarithmic compaction cannot follow the ramp (density on the way up above the way
down).

Outputs: ``branches.csv`` (solver = ode | kmc | stationary, cycle, direction = up | down |
initial | equilibrium, x, bulk_density, sem, time).  A branch holds one point per level: the top
level closes the up branch and opens the down branch of the same cycle, and the bottom level at
the start of cycle c + 1 also closes the down branch of cycle c.  ``parts/kmc_batch{b}.csv``
hold the per-replica bulk densities of each resumable KMC task.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import pairwise

import numpy as np
import pandas as pd

from kinetic import (
    Protocol,
    bulk_density,
    counts_from_density,
    solve_master,
    standard_error,
    stationary_profile,
)
from kinetic.workflow.config import (
    Algorithm,
    InitialTable,
    ModelTable,
    ProtocolTable,
    StudyConfig,
)
from kinetic.workflow.runs import RunContext
from kinetic.workflow.schema import setting

DESCRIPTION = "x ramped up and down from a loose packing: irreversible first branch, then a loop"


def branch_labels(n_levels: int, cycles: int) -> list[list[tuple[int, str, int]]]:
    """Branch labels ``(cycle, direction, level index)`` of every dwell of a ramp protocol.

    Dwell j of :meth:`Protocol.ramp` (levels up, then back down to ``levels[1]``, per cycle,
    and a final ``levels[0]``) gets one label, or two for the top level (end of the up branch,
    start of the down branch) and for the bottom level after the first cycle (end of the down
    branch of the previous cycle, start of the next up branch).

    Parameters
    ----------
    n_levels : int
        Number of x levels of the ramp (>= 2).
    cycles : int
        Number of up-and-down cycles.

    Returns
    -------
    list of list of (int, str, int)
        One list per dwell, ``2 (n_levels - 1) cycles + 1`` in all.
    """
    per = 2 * (n_levels - 1)
    labels = []
    for j in range(per * cycles + 1):
        cycle, p = divmod(j, per)
        here = []
        if j > 0 and p == 0:
            here.append((cycle, "down", 0))
        if cycle < cycles:
            if p <= n_levels - 1:
                here.append((cycle + 1, "up", p))
            if p >= n_levels - 1:
                here.append((cycle + 1, "down", per - p))
        labels.append(here)
    return labels


@dataclass(frozen=True, kw_only=True)
class KmcTable:
    """``[kmc]``: the KMC ensemble along the ramp."""

    capacity: int = setting(100, "plane capacity L (sites per plane)", ge=1)
    replicas: int = setting(16, "replicas in all (a multiple of batches)", ge=2)
    batches: int = setting(1, "resumable tasks the replicas are split into", ge=1)
    algorithm: Algorithm = setting("tree", "KMC event selection (same law, different speed)")

    def validate(self) -> None:
        if self.replicas % self.batches:
            raise ValueError(
                f"replicas must be a multiple of batches, got {self.replicas} and {self.batches}"
            )


@dataclass(frozen=True, kw_only=True)
class Config(StudyConfig):
    """The annealing study's config."""

    model: ModelTable = setting(doc="the model (x is set by the ramp: its first level)")
    initial: InitialTable = setting(doc="the loose initial block")
    protocol: ProtocolTable = setting(
        doc="the ramp (kind = 'ramp'): levels up then down, dwell per level, cycles"
    )
    kmc: KmcTable = setting(factory=KmcTable, doc="the KMC ensemble")

    def validate(self) -> None:
        super().validate()
        if self.protocol.kind != "ramp":
            raise ValueError("[protocol] kind must be 'ramp' for the annealing study")
        if any(b <= a for a, b in pairwise(self.protocol.levels)):
            raise ValueError("[protocol] levels must increase (the ramp goes up, then down)")


def _rows(solver, labels, levels, times, value, sem) -> list[dict]:
    rows = [{"solver": solver, "cycle": 0, "direction": "initial", "x": levels[0],
             "bulk_density": value[0], "sem": sem[0], "time": 0.0}]  # fmt: skip
    for j, here in enumerate(labels):
        for cycle, direction, level in here:
            rows.append({
                "solver": solver, "cycle": cycle, "direction": direction, "x": levels[level],
                "bulk_density": value[j + 1], "sem": sem[j + 1], "time": times[j + 1],
            })  # fmt: skip
    return rows


def run(ctx: RunContext) -> None:
    """Master equation, KMC batches (resumable tasks) and stationary states along the ramp.

    Parameters
    ----------
    ctx : RunContext
        Reads ``[model]``, ``[initial]`` (the loose block), ``[protocol]`` (kind = "ramp":
        levels, dwell, cycles) and ``[kmc]`` (capacity, replicas, batches, algorithm).  Each
        batch of ``replicas / batches`` replicas is one task, skipped by ``--resume``.
    """
    cfg: Config = ctx.settings
    levels = np.asarray(cfg.protocol.levels, dtype=float)
    model = cfg.model.build(x=float(levels[0]))
    kmc_cfg = cfg.kmc
    # the KMC starts from whole grains; the ODE and the stationary states from that state too
    counts = counts_from_density(model, cfg.initial.build(model), capacity=kmc_cfg.capacity)
    rho0 = counts / kmc_cfg.capacity
    protocol: Protocol = cfg.protocol.build()
    # Observe at t = 0 and at the end of every dwell (a switch time belongs to the segment it
    # ends: the state at t does not depend on x after t).
    times = cfg.protocol.dwell * np.arange(protocol.n_segments + 1, dtype=float)
    cycles = cfg.protocol.cycles or 1
    labels = branch_labels(levels.size, cycles)
    ctx.plan(f"kmc_batch{b}" for b in range(kmc_cfg.batches))
    ctx.begin()

    ode = solve_master(model, rho0, times, protocol=protocol, rtol=1e-9, atol=1e-13)
    if not ode.success:
        raise RuntimeError(f"master equation failed: {ode.status}")
    ode_bulk = np.ravel(bulk_density(model, ode.density))
    rows = _rows("ode", labels, levels, times, ode_bulk, np.full(times.size, np.nan))

    per_batch = kmc_cfg.replicas // kmc_cfg.batches
    parts = []
    for b in range(kmc_cfg.batches):
        task, part = f"kmc_batch{b}", f"parts/kmc_batch{b}.csv"

        def batch(task=task, part=part, b=b):
            # each batch draws from its own stream, seeded by ("kmc", b)
            kmc = ctx.kmc(
                task, model, counts=counts, times=times, capacity=kmc_cfg.capacity,
                replicas=per_batch, protocol=protocol, algorithm=kmc_cfg.algorithm,
                seed=ctx.seed_for("kmc", b),
            )  # fmt: skip
            if not kmc.success:
                raise RuntimeError(f"KMC task {task} stopped early: {kmc.status}")
            bulk = bulk_density(model, kmc.replicas)  # (replicas, times)
            frame = pd.DataFrame({
                "replica": np.repeat(b * per_batch + np.arange(per_batch), times.size),
                "time": np.tile(times, per_batch),
                "bulk_density": bulk.ravel(),
            })  # fmt: skip
            record = {"events": kmc.stats.events, "wall_time": kmc.stats.wall_time,
                      "capacity": kmc_cfg.capacity, "replicas": per_batch}  # fmt: skip
            return {part: frame}, record

        parts.append(ctx.task(task, batch)[part])
    samples = pd.concat(parts, ignore_index=True).pivot(
        index="replica", columns="time", values="bulk_density"
    )
    values = samples.to_numpy()
    kmc_mean = values.mean(axis=0)
    kmc_sem = standard_error(values)
    rows += _rows("kmc", labels, levels, times, kmc_mean, kmc_sem)

    mass = float(rho0.sum())
    for x in levels:
        eq = float(bulk_density(model, stationary_profile(model.with_x(float(x)), mass)))
        rows.append({"solver": "stationary", "cycle": 0, "direction": "equilibrium", "x": x,
                     "bulk_density": eq, "sem": np.nan, "time": np.inf})  # fmt: skip
    ctx.write_csv("branches.csv", pd.DataFrame(rows))
    ctx.info["mass"] = mass
    ctx.info["kmc_replicas"] = int(values.shape[0])
