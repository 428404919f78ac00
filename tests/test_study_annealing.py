"""The annealing study end to end (smoke size): branch structure, KMC against the ODE, resume.

What is true in this model at the smoke parameters (levels 0.05 ... 0.9, dwell 300, 3 cycles,
M = 10 from a block of density 0.5): the loose start compacts while x rises, so the first up
branch lies below every later one; the top level x = 0.9 relaxes fast enough to erase the
memory of the loose start, so every later cycle retraces the same loop; at low x the loop is
open (on the way up the packing is denser than on the way down, both lagging the stationary
state), and on the way down the density rises as x falls.
"""

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from kinetic.cli import main

LEVELS = [0.05, 0.2, 0.4, 0.6, 0.8, 0.9]
CAPACITY = 100


@pytest.fixture(scope="module")
def out(smoke_run):
    return smoke_run("annealing")


@pytest.fixture(scope="module")
def branches(out):
    return pd.read_csv(out / "branches.csv")


def _branch(frame, solver, cycle, direction):
    rows = frame[(frame["solver"] == solver) & (frame["cycle"] == cycle)]
    rows = rows[rows["direction"] == direction]
    return rows.set_index("x").sort_index()


def test_every_branch_has_one_point_per_level(branches):
    for solver in ("ode", "kmc"):
        for cycle in (1, 2, 3):
            for direction in ("up", "down"):
                branch = _branch(branches, solver, cycle, direction)
                assert branch.index.to_list() == pytest.approx(LEVELS)
    start = branches[branches["direction"] == "initial"]
    assert np.allclose(start["bulk_density"], 0.5)  # a uniform block: rho_bulk = its density


def test_first_up_branch_is_irreversible(branches):
    first = _branch(branches, "ode", 1, "up")["bulk_density"]
    second = _branch(branches, "ode", 2, "up")["bulk_density"]
    gap = (second - first).to_numpy()
    assert np.all(gap[:-1] > 0.0)  # every level below the top is denser the second time
    assert gap[0] > 0.01
    end_of_first = _branch(branches, "ode", 1, "down")["bulk_density"].iloc[0]
    assert end_of_first - first.iloc[0] > 0.01  # same x = 0.05, before and after one cycle
    # On the first branch the density first rises with x, then falls (Nowak et al.).
    assert first.iloc[1] > first.iloc[0] and first.iloc[-1] < first.iloc[1]


def test_later_branches_retrace_one_loop(branches):
    for direction in ("up", "down"):
        b2 = _branch(branches, "ode", 2, direction)["bulk_density"]
        b3 = _branch(branches, "ode", 3, direction)["bulk_density"]
        assert np.max(np.abs(b3 - b2)) < 2e-3, direction
    d1 = _branch(branches, "ode", 1, "down")["bulk_density"]
    d2 = _branch(branches, "ode", 2, "down")["bulk_density"]
    assert np.max(np.abs(d2 - d1)) < 2e-3  # the top level erased the loose start


def test_loop_is_open_at_low_x_and_down_branch_compacts(branches):
    up = _branch(branches, "ode", 2, "up")["bulk_density"].to_numpy()
    down = _branch(branches, "ode", 2, "down")["bulk_density"].to_numpy()
    assert np.all(up[1:-1] > down[1:-1])  # hysteresis: the lag has opposite signs
    assert np.all(np.diff(down) < 0)  # falling x gives a denser packing
    stationary = _branch(branches, "stationary", 0, "equilibrium")["bulk_density"].to_numpy()
    assert np.all(np.diff(stationary) < 0)
    assert np.all(down[:-1] < stationary[:-1])  # compaction lags behind the stationary state


def test_kmc_follows_the_master_equation(branches):
    kmc = branches[branches["solver"] == "kmc"].set_index(["cycle", "direction", "x"])
    ode = branches[branches["solver"] == "ode"].set_index(["cycle", "direction", "x"])
    diff = (kmc["bulk_density"] - ode["bulk_density"]).abs()
    # Statistical error (4 sem) plus the finite-L bias of the mean (~0.4/L measured).
    assert np.all(diff <= 4.0 * kmc["sem"] + 1.0 / CAPACITY)
    first = _branch(branches, "kmc", 1, "up").iloc[0]
    second = _branch(branches, "kmc", 2, "up").iloc[0]
    combined = np.hypot(first["sem"], second["sem"])
    assert second["bulk_density"] - first["bulk_density"] > 4.0 * combined


def test_resume_skips_finished_tasks_and_reproduces(out, branches, tmp_path):
    out = Path(shutil.copytree(out, tmp_path / "run", copy_function=shutil.copy2))
    tasks = json.loads((out / "meta.json").read_text())["tasks"]
    assert sorted(tasks) == ["kmc_batch0", "kmc_batch1"]
    assert tasks["kmc_batch0"]["events"] != tasks["kmc_batch1"]["events"]  # own seeds
    parts = sorted((out / "parts").glob("kmc_batch*.csv"))
    stamps = [p.stat().st_mtime_ns for p in parts]
    args = ["run", "annealing", "--smoke", "-o", str(out), "--no-progress", "--resume"]
    assert main([*args, "--no-plot"]) == 0
    assert [p.stat().st_mtime_ns for p in parts] == stamps  # the KMC tasks were not rerun
    again = pd.read_csv(out / "branches.csv")
    pd.testing.assert_frame_equal(again, branches)
