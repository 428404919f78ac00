"""A sweep point's Trajectory carries typed statistics (kinetic.SweepPointStats) and its model,
and the sweep study reads those, not metadata keys; point files of earlier versions still load."""

from __future__ import annotations

import dataclasses
import json
import pickle

import numpy as np
import pandas as pd
import pytest
from kinetic.experiments import study_module

import kinetic
from kinetic import SweepPointStats, Trajectory
from kinetic.workflow.executors import LocalExecutor
from kinetic.workflow.runs import RunContext
from kinetic.workflow.sweep import Sweep, run_sweep

SWEEP = {
    "study": "sweep",
    "seed": 13,
    "model": {"kind": "monodisperse", "n_planes": 6, "x": 0.5, "alpha": 1.0},
    "initial": {"density": 0.5, "fill": 0.5},
    "times": {"values": [0.5, 5.0]},
    "kmc": {"capacity": 30, "algorithm": "tree"},
    "sweep": {"replicas": 8, "block": 3, "grid": {"model.x": [0.4], "kmc.capacity": [20]}},
}


@pytest.fixture(scope="module")
def point(tmp_path_factory) -> tuple[Sweep, Trajectory]:
    got: list[Trajectory] = []
    sweep = Sweep(SWEEP)
    ctx = RunContext("sweep", SWEEP, tmp_path_factory.mktemp("sweep"), seed=13, workers=1)
    run_sweep(ctx, sweep, got.append, LocalExecutor(1))
    (traj,) = got
    return sweep, traj


def test_a_point_holds_its_documented_stats_and_its_model(point):
    sweep, traj = point
    stats = traj.stats
    assert type(stats) is SweepPointStats
    # the point's own values (kmc.capacity swept to 20), not the base config's 30
    assert (stats.capacity, stats.replicas) == (20, 8)
    assert stats.replica_observables["bulk_density"].shape == (8, 2)
    for key in stats:  # attribute and key access agree; every key is a documented field
        assert getattr(stats, key) is stats[key]
        assert f"{key} :" in SweepPointStats.__doc__, key
    model = sweep.points[0].settings.model.build()
    assert traj.model.describe() == model.describe() and traj.model.x == 0.4
    assert "capacity :" in kinetic.KMCStats.__doc__ and "replicas :" in kinetic.KMCStats.__doc__


def test_a_point_round_trips_through_a_file_and_a_pickle(point, tmp_path):
    _, traj = point
    back = kinetic.load(kinetic.save(traj, tmp_path / "point.nc"))
    assert type(back.stats) is SweepPointStats and back.stats == traj.stats
    again = pickle.loads(pickle.dumps(traj))
    assert type(again.stats) is SweepPointStats and again.stats == traj.stats
    changed = dict(traj.stats.replica_observables)
    changed["bulk_density"] = changed["bulk_density"] + 1.0
    assert dataclasses.replace(traj.stats, replica_observables=changed) != traj.stats


def _without_size(stats) -> dict:
    """A point's statistics as an earlier version recorded them: events and the per-replica
    observables only (capacity and replicas were in the metadata)."""
    return {"events": stats.events, "replica_observables": dict(stats.replica_observables)}


def test_a_point_file_of_an_earlier_version_loads_with_typed_stats(point, tmp_path):
    _, traj = point
    dataset = traj.to_xarray()
    record = json.loads(dataset.attrs["kinetic_stats"])
    dataset.attrs["kinetic_stats"] = json.dumps(
        {k: v for k, v in record.items() if k not in ("capacity", "replicas")}
    )
    path = tmp_path / "old.nc"
    dataset.to_netcdf(path)
    old = kinetic.load(path)
    assert type(old.stats) is SweepPointStats and old.stats == traj.stats
    assert old.stats.capacity == old.metadata["capacity"] == 20


def test_a_point_pickled_by_an_earlier_version_loads_with_typed_stats(point):
    _, traj = point
    state = dict(traj.__dict__)
    del state["model"]
    state["stats"] = _without_size(traj.stats)
    old = Trajectory.__new__(Trajectory)
    old.__setstate__(state)
    assert type(old.stats) is SweepPointStats and old.stats == traj.stats
    assert old.model.describe() == traj.model.describe()


def test_the_sweep_study_reads_the_typed_fields_not_metadata(point, tmp_path):
    """The study's reducer writes the same CSVs for a point whose metadata lacks (or
    contradicts) capacity and replicas: it reads them from the point's SweepPointStats."""
    sweep, traj = point

    def csvs(kmc: Trajectory, name: str) -> dict[str, pd.DataFrame]:
        ctx = RunContext("sweep", SWEEP, tmp_path / name, seed=13, workers=1)
        study_module("sweep").point_reducer(ctx, sweep)(kmc)
        slug = sweep.points[0].slug
        return {
            suffix: pd.read_csv(tmp_path / name / "points" / f"{slug}{suffix}")
            for suffix in (".csv", ".observables.csv")
        }

    reference = csvs(traj, "typed")
    assert set(reference[".csv"]["replicas"]) == {8}
    assert np.isfinite(reference[".csv"]["z"]).all()  # the resolution of one grain is used
    for i, metadata in enumerate(
        (
            {k: v for k, v in traj.metadata.items() if k not in ("capacity", "replicas")},
            {**traj.metadata, "capacity": 1, "replicas": 2},
        )
    ):
        other = csvs(dataclasses.replace(traj, metadata=metadata), f"other{i}")
        for suffix, frame in reference.items():
            pd.testing.assert_frame_equal(other[suffix], frame)
