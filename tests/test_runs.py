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


class _Replica:
    """What a progress reporter reads of a KMC replica: chain time, events, the chunks."""

    def __init__(self, t: float = 0.0, events: int = 0, final: float = 10.0):
        self.t, self.events, self.chunks = t, events, [(final / 2,), (final,)]


class _Clock:
    def __init__(self):
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def test_the_status_line_gives_time_reached_events_per_second_and_time_left():
    import io

    from kinetic._progress import Reporter

    clock, log = _Clock(), io.StringIO()
    reporter = Reporter("study: kmc_L400", 4, replicas=2, interval=1e6, stream=log, clock=clock)
    a, b = reporter.watch(_Replica()), reporter.watch(_Replica())
    clock.now, a.t, a.events, b.t, b.events = 10.0, 5.0, 1000, 3.0, 600
    # slowest replica at t = 3; 1600 events in 10 s; 20 - 8 chain time left at 0.8 per second
    assert reporter.status() == "t = 3 of 10, 0 of 4 chunks, 160 events/s, about 15 s left"
    reporter.update(2)
    clock.now, b.t, b.events = 20.0, 8.0, 1100
    assert reporter.status() == "t = 5 of 10, 2 of 4 chunks, 50 events/s, about 14 s left"
    reporter.close()
    first, last = log.getvalue().strip().splitlines()
    assert first.endswith("kinetic: study: kmc_L400: 2 replicas, 0 of 4 chunks done at the start")
    assert last.endswith("kinetic: study: kmc_L400: done after 20 s, 2 of 4 chunks, 105 events/s")


def test_a_resumed_replica_is_measured_from_where_it_was():
    """Events and chain time before this session are not this session's pace."""
    import io

    from kinetic._progress import Reporter

    clock = _Clock()
    reporter = Reporter("r", 2, replicas=2, done_replicas=1, interval=1e6, stream=io.StringIO(),
                        clock=clock)  # fmt: skip
    resumed = reporter.watch(_Replica(t=4.0, events=500))
    clock.now, resumed.t, resumed.events = 10.0, 6.0, 700
    assert reporter.status() == "t = 6 of 10, 0 of 2 chunks, 20 events/s, about 20 s left"
    reporter.close()


def test_status_lines_come_at_the_interval_and_bars_carry_the_label(monkeypatch):
    import io
    import time

    import tqdm

    from kinetic._progress import Reporter

    monkeypatch.setattr(tqdm.tqdm, "monitor_interval", 0)  # no monitor thread left behind

    log = io.StringIO()
    reporter = Reporter("study: task", 3, replicas=1, interval=0.05, stream=log)
    replica = reporter.watch(_Replica())
    for step in range(1, 4):
        replica.t, replica.events = 3.0 * step, 100 * step
        reporter.update()
        time.sleep(0.2)
    reporter.close()
    lines = log.getvalue().strip().splitlines()
    status = [line for line in lines if "events/s" in line and "left" in line]
    assert len(status) >= 3 and all("kinetic: study: task: t = " in s for s in status), lines
    assert all(line[:4].isdigit() and line[19] == "Z" for line in lines)

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    screen = Terminal()
    bar = Reporter("study: task", 3, stream=screen)
    bar.update(3)
    bar.close()
    assert "study: task: 100%" in screen.getvalue() and "kinetic:" not in screen.getvalue()


def test_the_task_a_fault_left_is_recorded_and_the_plan_kept(tmp_path):
    import pytest

    ctx = RunContext("kmc_vs_ode", {}, tmp_path, seed=1)
    started = []
    ctx.on_begin(lambda: started.append(True))
    ctx.plan(["a", "b"])
    assert not ctx.computing and started == [] and not any(tmp_path.iterdir())
    frame = pd.DataFrame({"x": [1.0]})
    ctx.task("a", lambda: ({"a.csv": frame}, {}))
    assert ctx.computing and started == [True]
    saved = json.loads((tmp_path / "progress.json").read_text())
    assert saved["planned"] == ["a", "b"] and list(saved["tasks"]) == ["a"]

    def broken():
        assert ctx.current_task == "b"
        raise ZeroDivisionError("bug")

    with pytest.raises(ZeroDivisionError):
        ctx.task("b", broken)
    assert ctx.stopped_in == "b" and ctx.current_task is None and started == [True]


def test_the_time_left_under_a_wall_budget_is_what_is_left_of_it():
    import io

    from kinetic._progress import Reporter

    clock = _Clock()
    reporter = Reporter("r", 2, replicas=1, budget=30.0, interval=1e6, stream=io.StringIO(),
                        clock=clock)  # fmt: skip
    replica = reporter.watch(_Replica(final=1e6))
    clock.now, replica.t, replica.events = 10.0, 1.0, 50
    assert reporter.status() == (
        "t = 1 of 1e+06, 0 of 2 chunks, 5 events/s, about 20 s left (the wall budget; the end "
        "at this pace in 115.7 d)"
    )
    reporter.close()


def test_paces_in_chunks_and_in_chain_time_that_disagree_give_both_estimates():
    """An accelerated run observed at log-spaced times to 1e12 was told 'about 2823795.7 d
    left' from its chain-time pace, seconds before it ended: where the pace in chunks says
    otherwise by more than tenfold, the line gives both."""
    import io

    from kinetic._progress import Reporter

    clock = _Clock()
    reporter = Reporter("r", 10, replicas=1, interval=1e6, stream=io.StringIO(), clock=clock)
    replica = reporter.watch(_Replica(final=1e12))
    clock.now, replica.t, replica.events = 10.0, 1e3, 5000
    reporter.update(5)  # half the chunks in 10 s: 10 s more at that pace; 1e10 s in chain time
    assert reporter.status() == (
        "t = 1000 of 1e+12, 5 of 10 chunks, 500 events/s, about 10 s to 115740.7 d left "
        "(the paces in chunks and in chain time disagree)"
    )
    budgeted = Reporter("r", 10, replicas=1, budget=60.0, interval=1e6, stream=io.StringIO(),
                        clock=clock)  # fmt: skip
    replica = budgeted.watch(_Replica(final=1e12))
    clock.now, replica.t, replica.events = 20.0, 1e3, 5000
    budgeted.update(5)
    assert budgeted.status() == (
        "t = 1000 of 1e+12, 5 of 10 chunks, 500 events/s, about 10 s to the wall budget left "
        "(the paces in chunks and in chain time disagree)"
    )
    reporter.close(), budgeted.close()
