"""A sweep's points are parsed once, with the sweep's config, and travel typed from there.

Every call of kinetic.workflow.schema.parse is counted (in every module that imported it):
reading the config checks each grid point once, and running the whole sweep -- tasks on the
local executor, blocks combined, trajectories made, the study's reducer -- parses nothing.
"""

from __future__ import annotations

import copy
import json
import pickle
import sys
from pathlib import Path

import pytest
from kinetic.experiments import study_module

import kinetic.workflow.schema as schema
from kinetic.workflow.runs import RunContext
from kinetic.workflow.sweep import PointConfig, Sweep, SweepConfig, kmc_inputs

BASE = {
    "study": "sweep",
    "seed": 5,
    "model": {"kind": "monodisperse", "n_planes": 6, "x": 0.5, "alpha": 1.0},
    "initial": {"density": 0.5, "fill": 0.5},
    "times": {"values": [0.5, 5.0]},
    "kmc": {"capacity": 20, "algorithm": "tree"},
    "sweep": {"replicas": 4, "block": 2, "grid": {"model.x": [0.3, 0.6], "kmc.capacity": [20, 30]}},
}
POINTS, BLOCKS = 4, 2


@pytest.fixture
def parse_calls(monkeypatch):
    """Every call of schema.parse as (schema, partial), in whichever module it is called from."""
    calls: list[tuple[type, bool]] = []
    original = schema.parse

    def counting(target, raw, where="", *, partial=False, also=()):
        calls.append((target, partial))
        return original(target, raw, where, partial=partial, also=also)

    for module in list(sys.modules.values()):
        name = getattr(module, "__name__", "") or ""
        if (name.startswith(("kinetic", "experiments"))) and getattr(
            module, "parse", None
        ) is original:
            monkeypatch.setattr(module, "parse", counting)
    return calls


def whole_points(calls) -> int:
    return sum(1 for target, partial in calls if target is PointConfig and not partial)


def test_each_point_is_parsed_once_and_the_run_parses_nothing(parse_calls, tmp_path):
    settings = schema.parse(SweepConfig, copy.deepcopy(BASE))
    assert whole_points(parse_calls) == POINTS  # the config's check: each point once
    parse_calls.clear()

    ctx = RunContext("sweep", BASE, tmp_path, seed=BASE["seed"], workers=2, settings=settings)
    study_module("sweep").run(ctx)
    ctx.write_meta(complete=True)
    meta = json.loads((Path(tmp_path) / "meta.json").read_text())
    assert meta["sweep"]["tasks_run"] == POINTS * BLOCKS  # the tasks really ran here
    assert parse_calls == []  # executor, kmc_inputs, PointResult, the reducer: no parse


def test_points_and_tasks_hold_the_typed_config():
    settings = schema.parse(SweepConfig, copy.deepcopy(BASE))
    sweep = Sweep(settings)
    for (values, point_settings), point in zip(settings.grid_points, sweep.points, strict=True):
        assert point.values == values and point.settings is point_settings
        assert point.config == schema.to_dict(point_settings)  # plain data, for files
        # the [kmc] keys in their earlier order: tasks keep the fingerprints of saved blocks
        assert list(point.config["kmc"]) == ["capacity", "algorithm", "acceleration"]
        for task in sweep.tasks(point, 5):
            assert task.settings is point_settings
            # what crosses to a Dask worker: the task pickled as it is
            again = pickle.loads(pickle.dumps(task, protocol=5))
            assert again.settings == point_settings
            assert again.fingerprint() == task.fingerprint()


def test_kmc_inputs_of_a_mapping_and_of_the_typed_config_agree():
    """A point's config read back from a file (plain data) gives the same inputs."""
    import numpy as np

    point = Sweep(copy.deepcopy(BASE)).points[-1]
    typed = kmc_inputs(point.settings)
    plain = kmc_inputs(json.loads(json.dumps(point.config)))
    assert typed[0].describe() == plain[0].describe()
    for a, b in zip(typed[1:3], plain[1:3], strict=True):
        np.testing.assert_array_equal(a, b)
    assert typed[3] is None and plain[3] is None
    assert typed[4] == plain[4] == {"capacity": 30, "algorithm": "tree", "acceleration": None}
