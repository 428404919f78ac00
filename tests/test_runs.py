"""RunContext.task: the one resumable-task helper every study uses."""

from __future__ import annotations

import json

import pandas as pd

from kinetic.workflow.runs import RunContext


def test_a_task_is_computed_once_and_read_back(tmp_path):
    calls = []

    def compute():
        calls.append(1)
        frame = pd.DataFrame({"x": [0.1, 1 / 3], "n": [1, 2]})
        return {"parts/a.csv": frame, "parts/b.csv": frame.iloc[:1]}, {"events": 7}

    ctx = RunContext("kmc_vs_ode", {}, tmp_path, seed=1)
    first = ctx.task("job", compute)
    assert calls == [1] and sorted(first) == ["parts/a.csv", "parts/b.csv"]
    record = json.loads((tmp_path / "progress.json").read_text())["tasks"]["job"]
    assert record == {"events": 7, "files": ["parts/a.csv", "parts/b.csv"]}
    # a resumed run skips compute and gets the same numbers, as read from the files
    again = RunContext("kmc_vs_ode", {}, tmp_path, seed=1, resume=True)
    second = again.task("job", compute)
    assert calls == [1]
    for name in first:
        pd.testing.assert_frame_equal(first[name], second[name])
    assert again.info["tasks"]["job"]["events"] == 7
    # a fresh run (no --resume) computes again
    RunContext("kmc_vs_ode", {}, tmp_path, seed=1).task("job", compute)
    assert calls == [1, 1]
