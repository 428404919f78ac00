"""Long runs survive interruption: interrupt a real `kinetic run` and resume it bit for bit."""

import json
import pickle
import signal
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest

from kinetic.cli import main

CONFIG = """
study = "kmc_vs_ode"
seed = 3
[model]
kind = "monodisperse"
n_planes = 24
x = 0.5
alpha = 1.0
[initial]
density = 0.5
fill = 0.5
[times]
values = [1.0, 30.0, 1000.0, 3000.0]
[kmc]
capacities = [50, 20000]
replicas = 2
"""
BIG_TASK = "checkpoints/kmc_L20000.pkl"


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted run."""
    root = tmp_path_factory.mktemp("reference")
    (root / "run.toml").write_text(CONFIG)
    out = root / "out"
    assert (
        main(
            [
                "run",
                str(root / "run.toml"),
                "-o",
                str(out),
                "--no-progress",
                "--no-plot",
                "--workers",
                "2",
            ]
        )
        == 0
    )
    return out


def _start(config, out, *extra):
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "kinetic.cli",
            "run",
            str(config),
            "-o",
            str(out),
            "--no-progress",
            "--no-plot",
            "--workers",
            "2",
            *extra,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _wait_for(path, proc, timeout=120.0):
    start = time.monotonic()
    while not path.exists():
        assert proc.poll() is None, f"run ended before {path.name} appeared: {proc.stderr.read()}"
        assert time.monotonic() - start < timeout, f"{path} never appeared"
        time.sleep(0.05)


def _same_results(out, reference):
    for name in ("profiles.csv", "parts/profiles_L50.csv", "parts/profiles_L20000.csv"):
        assert (out / name).read_bytes() == (reference / name).read_bytes(), name
    ours = pd.read_csv(out / "summary.csv").drop(columns="wall_time")
    theirs = pd.read_csv(reference / "summary.csv").drop(columns="wall_time")
    pd.testing.assert_frame_equal(ours, theirs)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_interrupted_run_resumes_bit_for_bit(tmp_path, reference, signum):
    config = tmp_path / "run.toml"
    config.write_text(CONFIG)
    out = tmp_path / "out"
    proc = _start(config, out, "--checkpoint-interval", "0.2")
    _wait_for(out / BIG_TASK, proc)
    proc.send_signal(signum)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    assert "--resume" in stderr and "Traceback" not in stderr
    meta = json.loads((out / "meta.json").read_text())
    assert meta["complete"] is False
    assert [x["outcome"] for x in meta["sessions"]] == ["interrupted"] and not meta["resumed"]
    assert "kmc_L50" in json.loads((out / "progress.json").read_text())["tasks"]  # kept
    assert (out / BIG_TASK).is_file()
    resumed = _start(config, out, "--resume")
    _, stderr = resumed.communicate(timeout=300)
    assert resumed.returncode == 0, stderr
    _same_results(out, reference)
    assert not (out / BIG_TASK).exists()  # a finished task drops its checkpoint
    meta = json.loads((out / "meta.json").read_text())
    assert meta["complete"] is True and meta["resumed"] is True
    # provenance: both sessions, their total wall time, the command and the stack
    assert [x["outcome"] for x in meta["sessions"]] == ["interrupted", "complete"]
    assert meta["wall_time"] == pytest.approx(sum(x["wall_time"] for x in meta["sessions"]))
    assert meta["sessions"][0]["wall_time"] > 0 and "--resume" in meta["command"]
    assert set(meta["versions"]) == {"kinetic", "python", "numpy", "scipy", "numba", "pandas"}
    assert all(meta["versions"].values()) and meta["machine"]["cores"] >= 1


@pytest.mark.slow  # long: runs in CI with -m slow
def test_killed_run_leaves_no_truncated_csv_and_resumes(tmp_path, reference):
    config = tmp_path / "run.toml"
    config.write_text(CONFIG)
    out = tmp_path / "out"
    proc = _start(config, out, "--checkpoint-interval", "0.2")
    _wait_for(out / BIG_TASK, proc)
    proc.kill()  # SIGKILL: no handler runs
    proc.communicate(timeout=60)
    for csv in out.rglob("*.csv"):
        pd.read_csv(csv)  # every visible CSV is complete
    leftovers = [p for p in out.rglob("*") if p.is_file() and p.name.startswith(".")]
    assert all(p.suffix == ".tmp" for p in leftovers)
    resumed = _start(config, out, "--resume")
    _, stderr = resumed.communicate(timeout=300)
    assert resumed.returncode == 0, stderr
    _same_results(out, reference)


@pytest.mark.slow  # long: runs in CI with -m slow
def test_resume_refuses_a_checkpoint_from_another_run(tmp_path):
    config = tmp_path / "run.toml"
    config.write_text(CONFIG)
    out = tmp_path / "out"
    proc = _start(config, out, "--checkpoint-interval", "0.2")
    _wait_for(out / BIG_TASK, proc)
    proc.send_signal(signal.SIGINT)
    proc.communicate(timeout=120)
    config.write_text(CONFIG.replace("seed = 3", "seed = 4"))
    resumed = _start(config, out, "--resume")
    _, stderr = resumed.communicate(timeout=120)
    assert resumed.returncode == 2
    assert "different run" in stderr and "Traceback" not in stderr


def test_a_wall_budget_is_for_the_whole_run_across_resumes(tmp_path, monkeypatch):
    """Cancelled part-way, then resumed: the resumed call only gets what is left of the
    budget (the spent time is stored in the checkpoint), and the totals add up."""
    import threading

    from kinetic import Cancelled, Model, simulate_kmc
    from kinetic import kmc as kmc_module

    model = Model.monodisperse(40, 0.1)
    rho = np.full(40, 0.375)
    # A cancel or a budget takes effect at the next pause point, every BLOCK_EVENTS events:
    # at the default (4M events, ~1 s on one core) a loaded machine took 2.1 s to stop (spent
    # 3.6 s of a 3 s budget in a full suite at load 10); at 20 000 a pause comes every few
    # ms, well inside the margins below (1 s)
    monkeypatch.setattr(kmc_module, "BLOCK_EVENTS", 20_000)
    budget, path = 3.0, tmp_path / "ensemble.pkl"
    kwargs = dict(capacity=1000, replicas=2, workers=2, seed=3, max_wall_time=budget,
                  checkpoint=path, checkpoint_interval=100.0)  # fmt: skip
    simulate_kmc(model, rho, [1.0], capacity=8, seed=0)  # compile outside the timings
    cancel = threading.Event()
    timer = threading.Timer(1.5, cancel.set)
    timer.start()
    with pytest.raises(Cancelled):
        simulate_kmc(model, rho, [1e12], cancel=cancel, **kwargs)
    spent = pickle.loads(path.read_bytes())["spent"]
    assert 1.5 <= spent < budget
    resumed = simulate_kmc(model, rho, [1e12], **kwargs)
    assert resumed.status.startswith("budget")
    assert resumed.stats["wall_time_total"] >= budget
    total = spent + resumed.stats["wall_time"]
    assert resumed.stats["wall_time_total"] == pytest.approx(total, abs=0.05)
    # what was left, not a second full budget (budget - spent + 1 < budget as spent > 1)
    assert resumed.stats["wall_time"] < budget - spent + 1.0
