"""Parameter sweeps (kinetic.workflow.sweep) on the local executor: grid, seeds, reduction, resume.

The Dask side, with real scheduler and worker processes, is in test_sweep_cluster.py.
"""

from __future__ import annotations

import copy
import filecmp
import json
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import interrupt_after_first_point, kernel_started, sigint_main_thread_when
from kinetic.experiments import config_path, study_module

import kinetic
from kinetic.workflow.config import ConfigError, load_config
from kinetic.workflow.executors import LocalExecutor, executor_for
from kinetic.workflow.runs import RunContext
from kinetic.workflow.schema import parse
from kinetic.workflow.sweep import (
    Moments,
    Sweep,
    compiled_kernel_count,
    kmc_inputs,
    run_block,
    run_sweep,
    warm_up_kernels,
)

BASE = {
    "study": "sweep",
    "seed": 11,
    "model": {"kind": "monodisperse", "n_planes": 8, "x": 0.5, "alpha": 1.0},
    "initial": {"density": 0.5, "fill": 0.5},
    "times": {"values": [0.5, 5.0]},
    "kmc": {"capacity": 40, "algorithm": "tree"},
    "sweep": {"replicas": 8, "block": 4, "grid": {"model.x": [0.3, 0.6], "kmc.capacity": [30, 60]}},
}


def config(**sweep_changes):
    cfg = copy.deepcopy(BASE)
    cfg["sweep"].update(sweep_changes)
    return cfg


def csv_files(outdir: Path) -> list[str]:
    return sorted(str(p.relative_to(outdir)) for p in outdir.rglob("*.csv"))


def assert_same_csvs(a: Path, b: Path) -> None:
    files = csv_files(a)
    assert files == csv_files(b)
    assert files, "no CSV written"
    for name in files:
        assert filecmp.cmp(a / name, b / name, shallow=False), name


def run_study(cfg, outdir, *, workers=1, resume=False, seed=None):
    ctx = RunContext("sweep", cfg, outdir, seed=cfg["seed"] if seed is None else seed,
                     resume=resume, workers=workers,
                     settings=parse(study_module("sweep").Config, cfg))  # fmt: skip
    study_module("sweep").run(ctx)
    ctx.write_meta(complete=True)
    return json.loads((Path(outdir) / "meta.json").read_text())


# ------------------------------------------------------------------ grid and config errors
def test_grid_is_the_cartesian_product_of_overrides():
    sweep = Sweep(config())
    assert [dict(p.values) for p in sweep.points] == [
        {"model.x": 0.3, "kmc.capacity": 30},
        {"model.x": 0.3, "kmc.capacity": 60},
        {"model.x": 0.6, "kmc.capacity": 30},
        {"model.x": 0.6, "kmc.capacity": 60},
    ]
    point = sweep.points[1]
    assert point.config["model"] == {**BASE["model"], "x": 0.3}
    assert point.config["kmc"] == {"capacity": 60, "algorithm": "tree", "acceleration": "none"}
    assert "sweep" not in point.config
    assert point.slug == "model.x=0.3_kmc.capacity=60"
    assert sweep.n_tasks == 4 * 2


def test_no_grid_is_one_point():
    cfg = config()
    del cfg["sweep"]["grid"]
    sweep = Sweep(cfg)
    assert len(sweep.points) == 1 and sweep.points[0].slug == ""


@pytest.mark.parametrize(
    ("replicas", "block", "sizes"),
    [(8, 4, [4, 4]), (10, 4, [4, 4, 2]), (3, 8, [3]), (5, 1, [1] * 5)],
)
def test_block_sizes(replicas, block, sizes):
    sweep = Sweep(config(replicas=replicas, block=block))
    assert sweep.block_sizes() == sizes
    tasks = sweep.tasks(sweep.points[0], 11)
    assert [t.replicas for t in tasks] == sizes
    assert [t.key for t in tasks] == [f"{sweep.points[0].slug}/b{b}" for b in range(len(sizes))]


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"replicas": None}, "missing key 'replicas' in [sweep]"),
        ({"replicas": 0}, "[sweep] replicas must be an integer >= 1, got 0"),
        ({"block": 2.5}, "[sweep] block must be an integer >= 1, got 2.5"),
        ({"grid": {"seed": [1, 2]}}, 'must be "table.key"'),
        ({"grid": {"nosuch.x": [1]}}, '"nosuch.x": unknown table [nosuch]'),
        ({"grid": {"model.aplha": [1.0]}}, "unknown key 'aplha' in [model]; did you mean 'alpha'"),
        ({"grid": {"model.n_planes": [8.5]}}, "[model] n_planes must be an integer"),
        ({"grid": {"model": [1.0]}}, 'must be "table.key"'),
        ({"grid": {"kmc.bond_scaling": [1.0]}}, "[kmc.bond_scaling] must be a table"),
        ({"grid": {"model.x": []}}, "non-empty array"),
        ({"grid": {"model.x": 0.3}}, "non-empty array"),
        ({"grid": {"model.x": [0.3, 0.3]}}, "lists a value twice"),
        ({"colour": "red"}, "unknown key 'colour' in [sweep]"),
    ],
)
def test_bad_sweep_tables_are_refused(change, message):
    cfg = config(**change)
    if cfg["sweep"].get("replicas", 1) is None:
        del cfg["sweep"]["replicas"]
    with pytest.raises(ConfigError, match=re.escape(message)):
        Sweep(cfg)


def test_missing_sweep_table():
    cfg = config()
    del cfg["sweep"]
    with pytest.raises(ConfigError, match=r"missing key 'sweep' at the top level"):
        Sweep(cfg)


@pytest.mark.parametrize(
    ("grid", "message"),
    [
        ({"model.x": [0.3, 2.0]}, r'"model.x": \[model\] x must be a number >= 0 and <= 1'),
        ({"kmc.capacity": [40, 0]}, r"\[kmc\] capacity must be an integer >= 1, got 0"),
        ({"kmc.algorithm": ["tree", "magic"]}, r"algorithm must be one of .*got 'magic'"),
        ({"kmc.colour": ["red"]}, r"unknown key 'colour' in \[kmc\]"),
        # a cross-key rule only the whole point can break: named by the point
        (
            {"kmc.algorithm": ["tree", "rejection"]},
            r"sweep point kmc.algorithm=rejection: \[kmc\] acceleration 'bond-scaling' needs",
        ),
    ],
)
def test_bad_point_is_refused_before_any_work(tmp_path, grid, message):
    cfg = config(grid=grid)
    cfg["kmc"]["acceleration"] = "bond-scaling"
    with pytest.raises(ConfigError, match=message):
        run_study(cfg, tmp_path)
    assert not list(tmp_path.rglob("*.pkl")) and not (tmp_path / "points").exists()


# ------------------------------------------------------------------ seeds
def test_task_seed_depends_on_seed_point_and_block_only():
    sweep = Sweep(config())
    keys = set()
    for point in sweep.points:
        for task in sweep.tasks(point, 11):
            keys.add((task.entropy, task.spawn_key))
    assert len(keys) == sweep.n_tasks  # all distinct

    # the same point in another grid (other points, other key order) gets the same seeds
    other = Sweep(config(grid={"kmc.capacity": [60, 90], "model.x": [0.6, 0.3, 0.45]}))
    same = next(p for p in other.points if dict(p.values) == {"model.x": 0.3, "kmc.capacity": 60})
    mine = sweep.points[1]
    assert [(t.entropy, t.spawn_key) for t in other.tasks(same, 11)] == [
        (t.entropy, t.spawn_key) for t in sweep.tasks(mine, 11)
    ]
    # the study seed is the entropy; the spawn key is the point's digest and the block
    seeded_11, seeded_12 = other.tasks(same, 11)[0], other.tasks(same, 12)[0]
    assert seeded_11.entropy != seeded_12.entropy
    assert seeded_11.spawn_key == seeded_12.spawn_key == (*same.seed_words(), 0)


def test_block_result_is_the_seeded_ensemble():
    sweep = Sweep(config())
    task = sweep.tasks(sweep.points[2], 11)[1]
    result = run_block(task)
    model, rho0, times, _, kwargs = kmc_inputs(task.config)
    seed = np.random.SeedSequence(11, spawn_key=(*sweep.points[2].seed_words(), 1))
    direct = kinetic.simulate_kmc(
        model, rho0, times, replicas=task.replicas, seed=seed, workers=1, **kwargs
    )
    assert kwargs["capacity"] == 30 and model.x == 0.6
    assert result.density.n == task.replicas == 4
    np.testing.assert_allclose(result.density.mean, direct.density, rtol=0, atol=1e-15)
    np.testing.assert_allclose(result.density.sem, direct.sem, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(
        result.observables["bulk_density"], kinetic.bulk_density(model, direct.replicas)
    )
    assert result.events == direct.stats["events"]
    assert result.fingerprint == task.fingerprint()


@pytest.mark.parametrize("split", [[1, 9], [5, 5], [3, 3, 4], [1] * 10])
def test_moments_combine_like_the_whole_sample(rng, split):
    samples = rng.random((10, 3, 4))
    parts = np.split(samples, np.cumsum(split)[:-1])
    combined = Moments.of(parts[0])
    for part in parts[1:]:
        combined = combined.combine(Moments.of(part))
    assert combined.n == 10
    np.testing.assert_allclose(combined.mean, samples.mean(axis=0), rtol=1e-14)
    np.testing.assert_allclose(combined.sem, samples.std(axis=0, ddof=1) / np.sqrt(10), rtol=1e-12)
    assert np.isnan(Moments.of(samples[:1]).sem).all()


def test_kernels_compile_once_per_process():
    warm_up_kernels(("tree", "composition"))
    before = compiled_kernel_count()
    assert before > 0
    cfg = config(grid={"kmc.algorithm": ["tree", "composition"]})
    sweep = Sweep(cfg)
    results = [run_block(t) for p in sweep.points for t in sweep.tasks(p, 1)]
    assert [r.compiled for r in results] == [0] * len(results)
    assert compiled_kernel_count() == before


def test_accelerated_points_are_the_accelerated_ensemble():
    """``kmc.acceleration`` and ``kmc.bond_scaling`` settings reach simulate_kmc, and the
    margin can be swept like any other key."""
    cfg = config(grid={"kmc.bond_scaling.margin": [50.0, 200.0]})
    cfg["kmc"]["acceleration"] = "bond-scaling"
    cfg["times"] = {"values": [0.5, 5.0, 1e5]}
    sweep = Sweep(cfg)
    assert sweep.algorithms() == {"tree+bond-scaling"}
    warm_up_kernels(sweep.algorithms())
    for point, margin in zip(sweep.points, (50.0, 200.0), strict=True):
        task = sweep.tasks(point, 11)[0]
        result = run_block(task)
        assert result.compiled == 0
        model, rho0, times, _, kwargs = kmc_inputs(task.config)
        assert kwargs["acceleration"] == kinetic.BondScaling(margin=margin)
        direct = kinetic.simulate_kmc(
            model, rho0, times, replicas=task.replicas, seed=task.seed, workers=1, **kwargs
        )
        np.testing.assert_array_equal(result.density.mean, direct.density)
        assert result.events == direct.stats["events"]
        assert direct.stats["scaled_bonds"][-1] > 0


@pytest.mark.parametrize(
    ("kmc", "message"),
    [
        ({"acceleration": "turbo"}, "acceleration must be one of 'none', 'bond-scaling'"),
        (
            {"acceleration": "bond-scaling", "bond_scaling": {"margn": 5}},
            "unknown key 'margn' in [kmc.bond_scaling]; did you mean 'margin'",
        ),
        (
            {"acceleration": "bond-scaling", "bond_scaling": {"margin": 0}},
            "[kmc.bond_scaling] margin must be a number > 0",
        ),
        ({"acceleration": "bond-scaling", "algorithm": "rejection"}, "not 'rejection'"),
        ({"bond_scaling": {"margin": 5.0}}, "acceleration = 'none'"),
    ],
)
def test_bad_acceleration_settings_are_refused_before_any_work(kmc, message):
    cfg = config()
    cfg["kmc"].update(kmc)
    with pytest.raises(ConfigError, match=re.escape(message)):
        Sweep(cfg)


# ------------------------------------------------------------------ running sweeps locally
def test_same_csvs_for_any_number_of_workers(tmp_path):
    meta1 = run_study(config(), tmp_path / "w1", workers=1)
    meta3 = run_study(config(), tmp_path / "w3", workers=3)
    assert_same_csvs(tmp_path / "w1", tmp_path / "w3")
    for meta in (meta1, meta3):
        record = meta["sweep"]
        assert record["executor"] == "local" and record["scheduler"] is None
        assert record["points"] == 4 and record["tasks"] == 8 and record["tasks_run"] == 8
        assert sorted(record["computed"]) == sorted(
            t.key for p in Sweep(config()).points for t in Sweep(config()).tasks(p, 11)
        )
    threads = {c["worker"] for c in meta3["sweep"]["computed"].values()}
    assert len(threads) > 1  # really ran on several threads
    assert not list((tmp_path / "w1").rglob("*.pkl"))  # blocks removed once their point is done


def test_point_files_hold_all_replicas_of_the_point(tmp_path):
    """The point's mean and sem are those of its blocks' replicas taken together."""
    run_study(config(), tmp_path)
    import pandas as pd

    sweep = Sweep(config())
    point = sweep.points[3]
    blocks = []
    for task in sweep.tasks(point, 11):
        model, rho0, times, _, kwargs = kmc_inputs(task.config)
        run = kinetic.simulate_kmc(
            model, rho0, times, replicas=task.replicas, seed=task.seed, workers=1, **kwargs
        )
        blocks.append(run.replicas)
    replicas = np.concatenate(blocks)
    assert replicas.shape[0] == 8
    frame = pd.read_csv(tmp_path / "points" / f"{point.slug}.csv")
    assert list(frame.columns[:2]) == ["model.x", "kmc.capacity"]
    assert set(frame["model.x"]) == {0.6} and set(frame["replicas"]) == {8}
    mean = replicas.mean(axis=0)  # (T, S, K), rows ordered time, species, plane
    sem = replicas.std(axis=0, ddof=1) / np.sqrt(8)
    np.testing.assert_allclose(frame["mean"], mean.ravel(), rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(frame["sem"], sem.ravel(), rtol=1e-10, atol=1e-15)
    observables = pd.read_csv(tmp_path / "points" / f"{point.slug}.observables.csv")
    bulk = observables[observables["observable"] == "bulk_density"]
    per_replica = kinetic.bulk_density(model, replicas)
    np.testing.assert_allclose(bulk["kmc"], per_replica.mean(axis=0), rtol=1e-13)
    np.testing.assert_allclose(
        bulk["kmc_sem"], per_replica.std(axis=0, ddof=1) / np.sqrt(8), rtol=1e-10
    )
    points = pd.read_csv(tmp_path / "points.csv")
    assert list(points["slug"]) == [p.slug for p in sweep.points]
    assert list(points["replicas"]) == [8] * 4 and list(points["blocks"]) == [2] * 4
    summary = pd.read_csv(tmp_path / "summary.csv")
    assert len(summary) == 4 * len(observables)


class _Shuffled:
    """An executor that runs the tasks serially and returns them in a random order."""

    kind, address = "local", None

    def __init__(self, seed):
        self.rng = np.random.default_rng(seed)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def run(self, tasks, on_result, *, algorithms):
        results = [run_block(t) for t in tasks]
        for i in self.rng.permutation(len(results)):
            on_result(results[i])


@pytest.mark.parametrize("order_seed", [1, 2])
def test_completion_order_does_not_change_a_bit(tmp_path, order_seed, monkeypatch):
    cfg = config(replicas=12, block=3)
    run_study(cfg, tmp_path / "in_order")
    module = study_module("sweep")
    monkeypatch.setattr(module, "executor_for", lambda *a, **k: _Shuffled(order_seed))
    run_study(cfg, tmp_path / "shuffled")
    assert_same_csvs(tmp_path / "in_order", tmp_path / "shuffled")


def test_every_point_agrees_with_the_master_equation(tmp_path):
    """KMC means vs the ODE at each point, in units of the ensemble's standard error.

    With L >= 100 the O(1/L) bias is well below one sem here, so z ~ N(0, 1): a point run with
    the wrong parameters (say the base x instead of the swept x) gives |z| in the tens.
    """
    cfg = copy.deepcopy(BASE)
    cfg["kmc"]["capacity"] = 200
    cfg["times"] = {"values": [0.3, 3.0, 30.0]}
    cfg["sweep"] = {"replicas": 48, "block": 12,
                    "grid": {"model.x": [0.2, 0.7], "model.alpha": [1.0, 2.0]}}  # fmt: skip
    run_study(cfg, tmp_path, workers=2)
    import pandas as pd

    summary = pd.read_csv(tmp_path / "summary.csv")
    z = summary["z"].to_numpy()
    assert summary["kmc_sem"].gt(0).all()
    assert np.max(np.abs(z)) < 4.5, summary.loc[np.argmax(np.abs(z))]
    assert np.sqrt(np.mean(z**2)) < 1.6
    # the points differ from each other by many sems: the grid really changed the physics
    final = summary[(summary["observable"] == "centre_of_mass") & (summary["time"] == 30.0)]
    assert final["kmc"].max() - final["kmc"].min() > 20 * final["kmc_sem"].max()


class _StopAfter:
    """A local executor that is interrupted (like Ctrl-C) after ``n`` results."""

    kind, address = "local", None

    def __init__(self, n):
        self.n = n
        self.inner = LocalExecutor(1)

    def run(self, tasks, on_result, *, algorithms):
        seen = []

        def counting(result):
            on_result(result)
            seen.append(result.key)
            if len(seen) == self.n:
                raise KeyboardInterrupt("test interrupt")

        self.inner.run(tasks, counting, algorithms=algorithms)


def test_interrupted_sweep_resumes_skipping_finished_points(tmp_path):
    cfg = config()
    reference = tmp_path / "reference"
    run_study(cfg, reference)

    out = tmp_path / "interrupted"
    ctx = RunContext("sweep", cfg, out, seed=11, workers=1)
    with pytest.raises(KeyboardInterrupt):
        run_sweep(
            ctx, Sweep(cfg), study_module("sweep").point_reducer(ctx, Sweep(cfg)), _StopAfter(3)
        )
    # one point (2 blocks) finished and written, one block of the next one saved
    assert len(list((out / "points").glob("*.observables.csv"))) == 1
    assert len(list((out / "blocks").rglob("*.pkl"))) == 1

    meta = run_study(cfg, out, resume=True)
    record = meta["sweep"]
    assert record["points_skipped"] == 1
    assert record["blocks_reused"] == 1
    assert record["tasks_run"] == record["tasks"] - 3
    assert len(record["computed"]) == record["tasks"]
    assert_same_csvs(reference, out)


def test_resume_recomputes_a_corrupt_block(tmp_path):
    cfg = config()
    run_study(cfg, tmp_path / "reference")
    out = tmp_path / "run"
    ctx = RunContext("sweep", cfg, out, seed=11, workers=1)
    with pytest.raises(KeyboardInterrupt):
        run_sweep(
            ctx, Sweep(cfg), study_module("sweep").point_reducer(ctx, Sweep(cfg)), _StopAfter(3)
        )
    (block,) = (out / "blocks").rglob("*.pkl")
    block.write_bytes(b"not a pickle")
    meta = run_study(cfg, out, resume=True)
    assert meta["sweep"]["blocks_reused"] == 0
    assert meta["sweep"]["tasks_run"] == meta["sweep"]["tasks"] - 2
    assert_same_csvs(tmp_path / "reference", out)


def test_rerun_without_resume_starts_over(tmp_path):
    cfg = config()
    run_study(cfg, tmp_path)
    meta = run_study(cfg, tmp_path)
    assert meta["sweep"]["points_skipped"] == 0 and meta["sweep"]["tasks_run"] == 8


def test_interrupt_stops_running_tasks_promptly(monkeypatch):
    """Ctrl-C while long tasks run: the pool's threads stop within a kernel call.  The signal
    goes once a task's replica is inside a kernel call (each block would take minutes)."""
    cfg = copy.deepcopy(BASE)
    cfg["times"] = {"values": [1e6]}  # each block would take minutes
    cfg["kmc"]["capacity"] = 2000
    sweep = Sweep(cfg)
    tasks = [t for p in sweep.points for t in sweep.tasks(p, 1)]
    executor = LocalExecutor(2)
    warm_up_kernels(("tree",))  # a cold Numba cache must not delay the stop
    # the run's own warm-up is then a no-op: the signal goes while the tasks run, not in it
    monkeypatch.setattr("kinetic.workflow.executors.warm_up_kernels", lambda algorithms: None)
    started = kernel_started(monkeypatch)
    # threads other tests in this process left running (a Dask cluster's, say) are not ours
    before = set(threading.enumerate())
    sender = sigint_main_thread_when(started)
    with pytest.raises(KeyboardInterrupt):
        executor.run(tasks, lambda result: None, algorithms=("tree",))
    stopped = time.perf_counter()
    sender.join(10)
    assert sender.sent_at is not None, "no task started"
    assert stopped - sender.sent_at < 15.0  # within a kernel call (about a second)
    left = [t.name for t in set(threading.enumerate()) - before if t is not sender]
    assert not left, f"the run left threads running: {left}"


def test_a_signal_while_the_pool_starts_its_threads_leaves_none_running(monkeypatch):
    """SIGINT inside the pool's Thread.start (the race of a Ctrl-C just as a sweep starts):
    the signal waits until every task is submitted, so every thread is the pool's and is
    joined (a signal inside start() used to leave its started thread out of the pool)."""
    import signal

    cfg = copy.deepcopy(BASE)
    cfg["times"] = {"values": [1e6]}  # each block would take minutes
    cfg["kmc"]["capacity"] = 2000
    sweep = Sweep(cfg)
    tasks = [t for p in sweep.points for t in sweep.tasks(p, 1)]
    warm_up_kernels(("tree",))
    monkeypatch.setattr("kinetic.workflow.executors.warm_up_kernels", lambda algorithms: None)
    real_start = threading.Thread.start
    fired: list[str] = []

    def start(thread):
        real_start(thread)
        if thread.name.startswith("ThreadPoolExecutor") and not fired:
            fired.append(thread.name)
            signal.raise_signal(signal.SIGINT)  # to this (the main) thread, now

    monkeypatch.setattr(threading.Thread, "start", start)
    before = set(threading.enumerate())
    with pytest.raises(KeyboardInterrupt):
        LocalExecutor(2).run(tasks, lambda result: None, algorithms=("tree",))
    assert fired, "the pool started no thread"
    left = [t.name for t in set(threading.enumerate()) - before]
    assert not left, f"the run left threads running: {left}"


def test_cancel_event_stops_simulate_kmc():
    model = kinetic.Model.monodisperse(8, 0.5)
    rho0 = np.full(8, 0.4)
    cancel = threading.Event()
    threading.Timer(0.5, cancel.set).start()
    start = time.perf_counter()
    with pytest.raises(kinetic.Cancelled):
        kinetic.simulate_kmc(model, rho0, [1e7], capacity=1000, seed=1, cancel=cancel)
    assert time.perf_counter() - start < 10.0
    with pytest.raises(ValueError, match=r"cancel must be a threading\.Event"):
        kinetic.simulate_kmc(model, rho0, [1.0], capacity=10, cancel=True)


# ------------------------------------------------------------------ executors and CLI
def test_executor_choice(monkeypatch):
    monkeypatch.delenv("KINETIC_SCHEDULER", raising=False)
    assert isinstance(executor_for(None, 2), LocalExecutor)
    assert executor_for(None, 2).workers == 2
    monkeypatch.setenv("KINETIC_SCHEDULER", "")
    assert isinstance(executor_for(None), LocalExecutor)
    with pytest.raises(ValueError, match="workers must be an integer >= 1"):
        LocalExecutor(0)


def test_missing_dask_gives_install_hint(monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)
    with pytest.raises(ValueError, match=r"pip install 'kinetic\[dask\]'"):
        executor_for("tcp://127.0.0.1:8786")


def test_missing_scheduler_file():
    pytest.importorskip("distributed")
    with pytest.raises(ValueError, match="scheduler file not found"):
        executor_for("/nonexistent/scheduler.json")


def _cli(*args, env=None, timeout=240):
    return subprocess.run(
        [sys.executable, "-m", "kinetic.cli", *map(str, args)],
        capture_output=True, text=True, timeout=timeout, env=env,
    )  # fmt: skip


def _write_config(path: Path, cfg) -> Path:
    lines = []

    def emit(prefix, table):
        scalars = {k: v for k, v in table.items() if not isinstance(v, dict)}
        if prefix:
            lines.append(f"[{prefix}]")
        for k, v in scalars.items():
            lines.append(f'"{k}" = {json.dumps(v)}')
        for k, v in table.items():
            if isinstance(v, dict):
                emit(f"{prefix}.{k}" if prefix else k, v)

    emit("", cfg)
    path.write_text("\n".join(lines) + "\n")
    return path


def test_cli_errors_are_one_line(tmp_path, capsys):
    from kinetic.cli import main

    def error(*args) -> str:
        capsys.readouterr()
        assert main([str(a) for a in args]) == 2
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("kinetic: error:"), lines
        return lines[0]

    bad = config(grid={"model.x": [0.3, 2.0]})
    path = _write_config(tmp_path / "bad.toml", bad)
    assert '"model.x": [model] x must' in error("run", path, "-o", tmp_path / "o")
    assert not (tmp_path / "o").exists()
    line = error("run", "stationary", "-o", tmp_path / "s", "--scheduler", "tcp://127.0.0.1:1")
    assert "'stationary' is no sweep" in line
    other = {**config(), "study": "stationary"}
    path = _write_config(tmp_path / "other.toml", other)
    assert "unknown table [initial]" in error("run", path, "-o", tmp_path / "t")


@pytest.mark.slow  # long: runs in CI with -m slow
def test_cli_sigint_then_resume_matches_uninterrupted(tmp_path):
    """Ctrl-C of `kinetic run` mid-sweep: exit 130, then `--resume` gives the same bytes.

    The first point is tiny (capacity 40: ~2e5 KMC events a replica) and the second one 75
    times longer (capacity 3000: ~1.4e7 events, over a second, a replica), so SIGINT, sent as
    soon as progress.json records the first point (after its ODE is solved, ~0.1 s, while the
    worker thread goes on), always finds the second point running, on a fast machine as on a
    slow one: the test asserts that the run was interrupted, never skips."""
    cfg = copy.deepcopy(BASE)
    cfg["times"] = {"values": [10.0, 20000.0]}
    cfg["sweep"] = {"replicas": 2, "block": 1, "grid": {"kmc.capacity": [40, 3000]}}
    path = _write_config(tmp_path / "sweep.toml", cfg)
    short, long = (p.slug for p in Sweep(cfg).points)
    reference = tmp_path / "reference"
    assert _cli("run", path, "-o", reference, "--no-plot", "--workers", "2").returncode == 0

    out = tmp_path / "run"
    env = {**os.environ, "KINETIC_SCHEDULER": ""}
    proc = subprocess.Popen(
        [sys.executable, "-m", "kinetic.cli", "run", str(path), "-o", str(out),
         "--no-plot", "--workers", "1"], stderr=subprocess.PIPE, text=True, env=env,
    )  # fmt: skip
    err = interrupt_after_first_point(proc, out)
    assert proc.returncode == 130, (proc.returncode, err)
    assert "--resume" in err and "Traceback" not in err
    done = json.loads((out / "progress.json").read_text())["tasks"]
    assert list(done) == [f"point:{short}"]  # the long point was cut short
    assert not (out / "points" / f"{long}.observables.csv").exists()

    result = _cli("run", path, "-o", out, "--no-plot", "--resume")
    assert result.returncode == 0, result.stderr
    meta = json.loads((out / "meta.json").read_text())
    assert meta["sweep"]["points_skipped"] == 1
    assert meta["sweep"]["tasks_run"] == 2 and meta["sweep"]["blocks_reused"] == 0
    assert_same_csvs(reference, out)


def test_smoke_study_runs_and_plots(smoke_run, smoke_figures):
    tmp_path = smoke_run("sweep")
    smoke_figures("sweep")
    assert (tmp_path / "sweep.png").is_file() and (tmp_path / "summary.csv").is_file()
    cfg = load_config(config_path("sweep"), smoke=True)
    assert len(list((tmp_path / "points").glob("*.observables.csv"))) == len(Sweep(cfg).points)


def test_bidisperse_sweep_over_gravity_per_species(tmp_path):
    """Sweeping the big grains' x alone: segregation index and per-species centres of mass."""
    import pandas as pd

    cfg = {
        "study": "sweep", "seed": 3,
        "model": {"kind": "bidisperse", "n_planes": 8, "x": 0.5, "alpha": 2.0},
        "initial": {"small_density": 0.2, "big_density": 0.1, "fill": 0.6},
        "times": {"values": [1.0, 20.0]},
        "kmc": {"capacity": 120},
        "sweep": {"replicas": 24, "block": 8, "grid": {"model.x_big": [0.1, 0.9]}},
    }  # fmt: skip
    run_study(cfg, tmp_path, workers=2)
    summary = pd.read_csv(tmp_path / "summary.csv")
    assert set(summary["observable"]) == {"bulk_density", "centre_of_mass", "segregation_index"}
    com = summary[summary["observable"] == "centre_of_mass"]
    assert set(com["species"]) == {"small", "big"}
    assert np.max(np.abs(summary["z"])) < 4.5
    final = summary[(summary["time"] == 20.0) & (summary["observable"] == "segregation_index")]
    heavy, light = final.sort_values("model.x_big")["kmc"].to_numpy()
    assert light - heavy > 5 * final["kmc_sem"].max()  # big grains rise when their x is larger
