"""Parameter sweeps on a real Dask cluster: a scheduler and two worker processes on loopback.

What a user relies on: `kinetic run SWEEP.toml --scheduler ADDRESS` (or `$KINETIC_SCHEDULER`)
gives the same CSV files, byte for byte, as a local run with any number of threads; the
workers' kernels are compiled once per worker, not inside tasks; a worker killed in the middle
of a task costs time, not correctness (its tasks are recomputed elsewhere, nothing is lost or
counted twice); a dead scheduler address is a one-line error with exit status 2.

Everything runs as real processes (`python -m distributed.cli.dask_scheduler`, `...dask_worker
--no-nanny`, `python -m kinetic.cli`), ports are chosen by the OS (`--port 0` and a
scheduler file) and every process is stopped by the fixtures, also when a test fails.  The
checkout is put first on the subprocesses' PYTHONPATH, so the workers unpickle the tasks with
the code under test.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path

import pytest
from helpers import interrupt_after_first_point

distributed = pytest.importorskip("distributed")

# A real scheduler and worker processes: about a minute in all, so run with -m slow (CI does).
pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
RUN_TIMEOUT = 180.0  # seconds for one `kinetic run`: a hang fails instead of blocking CI
START_TIMEOUT = 60.0  # seconds for the scheduler and the workers to come up

CONFIG = """
study = "sweep"
seed = 7
[model]
kind = "monodisperse"
n_planes = 12
x = 0.5
alpha = 1.0
[initial]
density = 0.5
fill = 0.5
[times]
values = [0.5, 5.0, 50.0]
[kmc]
capacity = 50
algorithm = "tree"
[sweep]
replicas = 16
block = 4
[sweep.grid]
"model.x" = [0.3, 0.6]
"kmc.capacity" = [40, 80]
"""
POINTS, REPLICAS, BLOCK = 4, 16, 4

# Each task takes about 1.5-2 s on one core of the 2-core reference machine (measured: ~2e7
# KMC events per block), so a task seen executing can be killed long before it finishes.
SLOW_CONFIG = """
study = "sweep"
seed = 11
[model]
kind = "monodisperse"
n_planes = 12
x = 0.5
alpha = 1.0
[initial]
density = 0.5
fill = 0.5
[times]
values = [0.5, 50.0, 5000.0, 20000.0]
[kmc]
capacity = 2000
algorithm = "tree"
[sweep]
replicas = 4
block = 2
[sweep.grid]
"model.x" = [0.5, 0.6]
"""
SLOW_POINTS, SLOW_REPLICAS, SLOW_BLOCK = 2, 4, 2


# ---------------------------------------------------------------------------- processes
def _env(**extra: str) -> dict[str, str]:
    env = dict(os.environ)
    env.pop("KINETIC_SCHEDULER", None)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO), env.get("PYTHONPATH")]))
    env["MPLBACKEND"] = "Agg"
    env.update(extra)
    return env


class Cluster:
    """A Dask scheduler and ``n_workers`` single-threaded worker processes (no nanny, so a
    worker's pid is the process that runs the tasks, and a killed worker stays dead)."""

    def __init__(self, root: Path, n_workers: int = 2):
        self.root = root
        self.procs: list[subprocess.Popen] = []
        self._logs: list = []
        scheduler_file = root / "scheduler.json"
        try:
            self._spawn(
                "scheduler",
                "distributed.cli.dask_scheduler",
                "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                "--scheduler-file", str(scheduler_file),
            )  # fmt: skip
            deadline = time.monotonic() + START_TIMEOUT
            while True:
                try:
                    self.address = json.loads(scheduler_file.read_text())["address"]
                    break
                except (OSError, ValueError, KeyError):
                    pass
                if self.procs[0].poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(f"the scheduler did not start\n{self.logs()}")
                time.sleep(0.05)
            worker_args = [
                "--scheduler-file", str(scheduler_file), "--nthreads", "1", "--no-nanny",
                "--host", "127.0.0.1", "--no-dashboard", "--memory-limit", "0",
            ]  # fmt: skip
            self.workers = []
            for i in range(n_workers):
                name = f"worker{i}"
                more = ["--name", name, "--local-directory", str(root / name)]
                self.workers.append(
                    self._spawn(name, "distributed.cli.dask_worker", *worker_args, *more)
                )
            with self.client() as client:
                client.wait_for_workers(n_workers, timeout=START_TIMEOUT)
                self.pid_of: dict[str, int] = client.run(os.getpid)
            pids = sorted(w.pid for w in self.workers)
            assert sorted(self.pid_of.values()) == pids, self.logs()
        except BaseException:
            self.stop()
            raise

    def _spawn(self, name: str, module: str, *args: str) -> subprocess.Popen:
        log = open(self.root / f"{name}.log", "w")  # closed in stop()
        self._logs.append(log)
        proc = subprocess.Popen(
            [sys.executable, "-m", module, *args],
            stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=_env(),
            cwd=self.root,
        )  # fmt: skip
        self.procs.append(proc)
        return proc

    def client(self):
        return distributed.Client(self.address, timeout=30, set_as_default=False)

    def popen_of(self, pid: int) -> subprocess.Popen:
        (proc,) = [w for w in self.workers if w.pid == pid]
        return proc

    def logs(self, tail: int = 3000) -> str:
        texts = []
        for path in sorted(self.root.glob("*.log")):
            texts.append(f"--- {path.name}\n{path.read_text(errors='replace')[-tail:]}")
        return "\n".join(texts)

    def stop(self) -> None:
        # workers first, then the scheduler (a worker whose scheduler vanished first retries
        # connecting for a while); whatever does not stop within 5 s is killed
        for proc in [*self.procs[1:], *self.procs[:1]]:
            if proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(5)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait(10)
        for log in self._logs:
            log.close()


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """A cluster shared by the tests that do not kill anything."""
    c = Cluster(tmp_path_factory.mktemp("cluster"))
    yield c
    c.stop()


@pytest.fixture
def own_cluster(tmp_path):
    """A cluster of its own, for a test that kills one of its workers."""
    (tmp_path / "cluster").mkdir()
    c = Cluster(tmp_path / "cluster")
    yield c
    c.stop()


def _command(config: Path, out: Path, *args: str) -> list[str]:
    return [
        sys.executable, "-m", "kinetic.cli", "run", str(config), "-o", str(out),
        "--no-plot", "--no-progress", *args,
    ]  # fmt: skip


def _kinetic(config: Path, out: Path, *args: str, env=None, timeout=RUN_TIMEOUT):
    return subprocess.run(
        _command(config, out, *args),
        capture_output=True, text=True, env=env or _env(), cwd=out.parent, timeout=timeout,
        stdin=subprocess.DEVNULL,
    )  # fmt: skip


def _ok(result, *context: str) -> None:
    assert result.returncode == 0, "\n".join(
        [f"exit {result.returncode}", result.stdout, result.stderr[-5000:], *context]
    )


# ---------------------------------------------------------------------------- outputs
def _outputs(out: Path) -> dict[str, bytes]:
    """The files that must not depend on the executor: every points/*.csv and summary.csv."""
    files = [*sorted((out / "points").glob("*.csv")), out / "summary.csv"]
    return {p.relative_to(out).as_posix(): p.read_bytes() for p in files}


def _assert_same_outputs(got: Path, want: Path, n_points: int) -> None:
    a, b = _outputs(got), _outputs(want)
    slugs = {_point_of(key) for key in _sweep_meta(want)["computed"]}
    profiles = [name for name in b if name.startswith("points/") and name[7:-4] in slugs]
    assert len(slugs) == len(profiles) == n_points, f"{n_points} points? {want}: {list(b)}"
    assert sorted(a) == sorted(b)
    differ = [name for name in b if a[name] != b[name]]
    assert not differ, f"{got} and {want} differ in {differ}"


def _sweep_meta(out: Path) -> dict:
    return json.loads((out / "meta.json").read_text())["sweep"]


def _point_of(task_key: str) -> str:
    """kinetic's task key is "<slug>/b<block>"."""
    slug, block = task_key.rsplit("/", 1)
    assert re.fullmatch(r"b\d+", block), task_key
    return slug


def _assert_replicas(out: Path, n_points: int, replicas: int, block: int) -> None:
    """Every point aggregates exactly `replicas` replicas, from each of its blocks once."""
    import pandas as pd

    sweep = _sweep_meta(out)
    n_blocks = math.ceil(replicas / block)
    assert (sweep["points"], sweep["tasks"]) == (n_points, n_points * n_blocks)
    per_point = defaultdict(list)
    for key, record in sweep["computed"].items():
        per_point[_point_of(key)].append((key, record["replicas"]))
    assert len(per_point) == n_points, sorted(per_point)
    for slug, blocks in per_point.items():
        assert sorted(k for k, _ in blocks) == [f"{slug}/b{b}" for b in range(n_blocks)]
        assert sum(n for _, n in blocks) == replicas, (slug, blocks)
        profile = pd.read_csv(out / "points" / f"{slug}.csv")
        assert set(profile["replicas"]) == {replicas}, slug
    summary = pd.read_csv(out / "summary.csv")
    assert set(summary["replicas"]) == {replicas}


# ---------------------------------------------------------------------------- local references
@pytest.fixture(scope="module")
def local_runs(tmp_path_factory):
    """CONFIG run locally on 1 and on 2 threads."""
    root = tmp_path_factory.mktemp("local")
    config = root / "sweep.toml"
    config.write_text(CONFIG)
    outs = {}
    for workers in (1, 2):
        out = root / f"local{workers}"
        _ok(_kinetic(config, out, "--workers", str(workers)))
        sweep = _sweep_meta(out)
        assert sweep["executor"] == "local" and sweep["scheduler"] is None
        outs[workers] = out
    _assert_same_outputs(outs[2], outs[1], POINTS)
    return config, outs


def _assert_ran_on(cluster: Cluster, out: Path, *, all_workers: bool) -> dict:
    sweep = _sweep_meta(out)
    assert sweep["executor"] == "dask"
    assert sweep["scheduler"] == cluster.address
    computed = sweep["computed"]
    assert len(computed) == sweep["tasks"]
    pids = {record["pid"] for record in computed.values()}
    assert pids <= set(cluster.pid_of.values()), (pids, cluster.pid_of)
    if all_workers:
        assert pids == set(cluster.pid_of.values()), f"not every worker computed a block: {pids}"
    for key, record in computed.items():
        assert cluster.pid_of.get(record["worker"]) == record["pid"], (key, record)
        assert record["compiled"] == 0, f"{key} compiled {record['compiled']} kernels: {record}"
    return computed


# ---------------------------------------------------------------------------- tests
def test_cluster_matches_local(cluster, local_runs, tmp_path):
    config, local = local_runs
    out = tmp_path / "dask"
    _ok(_kinetic(config, out, "--scheduler", cluster.address), cluster.logs())
    _assert_ran_on(cluster, out, all_workers=True)
    _assert_replicas(out, POINTS, REPLICAS, BLOCK)
    _assert_same_outputs(out, local[1], POINTS)
    _assert_same_outputs(out, local[2], POINTS)


def test_scheduler_env_var(cluster, local_runs, tmp_path):
    config, local = local_runs
    out = tmp_path / "env"
    _ok(_kinetic(config, out, env=_env(KINETIC_SCHEDULER=cluster.address)), cluster.logs())
    _assert_ran_on(cluster, out, all_workers=False)
    _assert_same_outputs(out, local[1], POINTS)


# Runs on a worker: the keys of the tasks its thread is executing now.  A lambda, so that
# cloudpickle ships it by value (the workers cannot import this test module).
_executing = lambda dask_worker: sorted(str(ts.key) for ts in dask_worker.state.executing)  # noqa: E731


ALGORITHMS_CONFIG = """
study = "sweep"
seed = 5
[model]
kind = "monodisperse"
n_planes = 8
x = 0.5
alpha = 1.0
[initial]
density = 0.5
fill = 0.5
[times]
values = [0.5, 5.0]
[kmc]
capacity = 30
algorithm = "tree"
[sweep]
replicas = 4
block = 2
[sweep.grid]
"kmc.algorithm" = ["composition", "rejection"]
"""


def test_later_sweep_warms_its_own_kernels(cluster, local_runs, tmp_path):
    """The cluster outlives one sweep: a second sweep with other KMC algorithms must find
    their kernels warm too, not compile them inside its tasks."""
    config, _ = local_runs
    _ok(_kinetic(config, tmp_path / "tree", "--scheduler", cluster.address), cluster.logs())
    _assert_ran_on(cluster, tmp_path / "tree", all_workers=False)
    algorithms = tmp_path / "algorithms.toml"
    algorithms.write_text(ALGORITHMS_CONFIG)
    out = tmp_path / "dask"
    _ok(_kinetic(algorithms, out, "--scheduler", cluster.address), cluster.logs())
    _assert_ran_on(cluster, out, all_workers=False)
    _ok(_kinetic(algorithms, tmp_path / "local", "--workers", "2"))
    _assert_same_outputs(out, tmp_path / "local", 2)


def test_worker_killed_mid_sweep(own_cluster, tmp_path):
    cluster = own_cluster
    config = tmp_path / "slow.toml"
    config.write_text(SLOW_CONFIG)
    out, log = tmp_path / "dask", tmp_path / "dask.log"
    is_sweep_key = re.compile(r"^kinetic-.*/b\d+$").match  # the executor's dask keys (see below)
    with cluster.client() as client, open(log, "w") as log_file:
        # connected before the sweep starts, so a task is seen within one poll of its start
        proc = subprocess.Popen(
            _command(config, out, "--scheduler", cluster.address), stdout=log_file,
            stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=_env(), cwd=tmp_path,
        )  # fmt: skip
        try:
            deadline = time.monotonic() + 120
            while True:
                assert proc.poll() is None, "the sweep ended before any worker was seen busy"
                assert time.monotonic() < deadline, "no worker ever executed a sweep task"
                busy = {w: keys for w, keys in client.processing().items() if keys}
                if busy:
                    victim = sorted(busy)[0]
                    executing = client.run(_executing, workers=[victim])[victim]
                    if any(is_sweep_key(k) for k in executing):
                        break
                time.sleep(0.05)
            seen = time.monotonic()
            processing = [str(k) for k in client.processing()[victim]]
            victim_pid = cluster.pid_of[victim]
            cluster.popen_of(victim_pid).send_signal(signal.SIGKILL)
            cluster.popen_of(victim_pid).wait(10)
            killed_after = time.monotonic() - seen
            status = proc.wait(RUN_TIMEOUT)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(10)
    output = log.read_text()
    print(f"killed {victim} (pid {victim_pid}) {killed_after:.3f} s after seeing it execute "
          f"{executing}; it was processing {processing}")  # fmt: skip
    assert status == 0, f"exit {status}\n{output[-5000:]}\n{cluster.logs()}"
    assert killed_after < 0.5, "too slow between seeing the task and killing its worker"
    assert set(executing) <= set(processing) and all(is_sweep_key(k) for k in processing)

    survivor = next(pid for pid in cluster.pid_of.values() if pid != victim_pid)
    computed = _assert_ran_on(cluster, out, all_workers=False)
    _assert_replicas(out, SLOW_POINTS, SLOW_REPLICAS, SLOW_BLOCK)
    # A dask key is "kinetic-<16 hex digits of the task fingerprint>-<kinetic task key>"
    # (kinetic.workflow.executors.DaskExecutor); map each key the victim held to exactly one task.
    for dask_key in processing:
        (task,) = [k for k in computed if dask_key.endswith(f"-{k}")]
        assert computed[task]["pid"] == survivor, (
            f"{task} ({dask_key}) was on the killed worker {victim_pid} at kill time, but "
            f"meta.json says it was computed by {computed[task]}"
        )

    reference = tmp_path / "local"
    _ok(_kinetic(config, reference, "--workers", "2"))
    _assert_same_outputs(out, reference, SLOW_POINTS)


# Last in the module: by now its background run has (nearly) finished waiting.
@pytest.fixture(scope="module", autouse=True)
def dead_scheduler_run(tmp_path_factory):
    """`kinetic run --scheduler tcp://127.0.0.1:1`, started in the background at the start of
    the module: it only waits on a refused socket (Dask retries until kinetic's connect timeout,
    10 s), so it costs no CPU and overlaps the other tests instead of adding its wait to theirs."""
    root = tmp_path_factory.mktemp("dead")
    config = root / "sweep.toml"
    config.write_text(CONFIG)
    out, err = root / "stdout", root / "stderr"
    with open(out, "w") as stdout, open(err, "w") as stderr:
        start = time.monotonic()
        proc = subprocess.Popen(
            _command(config, root / "out", "--scheduler", "tcp://127.0.0.1:1"),
            stdout=stdout, stderr=stderr, stdin=subprocess.DEVNULL, env=_env(), cwd=root,
        )  # fmt: skip
    run = {"proc": proc, "start": start, "stdout": out, "stderr": err, "out": root / "out"}

    def watch():  # when it exits, whatever the main thread is doing meanwhile
        try:
            proc.wait(90)
        except subprocess.TimeoutExpired:
            return
        run["end"] = time.monotonic()

    run["watcher"] = threading.Thread(target=watch, daemon=True)
    run["watcher"].start()
    yield run
    if proc.poll() is None:
        proc.kill()
    proc.wait(10)


def test_unreachable_scheduler(dead_scheduler_run):
    run = dead_scheduler_run
    run["watcher"].join(max(0.0, 95 - (time.monotonic() - run["start"])))
    if "end" not in run:
        pytest.fail("kinetic run against a dead scheduler address still ran after 90 s")
    elapsed, status = run["end"] - run["start"], run["proc"].returncode
    stderr = run["stderr"].read_text()
    assert status == 2, (status, run["stdout"].read_text(), stderr)
    assert "Traceback" not in stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("kinetic: error:"), stderr
    assert "127.0.0.1:1" in lines[0], lines[0]
    assert elapsed < 60, f"took {elapsed:.0f} s to give up on a dead scheduler"
    assert not list(run["out"].glob("points/*.csv"))


def test_interrupted_client_resumes_on_the_cluster(cluster, tmp_path):
    """Ctrl-C of `kinetic run --scheduler`: exit 130, the cluster's tasks are cancelled, and
    `--resume` finishes the sweep with the same bytes as a local run.

    The first point is tiny (capacity 50: ~2.5e5 KMC events a block) and the second one 60 times
    longer (capacity 3000: ~1.5e7 events, over a second, in each of its 4 blocks), and Dask runs
    tasks in the order they were submitted, so SIGINT, sent as soon as progress.json records the
    first point, always finds the second one running: the test asserts the interruption, on a
    fast machine as on a slow one, and never skips."""
    config = tmp_path / "slow.toml"
    grid = '"kmc.capacity" = [50, 3000]'
    config.write_text(SLOW_CONFIG.replace('"model.x" = [0.5, 0.6]', grid).replace(
        f"block = {SLOW_BLOCK}", "block = 1"))  # fmt: skip
    out = tmp_path / "dask"
    proc = subprocess.Popen(
        _command(config, out, "--scheduler", cluster.address), stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, env=_env(), cwd=tmp_path, text=True,
    )  # fmt: skip
    stderr = interrupt_after_first_point(proc, out)
    assert proc.returncode == 130, (proc.returncode, stderr)
    assert "--resume" in stderr and "Traceback" not in stderr
    done = json.loads((out / "progress.json").read_text())["tasks"]
    assert list(done) == ["point:kmc.capacity=50"]  # the long point was cut short
    with cluster.client() as client:  # the interrupted client's tasks do not linger
        deadline = time.monotonic() + 30
        while any(client.processing().values()):
            assert time.monotonic() < deadline, client.processing()
            time.sleep(0.1)

    _ok(_kinetic(config, out, "--scheduler", cluster.address, "--resume"), cluster.logs())
    sweep = _sweep_meta(out)
    assert sweep["points_skipped"] == 1 and sweep["blocks_reused"] == 0
    assert sweep["tasks_run"] == SLOW_REPLICAS
    _assert_replicas(out, 2, SLOW_REPLICAS, 1)
    reference = tmp_path / "local"
    _ok(_kinetic(config, reference, "--workers", "2"))
    _assert_same_outputs(out, reference, 2)


def test_workers_with_other_code_are_refused(cluster, monkeypatch):
    """The client compares kinetic's version and a digest of its code with every worker's."""
    import kinetic._version
    from kinetic.workflow.executors import DaskExecutor

    DaskExecutor(cluster.address).close()  # the same install: accepted
    monkeypatch.setattr(kinetic._version, "__version__", "0.0.0-other")  # its one definition
    with pytest.raises(ValueError, match=r"install the same kinetic \(same code\)"):
        DaskExecutor(cluster.address)
    monkeypatch.undo()
    monkeypatch.setattr("kinetic.workflow.executors._code_digest", lambda: "000000000000")
    with pytest.raises(ValueError, match="'code': '000000000000'"):
        DaskExecutor(cluster.address)
