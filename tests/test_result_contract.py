"""One result contract for every solver (issue 13, part 4).

Every solver returns a :class:`kinetic.Trajectory` with one row per requested time; a run that
stops early keeps those rows, NaN after the last time reached, with a ``status`` message and a
``status_code``; sweep points are Trajectories too; ``simulate_kmc`` only installs signal
handlers for a checkpointed run.
"""

from __future__ import annotations

import signal
import threading
import time

import numpy as np
import pytest
from helpers import kernel_started, sigint_main_thread_when

import kinetic
from kinetic import Model, Trajectory, simulate_kmc, solve_master
from kinetic import kmc as kmc_module
from kinetic import master as master_module
from kinetic.workflow.executors import LocalExecutor
from kinetic.workflow.runs import RunContext, kmc_record
from kinetic.workflow.sweep import Sweep, kmc_inputs, run_sweep


# ------------------------------------------------------------------ the Trajectory itself
def test_status_code_must_match_the_status():
    times, density = np.array([1.0]), np.zeros((1, 1, 3))
    assert Trajectory(times, density, ("grains",)).status_code == Trajectory.STATUS_SUCCESS
    failed = Trajectory(times, density, ("grains",), "failed: by hand")  # code inferred
    assert failed.status_code == Trajectory.STATUS_FAILED and not failed.success
    with pytest.raises(ValueError, match="status_code = 0 does not match"):
        Trajectory(times, density, ("grains",), "budget: stopped", status_code=0)
    with pytest.raises(ValueError, match="does not match"):
        Trajectory(times, density, ("grains",), "success", status_code=Trajectory.STATUS_BUDGET)
    # a code alone: the text is derived from it
    assert Trajectory(times, density, ("grains",), status_code=1).status == "budget"
    with pytest.raises(ValueError, match="status_code must be one of"):
        Trajectory(times, density, ("grains",), "odd", status_code=7)
    with pytest.raises(ValueError, match="one row per time"):
        Trajectory(np.array([1.0, 2.0]), density, ("grains",))


def test_observed_counts_the_leading_rows_reached():
    density = np.zeros((4, 1, 2))
    density[2:] = np.nan
    stopped = Trajectory(np.arange(4.0), density, ("g",), "budget: x", status_code=1)
    assert not stopped.success and stopped.observed == 2
    assert Trajectory(np.arange(4.0), np.zeros((4, 1, 2)), ("g",)).observed == 4


# ------------------------------------------------------------------ stopped runs: NaN rows
def test_budget_stopped_kmc_keeps_every_time_with_nan_rows():
    """A budget that runs out at once: t = 0 is observed without any kernel call, the rest is
    not reached; every requested time keeps its row and the unreached ones are NaN."""
    model = Model.monodisperse(6, 0.3)
    counts = np.array([20, 10, 5, 0, 0, 0])
    times = np.array([0.0, 1.0, 2.0])
    run = simulate_kmc(model, counts=counts, times=times, capacity=20, seed=2, workers=1,
                       track_grains=True, acceleration="bond-scaling",
                       max_wall_time=1e-12)  # fmt: skip
    assert run.status.startswith("budget") and run.status_code == Trajectory.STATUS_BUDGET
    assert not run.success and run.observed == 1
    np.testing.assert_array_equal(run.times, times)
    assert run.density.shape == (3, 1, 6) and run.replicas.shape == (1, 3, 1, 6)
    np.testing.assert_array_equal(run.density[0, 0], counts / 20)
    assert np.isnan(run.density[1:]).all() and np.isnan(run.replicas[:, 1:]).all()
    for key in ("msd", "mean_height"):
        assert run.tracers[key].shape[0] == 3, key
        assert np.isfinite(run.tracers[key][0]).all() and np.isnan(run.tracers[key][1:]).all()
    for key in ("bond_factors", "scaling_min", "scaling_median", "scaled_bonds"):
        assert run.stats[key].shape[0] == 3, key
        assert np.isfinite(run.stats[key][0]).all() and np.isnan(run.stats[key][1:]).all(), key
    record = kmc_record(run)
    assert record["time_reached"] == 0.0 and record["final_scaling_min"] == 1.0


def test_budget_spent_at_once_still_gives_every_replica_its_first_rows():
    """One worker, three replicas, a budget spent before the first kernel call: the replicas
    advance together chunk by chunk, so all three reach t = 0 (observed without a kernel
    call) before the budget stops the first at t = 1; t = 1 is NaN for every replica."""
    model = Model.monodisperse(6, 0.3)
    counts = np.array([20, 10, 5, 0, 0, 0])
    run = simulate_kmc(model, counts=counts, times=[0.0, 1.0], capacity=20,
                       replicas=3, seed=2, workers=1, max_wall_time=1e-12)  # fmt: skip
    assert run.status_code == Trajectory.STATUS_BUDGET and run.observed == 1
    assert run.times.size == 2 and run.replicas.shape == (3, 2, 1, 6)
    np.testing.assert_array_equal(run.replicas[:, 0, 0], np.tile(counts / 20, (3, 1)))
    assert np.isnan(run.density[1]).all() and np.isnan(run.replicas[:, 1]).all()
    assert run.stats["replicas_observed"] == [1, 1, 1]
    assert kmc_record(run)["time_reached"] == 0.0


def test_budget_stopped_kmc_rows_reached_are_those_of_the_full_run(monkeypatch):
    """Reached rows are the uninterrupted run's numbers; a completed run has code 0."""
    monkeypatch.setattr(kmc_module, "BLOCK_EVENTS", 2_000)  # many pause points
    model = Model.monodisperse(10, 0.5)
    rho = np.full(10, 0.5)
    kwargs = dict(capacity=200, replicas=2, seed=5, workers=2)
    full = simulate_kmc(model, rho, [0.5, 1.0], **kwargs)
    assert full.success and full.status_code == 0 and full.observed == 2
    # t = 1 takes ~1e3 events (milliseconds), t = 1e9 would take hours
    cut = simulate_kmc(model, rho, [0.5, 1.0, 1e9], max_wall_time=1.0, **kwargs)
    assert cut.status_code == Trajectory.STATUS_BUDGET and cut.observed == 2
    np.testing.assert_array_equal(cut.times, [0.5, 1.0, 1e9])
    np.testing.assert_array_equal(cut.replicas[:, :2], full.replicas)
    np.testing.assert_array_equal(cut.density[:2], full.density)
    assert np.isnan(cut.replicas[:, 2]).all() and np.isnan(cut.density[2]).all()


def test_failed_master_equation_keeps_every_time_with_nan_rows(monkeypatch):
    """The integrator fails in the second protocol segment: the first segment's rows hold the
    solution, the later ones NaN, with the failure's message and STATUS_FAILED."""
    real = master_module._scipy_segment

    def failing(model, y, t_start, *args):
        if t_start > 0.0:
            return y, False, f"failed at t = {t_start:g}: made to fail"
        return real(model, y, t_start, *args)

    model = Model.monodisperse(8, 0.5)
    rho0 = np.full(8, 0.5)
    protocol = kinetic.Protocol.steps([2.0], [0.5, 0.2])
    times = np.array([1.0, 2.0, 3.0, 4.0])
    kwargs = dict(protocol=protocol, method="BDF", top_tolerance=1.0)
    good = solve_master(model, rho0, times, **kwargs)
    monkeypatch.setattr(master_module, "_scipy_segment", failing)
    bad = solve_master(model, rho0, times, **kwargs)
    assert good.success and good.status_code == 0
    assert bad.status == "failed at t = 2: made to fail"
    assert bad.status_code == Trajectory.STATUS_FAILED and bad.observed == 2
    np.testing.assert_array_equal(bad.times, times)
    np.testing.assert_array_equal(bad.density[:2], good.density[:2])
    assert np.isnan(bad.density[2:]).all()


# ------------------------------------------------------------------ signal handlers
def test_no_signal_handler_without_a_checkpoint(tmp_path, monkeypatch):
    calls = []
    real = signal.signal
    monkeypatch.setattr(signal, "signal", lambda s, h: calls.append(s) or real(s, h))
    model = Model.monodisperse(4, 0.5)
    simulate_kmc(model, counts=np.array([4, 2, 0, 0]), times=[1.0], capacity=8, seed=0, workers=1)
    assert calls == []
    simulate_kmc(model, counts=np.array([4, 2, 0, 0]), times=[1.0], capacity=8, seed=0, workers=1,
                 checkpoint=tmp_path / "run.pkl")  # fmt: skip
    assert set(calls) == {signal.SIGINT, signal.SIGTERM}  # installed, then restored


class _Sentinel(Exception):
    pass


def test_sigint_without_checkpoint_reaches_the_callers_handler(monkeypatch):
    """Without a checkpoint SIGINT goes to the process's own handler (here one raising a
    sentinel; by default KeyboardInterrupt), and the replicas stop at their next pause.

    The signal goes once a replica is inside a kernel call, on a run sized to last hours
    (t = 1e9), so it always lands while the replicas run."""
    monkeypatch.setattr(kmc_module, "BLOCK_EVENTS", 20_000)
    started = kernel_started(monkeypatch)

    def handler(signum, frame):
        raise _Sentinel

    previous = signal.signal(signal.SIGINT, handler)
    try:
        sender = sigint_main_thread_when(started)
        with pytest.raises(_Sentinel):
            simulate_kmc(Model.monodisperse(8, 0.5), np.full(8, 0.4), [1e9], capacity=500,
                         replicas=2, workers=2, seed=1)  # fmt: skip
        assert sender.sent_at is not None, "the replicas never started"
        assert signal.getsignal(signal.SIGINT) is handler
        # the exception leaves the call only once the replicas' threads have stopped (at
        # their next pause): no kernel call in progress, no thread left running, without
        # waiting for it here
        assert started.active == 0
        assert started.threads and threading.main_thread() not in started.threads
        assert not [thread for thread in started.threads if thread.is_alive()]
        sender.join(10)
    finally:
        signal.signal(signal.SIGINT, previous)


def test_sigint_while_the_workers_start_waits_for_them_and_stops_them(monkeypatch):
    """A SIGINT sent while the worker threads are being started (here: as soon as the first
    has started, before the second) is held back until every worker has started, then
    reaches the caller's handler; no worker is left running or unjoined when it propagates
    (the cause of the flaky "cannot join thread before it is started": an interrupt inside
    ``Thread.start`` left a worker half-started that nobody joined)."""
    monkeypatch.setattr(kmc_module, "BLOCK_EVENTS", 20_000)
    calls: list[float] = []

    def handler(signum, frame):
        calls.append(signum)
        raise _Sentinel

    real_start = threading.Thread.start
    workers: list[threading.Thread] = []

    def start(self):
        real_start(self)
        if self.name.startswith("kinetic-replicas"):
            workers.append(self)
            if len(workers) == 1:
                signal.pthread_kill(threading.main_thread().ident, signal.SIGINT)

    monkeypatch.setattr(threading.Thread, "start", start)
    previous = signal.signal(signal.SIGINT, handler)
    try:
        with pytest.raises(_Sentinel):
            simulate_kmc(Model.monodisperse(8, 0.5), np.full(8, 0.4), [1e9], capacity=500,
                         replicas=2, workers=2, seed=1)  # fmt: skip
        assert calls == [signal.SIGINT]
        assert len(workers) == 2, "the signal cut the workers' start-up short"
        assert not [thread for thread in workers if thread.is_alive()], workers
    finally:
        signal.signal(signal.SIGINT, previous)


def test_an_interrupt_while_the_caller_waits_propagates_after_the_threads_end():
    """The pool's waiting survives an exception raised in it: the interrupt propagates only
    once every worker has ended (here 0.2 s after ``stop``, its way to the next pause).
    Waiting in ``Thread.join`` would not do: an exception raised inside it marks the running
    thread as stopped (Python 3.11), and the interrupt would leave it running."""
    from kinetic._ensemble import _run_threads

    stop = threading.Event()
    ended: list[bool] = []

    def target():
        stop.wait(30)
        time.sleep(0.2)
        ended.append(True)

    def handler(signum, frame):
        raise _Sentinel

    def send():
        time.sleep(0.3)  # the caller is waiting by then
        signal.pthread_kill(threading.main_thread().ident, signal.SIGINT)

    previous = signal.signal(signal.SIGINT, handler)
    try:
        threading.Thread(target=send, daemon=True).start()
        with pytest.raises(_Sentinel):
            _run_threads(target, 1, stop)
        assert stop.is_set() and ended == [True]
    finally:
        signal.signal(signal.SIGINT, previous)


# ------------------------------------------------------------------ sweep points
SWEEP = {
    "study": "sweep",
    "seed": 11,
    "model": {"kind": "monodisperse", "n_planes": 6, "x": 0.5, "alpha": 1.0},
    "initial": {"density": 0.5, "fill": 0.5},
    "times": {"values": [0.5, 5.0]},
    "kmc": {"capacity": 30, "algorithm": "tree"},
    "sweep": {"replicas": 4, "grid": {"model.x": [0.3, 0.6]}},
}


def _sweep_trajectories(tmp_path, cfg) -> tuple[Sweep, list[Trajectory]]:
    got: list[Trajectory] = []
    sweep = Sweep(cfg)
    ctx = RunContext("sweep", cfg, tmp_path, seed=cfg["seed"], workers=1)
    run_sweep(ctx, sweep, got.append, LocalExecutor(1))
    return sweep, got


def test_sweep_points_are_trajectories_like_simulate_kmc(tmp_path):
    """One block per point: the point's Trajectory is the seeded ensemble's."""
    sweep, got = _sweep_trajectories(tmp_path, SWEEP)
    assert len(got) == 2
    for point, traj in zip(sweep.points, got, strict=True):
        assert isinstance(traj, Trajectory)
        task = sweep.tasks(point, SWEEP["seed"])[0]
        model, rho0, times, _, kwargs = kmc_inputs(point.config)
        direct = simulate_kmc(model, rho0, times, replicas=4, seed=task.seed, workers=1, **kwargs)
        np.testing.assert_array_equal(traj.times, direct.times)
        assert traj.species == direct.species
        np.testing.assert_allclose(traj.density, direct.density, rtol=0, atol=1e-15)
        np.testing.assert_allclose(traj.sem, direct.sem, rtol=1e-12, atol=1e-15)
        assert traj.success and traj.status_code == 0 and traj.observed == 2
        for key in ("solver", "model", "protocol", "capacity", "replicas", "algorithm"):
            assert traj.metadata[key] == direct.metadata[key], key
        assert traj.metadata["sweep"]["values"] == dict(point.values)
        assert traj.metadata["sweep"]["slug"] == point.slug
        assert traj.stats["events"] == direct.stats["events"]
        np.testing.assert_array_equal(
            traj.stats["replica_observables"]["bulk_density"],
            kinetic.bulk_density(model, direct.replicas),
        )
        # the same object as simulate_kmc's: its observables rebuild the model from metadata
        frame = traj.observables(lowest=2, replicas=False)
        np.testing.assert_allclose(frame["bulk_density"], kinetic.bulk_density(model, traj.density))


def test_sweep_point_counts_every_block(tmp_path):
    cfg = {**SWEEP, "sweep": {"replicas": 5, "block": 2, "grid": {"model.x": [0.4]}}}
    _, (traj,) = _sweep_trajectories(tmp_path, cfg)
    assert traj.metadata["replicas"] == 5 and traj.metadata["sweep"]["blocks"] == 3
    assert traj.stats["replica_observables"]["bulk_density"].shape == (5, 2)
