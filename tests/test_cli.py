"""The command line: listing, running, plotting, and one-line errors without tracebacks."""

import hashlib
import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
from helpers import interrupted_run

from kinetic import experiments
from kinetic.cli import main


def _kinetic(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "kinetic.cli", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=300,
    )


# Tiny configs of two studies: the command line's folder and error handling does not depend on
# a study's size, so these tests run in a fraction of a second each.
TINY = (
    'study = "kmc_vs_ode"\nseed = 1\n[model]\nn_planes = 6\nx = 0.5\n'
    "[initial]\ndensity = 0.5\nfill = 0.5\n[times]\nvalues = [0.5, 5.0]\n"
    "[kmc]\ncapacities = [10, 20]\nreplicas = 4\n"
)
TINY_OTHER = (
    'study = "stationary"\n[model]\nn_planes = 20\nx = 0.5\n'
    "[stationary]\nmass = 4.0\nprofile_x = [0.5]\nratio_x_count = 2\nratio_x_min = 0.1\n"
)


@pytest.fixture
def tiny(tmp_path):
    """Paths of the two tiny configs, in their own folder."""
    folder = tmp_path / "configs"
    folder.mkdir()
    (folder / "tiny.toml").write_text(TINY)
    (folder / "other.toml").write_text(TINY_OTHER)
    return folder / "tiny.toml", folder / "other.toml"


def _one_error_line(capsys) -> str:
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("kinetic: error:"), lines
    return lines[0]


def test_list_names_every_study_with_a_description(capsys):
    assert main(["list"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert [line.split()[0] for line in lines] == list(experiments.STUDIES)
    assert all(len(line.split()) > 3 for line in lines)


@pytest.mark.parametrize(
    "args", [["--help"], ["run", "--help"], ["list", "--help"], ["plot", "--help"]]
)
def test_help_everywhere(args):
    with pytest.raises(SystemExit) as exit_info:
        main(args)
    assert exit_info.value.code == 0


@pytest.mark.parametrize(
    ("content", "expected"),
    [
        (None, "not found"),
        ("study = 'kmc_vs_ode'\n[model\nx = 1", "malformed TOML"),
        ("study = 'kmc_vs_ode'\n[model]\nn_planes = 10\nx = 2.0\n[times]\nvalues=[1.0]\n", "x"),
        ("study = 'nonsense'\n", "unknown study"),
        ("[model]\nn_planes = 10\n", "must name its study"),
        ("study = 'kmc_vs_ode'\n[model]\nx = 0.5\n[times]\nvalues=[1.0]\n", "n_planes"),
    ],
)
def test_errors_are_one_line_and_nonzero(tmp_path, capsys, content, expected):
    config = tmp_path / "bad.toml"
    if content is not None:
        config.write_text(content)
    assert main(["run", str(config), "-o", str(tmp_path / "out"), "--no-progress"]) == 2
    assert expected in _one_error_line(capsys)
    assert not (tmp_path / "out").exists()


def test_the_installed_command_prints_one_line_without_traceback(tmp_path):
    """The real console entry point, in its own process: errors at the command line are one
    line and status 2 (the in-process tests above check each message)."""
    config = tmp_path / "bad.toml"
    config.write_text("study = 'kmc_vs_ode'\n[model\nx = 1")
    result = _kinetic("run", str(config))
    assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr
    assert len(result.stderr.strip().splitlines()) == 1, result.stderr
    assert "malformed TOML" in result.stderr


@pytest.mark.parametrize(
    ("option", "value"),
    [
        ("--seed", "-1"),
        ("--seed", "five"),
        ("--workers", "0"),
        ("--checkpoint-interval", "0"),
        ("--checkpoint-interval", "nan"),
    ],
)
def test_bad_options_are_one_line_naming_the_option(capsys, option, value):
    with pytest.raises(SystemExit) as exit_info:
        main(["run", "kmc_vs_ode", option, value])
    assert exit_info.value.code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and f"argument {option}:" in lines[0], lines
    assert lines[0].startswith("kinetic run: error:") and value in lines[0]


def test_usage_errors_are_one_line(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["run", "kmc_vs_ode", "--wrkers", "2"])
    assert exit_info.value.code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "--wrkers" in lines[0], lines


def _snapshot(folder):
    """Every file under folder: relative path -> (bytes, mtime)."""
    return {
        str(p.relative_to(folder)): (p.read_bytes(), p.stat().st_mtime_ns)
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def test_a_folder_holding_another_run_is_refused_and_left_untouched(tmp_path, tiny, capsys):
    config, other = (str(p) for p in tiny)
    out = tmp_path / "run"
    quick = ["-o", str(out), "--no-progress", "--no-plot"]
    assert main(["run", config, *quick]) == 0
    before = _snapshot(out)
    for args in (["run", other, *quick], ["run", config, *quick, "--seed", "3"]):
        capsys.readouterr()
        assert main(args) == 2
        line = _one_error_line(capsys)
        assert "holds a finished 'kmc_vs_ode' run, seed 1" in line and "--overwrite" in line
        assert _snapshot(out) == before  # byte for byte, not even rewritten
    # a config refused by its schema, even with --overwrite or --resume, touches nothing
    bad = tmp_path / "configs" / "bad.toml"
    bad.write_text(TINY.replace("x = 0.5", "xx = 0.5"))
    for extra in ([], ["--overwrite"], ["--resume"]):
        assert main(["run", str(bad), *quick, *extra]) == 2
        assert "did you mean 'x'?" in _one_error_line(capsys)
        assert _snapshot(out) == before
    assert main(["run", config, *quick]) == 0  # the same run again is allowed
    # --overwrite removes the old results first: nothing of the old run survives
    assert main(["run", other, *quick, "--overwrite"]) == 0
    assert json.loads((out / "meta.json").read_text())["study"] == "stationary"
    assert not (out / "profiles.csv").read_text().startswith("time")  # the stationary one
    assert not (out / "summary.csv").read_text().startswith("capacity")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["configs", "run"]  # no leftovers


def test_a_folder_that_holds_no_run_is_never_used(tmp_path, tiny, capsys):
    (tmp_path / "notes.txt").write_text("my thesis")
    args = ["run", str(tiny[0]), "-o", str(tmp_path), "--no-progress"]
    for extra in ([], ["--overwrite"]):
        assert main([*args, *extra]) == 2
        assert "holds no kinetic run" in _one_error_line(capsys)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["configs", "notes.txt"]
    assert main([*args, "--resume", "--overwrite"]) == 2
    assert "not both" in _one_error_line(capsys)


def test_a_folder_with_another_programs_meta_json_is_no_run(tmp_path, tiny, capsys):
    """Any meta.json used to make a folder "an unfinished 'unknown' run": status gave it a
    state and a --resume line (exit 0), and --overwrite, which the refusal offered, deleted
    the folder's files.  A kinetic record has a fingerprint: without one the folder is
    never used, never replaced, and status and plot say why."""
    folder = tmp_path / "data"
    folder.mkdir()
    (folder / "meta.json").write_text(json.dumps({"dataset": "my measurements"}))
    (folder / "precious.csv").write_text("1,2,3\n")
    before = _snapshot(folder)
    args = ["run", str(tiny[0]), "-o", str(folder), "--no-progress", "--no-plot"]
    for extra in ([], ["--resume"], ["--overwrite"]):
        assert main([*args, *extra]) == 2
        line = _one_error_line(capsys)
        assert "holds no kinetic run (its meta.json is not kinetic's)" in line, line
    assert main(["status", str(folder)]) == 2
    assert "holds no kinetic run (its meta.json is not kinetic's)" in _one_error_line(capsys)
    assert main(["plot", str(folder)]) == 2
    assert "holds no finished run" in _one_error_line(capsys)
    (folder / "progress.json").write_text("[1, 2]")  # JSON, but no object
    assert main(["status", str(folder)]) == 2
    assert "its meta.json and progress.json are not kinetic's" in _one_error_line(capsys)
    (folder / "progress.json").unlink()
    assert _snapshot(folder) == before
    assert main(["status", str(tmp_path / "nowhere")]) == 2
    assert "holds no kinetic run (no such folder)" in _one_error_line(capsys)


def test_a_run_refused_by_validation_creates_nothing(tmp_path, capsys):
    config = tmp_path / "bad.toml"
    config.write_text(TINY.replace("x = 0.5", "x = 2.0"))
    assert main(["run", str(config), "-o", str(tmp_path / "out"), "--no-progress"]) == 2
    assert "x must be" in _one_error_line(capsys)
    assert not (tmp_path / "out").exists()


def test_plot_of_an_unfinished_run_says_so_in_one_line(tmp_path, tiny, capsys):
    out = tmp_path / "run"
    assert main(["run", str(tiny[0]), "-o", str(out), "--no-progress", "--no-plot"]) == 0
    meta = json.loads((out / "meta.json").read_text())
    (out / "meta.json").write_text(json.dumps({**meta, "complete": False}))
    capsys.readouterr()
    assert main(["plot", str(out)]) == 2
    assert "unfinished" in _one_error_line(capsys)
    (out / "meta.json").write_text(json.dumps(meta))
    (out / "profiles.csv").unlink()
    assert main(["plot", str(out)]) == 2
    assert "missing profiles.csv" in _one_error_line(capsys)


def test_unknown_builtin_and_plot_without_run(tmp_path, capsys):
    assert main(["run", "no_such_study"]) == 2
    assert "unknown study" in _one_error_line(capsys)
    assert main(["plot", str(tmp_path)]) == 2
    assert "no finished run" in _one_error_line(capsys)


def test_kmc_vs_ode_smoke_end_to_end(smoke_run, smoke_figures):
    tmp_path = smoke_run("kmc_vs_ode")
    smoke_figures("kmc_vs_ode")
    profiles = pd.read_csv(tmp_path / "profiles.csv")
    assert {"time", "plane", "species", "capacity", "mean", "sem", "ode", "z"} <= set(profiles)
    summary = pd.read_csv(tmp_path / "summary.csv")
    # at the largest L the ensemble agrees with the ODE within a few standard errors
    assert summary.sort_values("capacity")["max_abs_z"].iloc[-1] < 5.0
    assert summary.sort_values("capacity")["rms_discrepancy"].is_monotonic_decreasing
    scaling = pd.read_csv(tmp_path / "scaling.csv")
    assert scaling["exponent"].iloc[0] < -0.3
    meta = json.loads((tmp_path / "meta.json").read_text())
    for key in ("config", "seed", "kinetic_version", "git_commit", "wall_time", "tasks"):
        assert key in meta
    assert meta["complete"] is True
    assert all(task["events"] > 0 for task in meta["tasks"].values())
    assert (tmp_path / "kmc_vs_ode.png").stat().st_size > 10_000
    assert (tmp_path / "kmc_vs_ode.pdf").is_file()


def test_same_seed_same_csv_and_seed_flag_changes_it(tmp_path, tiny):
    args = ["run", str(tiny[0]), "--no-progress", "--no-plot"]
    assert main([*args, "-o", str(tmp_path / "a"), "--workers", "1"]) == 0
    assert main([*args, "-o", str(tmp_path / "b"), "--workers", "2"]) == 0
    assert main([*args, "-o", str(tmp_path / "c"), "--seed", "5"]) == 0
    a = (tmp_path / "a" / "profiles.csv").read_bytes()
    assert a == (tmp_path / "b" / "profiles.csv").read_bytes()
    assert a != (tmp_path / "c" / "profiles.csv").read_bytes()


def test_plot_redraws_a_finished_run(tmp_path, tiny):
    out = tmp_path / "run"
    assert main(["run", str(tiny[1]), "-o", str(out), "--no-progress", "--no-plot"]) == 0
    assert not list(out.glob("stationary.*"))
    assert main(["plot", str(out)]) == 0
    for ext in ("png", "pdf"):
        path = out / f"stationary.{ext}"
        assert path.is_file() and path.stat().st_size > 10_000


def test_compaction_smoke_end_to_end(smoke_run):
    tmp_path = smoke_run("compaction")
    data = pd.read_csv(tmp_path / "observables.csv")
    assert set(data.protocol) == {"fixed_x", "x_zero", "taps"}
    taps = data[data.protocol == "taps"]  # one row per tap: the smoke size has 60 taps
    assert taps[taps.solver == "ode"].tap.tolist() == list(range(1, 61))
    kmc_taps = taps[taps.solver == "kmc"].tap.tolist()  # as far as its budget reached
    assert kmc_taps == list(range(1, len(kmc_taps) + 1))
    ode = data[(data.protocol == "fixed_x") & (data.solver == "ode")]
    assert ode.time.max() / ode.time.min() >= 1e12  # at least 12 decades
    assert ode.free_energy.diff().dropna().max() <= 1e-9  # Lyapunov: F never increases
    x_zero = data[(data.protocol == "x_zero") & (data.solver == "ode")]
    assert x_zero.energy.diff().dropna().max() <= 1e-9  # x = 0: only downward moves
    assert x_zero.bottom_density.is_monotonic_increasing
    reach = pd.read_csv(tmp_path / "kmc_reach.csv").set_index(["protocol", "solver"])
    assert (reach.time_reached > 0).all()
    # the accelerated KMC follows fixed x to the last time, the exact one stops at its budget
    fast, exact = reach.loc[("fixed_x", "kmc_accelerated")], reach.loc[("fixed_x", "kmc")]
    assert fast.time_reached == fast.time_requested == ode.time.max()
    assert fast.status == "success" and fast.acceleration == "bond-scaling"
    assert fast.bond_scaling_margin == 100.0 and exact.acceleration == "none"
    assert exact.time_reached < fast.time_reached
    # its estimated scaling error (kinetic.scaling_error), within the tolerance; 0 without
    # acceleration; per time in meta.json
    assert 0 < fast.scaling_error <= fast.bond_scaling_tolerance
    assert fast.scaling_error_margin == fast.bond_scaling_margin
    assert (reach.loc[reach.acceleration == "none", "scaling_error"] == 0).all()
    task = json.loads((tmp_path / "meta.json").read_text())["tasks"]["kmc_accelerated_fixed_x"]
    assert len(task["scaling_error"]) == len(ode) and max(task["scaling_error"]) == task[
        "scaling_error_max"] == fast.scaling_error  # fmt: skip
    kmc = data[(data.protocol == "fixed_x") & (data.solver == "kmc_accelerated")]
    assert kmc.time.max() == ode.time.max() and kmc.bulk_density_sem.notna().all()
    assert kmc.bulk_density_sem.iloc[-1] > 0  # replicas differ once grains have moved
    # <name>_z: the KMC's discrepancy from the ODE at the same protocol and time
    assert data.loc[data.solver == "ode", "bulk_density_z"].isna().all()
    reference = ode.set_index("time").bulk_density.loc[kmc.time].to_numpy()
    moved = (kmc.bulk_density_sem > 0).to_numpy()
    gap = kmc.bulk_density.to_numpy()[moved] - reference[moved]
    expected = gap / kmc.bulk_density_sem.to_numpy()[moved]
    np.testing.assert_allclose(kmc.bulk_density_z[moved], expected, rtol=1e-12)
    assert {f"{name}_z" for name in ("bottom_density", "energy", "free_energy")} <= set(data)
    # the chain's predicted mean at the KMC's L, on the fixed-x ODE rows only: from the KMC's
    # own start, then denser than the ODE by O(1/L) (the KMC's bias: 0.3/L to 0.4/L in bulk)
    theory = "lowest_planes_density_linear_noise"
    assert data.loc[data.solver != "ode", theory].isna().all()
    assert data.loc[(data.solver == "ode") & (data.protocol != "fixed_x"), theory].isna().all()
    capacity = int(reach.capacity.iloc[0])
    bias = capacity * (ode[theory] - ode.lowest_planes_density).to_numpy()
    assert abs(bias[0]) < 1e-3 and 0.1 < bias[-1] < 1.0
    tracers = pd.read_csv(tmp_path / "tracers.csv")
    assert set(tracers.solver) == {"ode", "kmc", "kmc_accelerated"}
    late = tracers[(tracers.solver == "kmc_accelerated")].iloc[-1]
    assert late.time == ode.time.max() and late.msd > 1.0 and late.mean_height > 0
    meta = json.loads((tmp_path / "meta.json").read_text())
    record = meta["tasks"]["kmc_accelerated_fixed_x"]
    assert record["acceleration"]["margin"] == 100.0 and record["events"] > 0
    assert meta["tasks"]["kmc_fixed_x"]["acceleration"] is None
    fits = pd.read_csv(tmp_path / "fits.csv")
    assert {"knight", "kww", "ei"} <= set(fits.law)
    knight = fits[
        (fits.protocol == "fixed_x")
        & (fits.solver == "ode")
        & (fits.law == "knight")
        & (fits.observable == "bulk_density")
    ]
    assert knight.converged.all() and (knight.stderr >= 0).all()


def test_task_seeds_are_distinct_and_stable(tmp_path):
    from kinetic.workflow.runs import RunContext

    ctx = RunContext("kmc_vs_ode", {}, tmp_path, seed=1)
    keys = ["kmc_L1600", "kmc_L16000", "kmc_batch0", "kmc_batch1", ("kmc", 0), ("kmc", 1)]
    states = [ctx.seed_for(*np.atleast_1d(k)).generate_state(4).tolist() for k in keys]
    assert len({tuple(s) for s in states}) == len(keys)
    again = RunContext("kmc_vs_ode", {}, tmp_path, seed=1)
    assert again.seed_for("kmc_L1600").generate_state(4).tolist() == states[0]
    other = RunContext("kmc_vs_ode", {}, tmp_path, seed=2)
    assert other.seed_for("kmc_L1600").generate_state(4).tolist() != states[0]


def test_the_package_never_imports_pyplot():
    code = (
        "import sys, kinetic, kinetic.experiments\n"
        "import kinetic.workflow.runs, kinetic.workflow.config, kinetic.cli\n"
        "from kinetic import experiments\n"
        "[experiments.study_module(name) for name in experiments.STUDIES]\n"
        "print('matplotlib.pyplot' in sys.modules)\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "False"


def test_a_plain_rerun_refuses_an_interrupted_run_and_resume_finishes_it_once(
    tmp_path, monkeypatch, capsys
):
    config, out, quick = interrupted_run(tmp_path, monkeypatch, capsys)
    meta = json.loads((out / "meta.json").read_text())
    assert [s["outcome"] for s in meta["sessions"]] == ["interrupted"]
    before = _snapshot(out)
    assert main(["run", str(config), *quick]) == 2  # plain rerun: refused, files untouched
    assert meta["planned"] == ["kmc_L2000", "kmc_L50"]
    line = _one_error_line(capsys)
    assert "0 of 2 tasks done, interrupted in task kmc_L2000" in line, line
    assert "--resume" in line and "--overwrite" in line
    assert _snapshot(out) == before
    assert main(["run", str(config), *quick, "--resume"]) == 0
    meta = json.loads((out / "meta.json").read_text())
    assert [s["outcome"] for s in meta["sessions"]] == ["interrupted", "complete"]
    # --resume, or a plain rerun, of the finished run: nothing to do, said in one line
    finished = _snapshot(out)
    for extra in (["--resume"], []):
        capsys.readouterr()
        assert main(["run", str(config), *quick, *extra]) == 0
        said = capsys.readouterr().out.strip().splitlines()
        assert len(said) == 1 and "already holds this finished" in said[0], said
        assert "nothing to do" in said[0] and "2 of 2 tasks done" in said[0]
        assert _snapshot(out) == finished  # no session added, nothing recomputed
    # --overwrite starts afresh: one session, the same numbers as an uninterrupted run
    assert main(["run", str(config), *quick, "--overwrite"]) == 0
    meta = json.loads((out / "meta.json").read_text())
    assert [s["outcome"] for s in meta["sessions"]] == ["complete"]
    assert (out / "profiles.csv").read_bytes() == finished["profiles.csv"][0]


def test_status_says_where_a_run_stands(tmp_path, monkeypatch, capsys):
    config, out, quick = interrupted_run(tmp_path, monkeypatch, capsys)
    fingerprint = json.loads((out / "meta.json").read_text())["fingerprint"]
    assert main(["status", str(out)]) == 0
    text = capsys.readouterr().out
    # the fingerprint is a dict of parts; status names it by 16 hex digits of its JSON
    digest = hashlib.sha256(json.dumps(fingerprint, sort_keys=True).encode()).hexdigest()[:16]
    assert f"'kmc_vs_ode' run, seed 3, config fingerprint {digest}" in text
    assert "state: interrupted in task kmc_L2000" in text
    assert "tasks: 0 of 2 tasks done" in text and "to do: kmc_L2000, kmc_L50" in text
    assert "checkpoint: kmc_L2000" in text and "--resume" in text
    assert main(["run", str(config), *quick, "--resume"]) == 0
    capsys.readouterr()
    assert main(["status", str(out)]) == 0
    text = capsys.readouterr().out
    assert "state: finished" in text and "tasks: 2 of 2 tasks done: kmc_L2000, kmc_L50" in text
    assert "sessions: 2 (interrupted, complete)" in text and "--resume" not in text
    (tmp_path / "empty").mkdir()
    assert main(["status", str(tmp_path / "empty")]) == 2
    assert "holds no kinetic run" in _one_error_line(capsys)


def test_a_fault_inside_the_computation_keeps_its_traceback_and_what_was_computed(
    tmp_path, tiny, monkeypatch, capsys
):
    """A bug (here a ValueError) raised while computing the second task is no bad input: its
    traceback shows, the first task's part stays and meta.json records the failure."""
    from kinetic import kmc as kmc_module

    real = kmc_module.simulate_kmc

    def faulty(model, initial, times, **kwargs):
        if kwargs["capacity"] == 20:
            raise ValueError("a bug deep inside")
        return real(model, initial, times, **kwargs)

    monkeypatch.setattr(kmc_module, "simulate_kmc", faulty)
    out = tmp_path / "run"
    assert main(["run", str(tiny[0]), "-o", str(out), "--no-progress", "--no-plot"]) == 1
    err = capsys.readouterr().err
    assert "Traceback" in err and "ValueError: a bug deep inside" in err
    assert err.strip().splitlines()[-1].startswith("kinetic: the run failed in task kmc_L20")
    assert (out / "parts" / "profiles_L10.csv").is_file()
    meta = json.loads((out / "meta.json").read_text())
    assert meta["complete"] is False and meta["outcome"] == "failed"
    error = {"type": "ValueError", "message": "a bug deep inside", "task": "kmc_L20"}
    assert meta["error"] == error and meta["sessions"][-1]["error"] == error
    assert list(meta["tasks"]) == ["kmc_L10"]
    assert main(["status", str(out)]) == 0
    said = "failed in task kmc_L20 at "
    text = capsys.readouterr().out
    assert said in text and "ValueError: a bug deep inside" in text
    part = _snapshot(out)["parts/profiles_L10.csv"]
    assert main(["run", str(tiny[0]), "-o", str(out), "--no-progress", "--no-plot"]) == 2
    assert said in _one_error_line(capsys)
    monkeypatch.undo()  # the bug fixed: --resume computes what is missing, keeps the rest
    assert (
        main(["run", str(tiny[0]), "-o", str(out), "--no-progress", "--no-plot", "--resume"]) == 0
    )
    assert _snapshot(out)["parts/profiles_L10.csv"] == part
    outcomes = [s["outcome"] for s in json.loads((out / "meta.json").read_text())["sessions"]]
    assert outcomes == ["failed", "complete"]


def test_bad_input_found_while_computing_is_one_line(tmp_path, tiny, monkeypatch, capsys):
    from kinetic import kmc as kmc_module
    from kinetic.workflow.runs import StudyInputError

    def refuse(model, initial, times, **kwargs):
        raise StudyInputError("the cluster went away")

    monkeypatch.setattr(kmc_module, "simulate_kmc", refuse)
    out = tmp_path / "run"
    assert main(["run", str(tiny[0]), "-o", str(out), "--no-progress", "--no-plot"]) == 2
    assert "the cluster went away" in _one_error_line(capsys)
    meta = json.loads((out / "meta.json").read_text())
    assert meta["error"]["type"] == "StudyInputError" and meta["error"]["task"] == "kmc_L10"


def test_progress_reaches_a_log_labelled_with_each_task(tmp_path, tiny, capsys):
    """stderr is no terminal here: a timestamped line per task start and end, labelled."""
    out = tmp_path / "run"
    args = ["run", str(tiny[0]), "-o", str(out), "--no-plot", "--progress-interval", "0.01"]
    assert main(args) == 0
    lines = capsys.readouterr().err.strip().splitlines()
    assert all(line[:4].isdigit() and "Z kinetic: kmc_vs_ode: " in line for line in lines)
    text = "\n".join(lines)
    for task in ("kmc_L10", "kmc_L20"):
        assert f"kmc_vs_ode: {task}: started" in text
        assert f"kmc_vs_ode: {task}: 4 replicas, 0 of 8 chunks done at the start" in text
        assert f"kmc_vs_ode: {task}: done after" in text and "events/s" in text
        assert f"kmc_vs_ode: {task}: finished in" in text
    assert main([*args[:-2], "--no-progress", "--overwrite"]) == 0
    assert capsys.readouterr().err == ""


def test_overwrite_puts_the_old_run_back_when_the_new_one_stops_before_computing(
    tmp_path, tiny, monkeypatch, capsys
):
    from kinetic.experiments import stationary

    config, other = (str(p) for p in tiny)
    out = tmp_path / "run"
    quick = ["-o", str(out), "--no-progress", "--no-plot"]
    assert main(["run", config, *quick]) == 0
    before = _snapshot(out)

    def refused_in_setup(ctx):
        raise ValueError("mass = 4 does not fit in 20 planes")

    monkeypatch.setattr(stationary, "run", refused_in_setup)
    capsys.readouterr()
    assert main(["run", other, *quick, "--overwrite"]) == 2
    assert "does not fit" in _one_error_line(capsys)
    assert _snapshot(out) == before  # the old run is back, byte for byte
    assert sorted(p.name for p in tmp_path.iterdir()) == ["configs", "run"]  # no leftovers


def test_a_run_another_process_holds_is_refused_and_a_killed_one_is_named(tmp_path, tiny, capsys):
    import os
    import platform

    config = str(tiny[0])
    out = tmp_path / "run"
    quick = ["-o", str(out), "--no-progress", "--no-plot"]
    assert main(["run", config, *quick]) == 0
    meta = json.loads((out / "meta.json").read_text())
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)  # fmt: skip
    for pid, expected in ((os.getppid(), "is running this run now"),
                          (int(dead.stdout), "stopped without a word (killed?)")):  # fmt: skip
        running = {"outcome": "running", "host": platform.node(), "pid": pid, "started": "then"}
        (out / "meta.json").write_text(
            json.dumps({**meta, "complete": False, "sessions": [running]})
        )
        capsys.readouterr()
        for extra in ([], ["--resume"]) if pid == os.getppid() else ([],):
            assert main(["run", config, *quick, *extra]) == 2
            assert expected in _one_error_line(capsys)
        # status: no "continue with --resume" while the run runs (it would be refused), and
        # the running session's wall time, recorded at its end, is said not to be counted
        assert main(["status", str(out)]) == 0
        text = capsys.readouterr().out
        assert ("continue with:" in text) is (pid != os.getppid()), text
        assert "sessions: 1 (running), 0 s of wall time (a session marked running" in text
