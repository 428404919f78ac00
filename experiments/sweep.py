"""Parameter sweep: a KMC ensemble at every point of a grid, against the master equation.

The config's ``[sweep]`` table (see :mod:`kinetic.workflow.sweep`) declares the grid, the replicas
per point and the replicas per task; the tasks run on the local threads or, with ``--scheduler``,
on a Dask cluster (:mod:`kinetic.workflow.executors`).  Each point is reduced here, in this process,
as soon as its last block arrives: its files are written atomically and the point is recorded
as done, so an interrupted sweep resumed with ``--resume`` only runs what is missing.

Outputs, per point (``points/<slug>``, slug = the swept values, e.g. ``model.x=0.3``):
``<slug>.csv`` -- profiles: swept values, time, plane, species, mean, sem, ode, z, replicas;
``<slug>.observables.csv`` -- per-replica observables averaged (bulk density, centre of mass
per species, segregation index for two species): swept values, time, observable, species,
kmc, kmc_sem, ode, z, replicas.
At the end: ``summary.csv`` (all points' observables, in grid order) and ``points.csv`` (one
row per point: swept values, slug, replicas, blocks, events).  Timings and which worker
computed which block are in ``points/<slug>.blocks.json`` and ``meta.json`` only, so the CSVs
are identical bit for bit on any executor.
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd

from kinetic import Trajectory, solve_master, z_score
from kinetic.workflow.executors import executor_for
from kinetic.workflow.runs import RunContext
from kinetic.workflow.sweep import (
    Moments,
    Sweep,
    SweepConfig,
    kmc_inputs,
    replica_observables,
    run_sweep,
)

Config = SweepConfig  # the study's config schema

DESCRIPTION = "KMC ensembles over a parameter grid vs the master equation (local or Dask)"


def point_reducer(ctx: RunContext, sweep: Sweep):
    """The function :func:`kinetic.workflow.sweep.run_sweep` calls for each finished point's
    :class:`kinetic.Trajectory`: it solves the master equation at the point and writes the
    point's two CSV files."""
    keys = list(sweep.grid)
    settings = {p.slug: p.settings for p in sweep.points}  # parsed once, with the config

    def reduce_point(kmc: Trajectory) -> None:
        point = kmc.metadata["sweep"]
        model, rho0, times, protocol, _ = kmc_inputs(settings[point["slug"]])
        ode = solve_master(
            model, rho0, times, protocol=protocol, rtol=1e-10, atol=1e-14, top_tolerance=1.0
        )
        profiles = _profiles(kmc, ode.density)
        observables = _observables(kmc, replica_observables(model, ode.density[None]), model)
        for frame in (profiles, observables):
            for i, key in enumerate(keys):
                frame.insert(i, key, _cell(point["values"][key]))
            frame["replicas"] = kmc.stats.replicas
        ctx.write_csv(f"points/{point['slug']}.observables.csv", observables)
        ctx.write_csv(f"points/{point['slug']}.csv", profiles)
        ctx.write_dataset(f"points/{point['slug']}.nc", kmc)  # per-replica observables

    return reduce_point


def run(ctx: RunContext) -> None:
    sweep = Sweep(ctx.settings)
    keys = list(sweep.grid)
    ctx.plan(f"point:{p.slug}" for p in sweep.points)
    with executor_for(ctx.scheduler, ctx.workers) as executor:
        run_sweep(ctx, sweep, point_reducer(ctx, sweep), executor)

    summary = pd.concat(
        [ctx.read_csv(f"points/{p.slug}.observables.csv") for p in sweep.points],
        ignore_index=True,
    )
    ctx.write_csv("summary.csv", summary)
    rows = []
    for p in sweep.points:
        record = ctx.info["tasks"][f"point:{p.slug}"]
        rows.append({
            **{key: _cell(p.values[key]) for key in keys}, "slug": p.slug,
            "replicas": record["replicas"], "blocks": len(sweep.block_sizes()),
            "events": record["events"],
        })  # fmt: skip
    ctx.write_csv("points.csv", pd.DataFrame(rows))


def _cell(value):
    return json.dumps(value) if isinstance(value, list) else value


def _profiles(kmc: Trajectory, ode: np.ndarray) -> pd.DataFrame:
    mean, sem, stats = kmc.density, kmc.sem, kmc.stats  # stats: a kinetic.SweepPointStats
    index = pd.MultiIndex.from_product(
        [kmc.times, list(kmc.species), np.arange(mean.shape[-1])],
        names=["time", "species", "plane"],
    ).to_frame(index=False)
    frame = index[["time", "plane", "species"]].copy()
    frame["mean"] = mean.ravel()
    frame["sem"] = sem.ravel()
    frame["ode"] = ode.ravel()
    resolution = 1.0 / (stats.capacity * stats.replicas)  # one grain
    frame["z"] = z_score(
        frame["mean"], frame["ode"], frame["sem"], resolution=resolution, replicas=stats.replicas
    )
    return frame


def _observables(kmc: Trajectory, ode: dict, model) -> pd.DataFrame:
    """Mean and sem of the per-replica observables; the same observables of the ODE profile."""
    parts = []
    for name, per_replica in kmc.stats.replica_observables.items():
        samples = per_replica.reshape(*per_replica.shape[:2], -1)  # (R, T, columns)
        exact = ode[name].reshape(*ode[name].shape[:2], -1)[0]  # (T, columns)
        stats = Moments.of(samples)
        labels = ["all"] if per_replica.ndim == 2 else list(model.species_names)
        for j, species in enumerate(labels):
            parts.append(pd.DataFrame({
                "time": kmc.times, "observable": name, "species": species,
                "kmc": stats.mean[:, j], "kmc_sem": stats.sem[:, j], "ode": exact[:, j],
            }))  # fmt: skip
    frame = pd.concat(parts, ignore_index=True)
    # sem = 0 (every replica alike): the resolution of one grain, as for the profiles
    resolution = 1.0 / (kmc.stats.capacity * stats.n)
    frame["z"] = z_score(
        frame["kmc"], frame["ode"], frame["kmc_sem"], resolution=resolution, replicas=stats.n
    )
    return frame
