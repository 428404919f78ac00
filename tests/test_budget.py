"""A run stopped early returns what it computed (issue 20, item 1): replicas advance together,
one chunk at a time, so a budget, a ``cancel`` or a signal leaves every replica up to a common
time, whatever the number of workers, and the exceptions carry that result.

The runs below ask for t = 1e9 last (hours of events): they always stop early, and the rows
before it take milliseconds.  ``BLOCK_EVENTS`` is made small so that pause points are dense.
"""

from __future__ import annotations

import signal
import threading

import helpers
import numpy as np
import pytest

from kinetic import Cancelled, Interrupted, Model, Trajectory, simulate_kmc
from kinetic import kmc as kmc_module

MODEL = Model.monodisperse(10, 0.5)
RHO = np.full(10, 0.5)
CHEAP = [0.5, 1.0]  # ~1e3 events per replica
KWARGS = dict(capacity=200, replicas=5, seed=7)
R = KWARGS["replicas"]
BACKSTOP = 60.0  # a budget that ends a run whose stop on request never came (a failure)


@pytest.fixture
def dense_pauses(monkeypatch):
    monkeypatch.setattr(kmc_module, "BLOCK_EVENTS", 2_000)


@pytest.fixture(scope="module")
def full():
    """The cheap rows, run to completion (one worker)."""
    simulate_kmc(MODEL, RHO, [0.1], capacity=8, seed=0)  # compile outside any budget
    run = simulate_kmc(MODEL, RHO, CHEAP, workers=1, **KWARGS)
    assert run.success
    return run


@pytest.mark.parametrize("workers", [1, 2])
def test_a_budget_with_more_replicas_than_workers_returns_the_rows_all_reached(
    dense_pauses, full, workers
):
    """Five replicas on one or two workers: the budget stops them on the way to t = 1e9, and
    every replica has the cheap rows, the uninterrupted run's numbers (before the replicas
    advanced together, the replicas not yet started made every row NaN)."""
    run = simulate_kmc(MODEL, RHO, [*CHEAP, 1e9], workers=workers, max_wall_time=1.0, **KWARGS)
    assert run.status_code == Trajectory.STATUS_BUDGET and run.observed == 2
    assert run.status.startswith("budget") and "observed up to t = 1" in run.status
    assert run.stats["replicas_observed"] == [2] * 5 and run.stats["workers"] == workers
    np.testing.assert_array_equal(run.replicas[:, :2], full.replicas)
    np.testing.assert_array_equal(run.density[:2], full.density)
    assert np.isnan(run.replicas[:, 2]).all() and np.isnan(run.density[2]).all()
    # every replica worked on the last chunk: each got its share of the budget
    assert run.stats["events"] > full.stats["events"] + 5 * 2_000


def test_replicas_advanced_together_give_the_same_numbers_for_any_workers():
    """Round-robin scheduling changes which thread runs which chunk, never a replica's
    numbers: bit for bit the same for 1, 2 and 3 workers (more replicas than workers, several
    chunks and a protocol switch)."""
    from kinetic import Protocol

    protocol = Protocol.steps([3.0], [0.5, 0.2])
    times = [1.0, 2.0, 5.0, 8.0]
    kwargs = dict(protocol=protocol, track_grains=True, **KWARGS)
    runs = [simulate_kmc(MODEL, RHO, times, workers=w, **kwargs) for w in (1, 2, 3)]
    for run in runs[1:]:
        np.testing.assert_array_equal(run.replicas, runs[0].replicas)
        np.testing.assert_array_equal(run.tracers["msd"], runs[0].tracers["msd"])
        assert run.stats["events"] == runs[0].stats["events"]


@pytest.mark.parametrize("workers", [1, 2])
def test_cancel_carries_the_rows_every_replica_reached(dense_pauses, full, monkeypatch, workers):
    cancel = threading.Event()
    helpers.when_all_replicas_observed(monkeypatch, 1, R, cancel.set)
    with pytest.raises(Cancelled) as caught:
        simulate_kmc(MODEL, RHO, [*CHEAP, 1e9], workers=workers, cancel=cancel,
                     max_wall_time=BACKSTOP, **KWARGS)  # fmt: skip
    run = caught.value.result
    assert isinstance(run, Trajectory)
    assert run.status_code == Trajectory.STATUS_CANCELLED and run.observed == 2
    assert run.status.startswith("cancelled after") and "observed up to t = 1" in run.status
    np.testing.assert_array_equal(run.replicas[:, :2], full.replicas)
    assert np.isnan(run.replicas[:, 2]).all() and np.isnan(run.density[2]).all()


def test_an_interrupt_carries_the_rows_every_replica_reached(dense_pauses, full, monkeypatch,
                                                             tmp_path):  # fmt: skip
    """SIGINT on a checkpointed run: Interrupted, after the save, with the result reached."""
    main = threading.main_thread().ident
    helpers.when_all_replicas_observed(
        monkeypatch, 1, R, lambda: signal.pthread_kill(main, signal.SIGINT)
    )
    path = tmp_path / "run.pkl"
    with pytest.raises(Interrupted) as caught:
        simulate_kmc(MODEL, RHO, [*CHEAP, 1e9], workers=2, checkpoint=path,
                     max_wall_time=BACKSTOP, **KWARGS)  # fmt: skip
    assert caught.value.checkpoint == path and path.is_file()
    run = caught.value.result
    assert run.status_code == Trajectory.STATUS_CANCELLED and run.observed == 2
    assert run.status.startswith("interrupted by SIGINT after")
    np.testing.assert_array_equal(run.replicas[:, :2], full.replicas)
    assert np.isnan(run.replicas[:, 2]).all()


def test_events_per_second_counts_this_sessions_events_only(dense_pauses, monkeypatch, tmp_path):
    """A run cancelled after t = 1 and resumed from its checkpoint: the resumed call's
    events/s is the events it executed itself over its own wall time, while ``events``
    counts every session's (the same total as an uninterrupted run)."""
    times = [*CHEAP, 100.0]  # the last chunk spans many pause points
    whole = simulate_kmc(MODEL, RHO, times, workers=2, **KWARGS)
    cancel = threading.Event()
    with monkeypatch.context() as patch:
        helpers.when_all_replicas_observed(patch, 1, R, cancel.set)
        path = tmp_path / "run.pkl"
        with pytest.raises(Cancelled) as caught:
            simulate_kmc(MODEL, RHO, times, workers=2, cancel=cancel, checkpoint=path,
                         max_wall_time=BACKSTOP, **KWARGS)  # fmt: skip
    before = caught.value.result.stats["events"]
    assert 0 < before < whole.stats["events"]
    resumed = simulate_kmc(MODEL, RHO, times, workers=2, checkpoint=path,
                           max_wall_time=BACKSTOP, **KWARGS)  # fmt: skip
    assert resumed.success and resumed.stats["events"] == whole.stats["events"]
    np.testing.assert_array_equal(resumed.replicas, whole.replicas)
    done_here = resumed.stats["events"] - before
    assert resumed.stats["session_events"] == done_here
    assert resumed.stats["events_per_second"] == pytest.approx(
        done_here / resumed.stats["wall_time"], rel=1e-12
    )
