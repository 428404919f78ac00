"""Studies keep their ensembles (issue 21, part 3): every study that runs KMC writes each
ensemble as netCDF beside its CSVs, and ``kinetic.open_run`` returns the frames, meta.json and
datasets of a finished or an interrupted run."""

from __future__ import annotations

import json
import re
import shutil

import numpy as np
import pytest
from helpers import interrupted_run, when_all_replicas_observed

import kinetic
from kinetic import Trajectory
from kinetic.cli import main

KMC_STUDIES = ["annealing", "compaction", "kmc_vs_ode", "lyapunov", "segregation", "sweep"]


def _dataset_name(study: str, task: str) -> str:
    return f"points/{task.removeprefix('point:')}" if study == "sweep" else f"ensembles/{task}"


@pytest.mark.parametrize("study", KMC_STUDIES)
def test_every_kmc_task_of_a_study_keeps_its_ensemble(smoke_run, study):
    run = kinetic.open_run(smoke_run(study))
    assert run.complete and run.meta["study"] == study
    # the KMC tasks are those whose record counts events
    kmc_tasks = {task: rec for task, rec in run.meta["tasks"].items() if "events" in rec}
    assert kmc_tasks, "the study ran no KMC"
    for task, record in kmc_tasks.items():
        name = _dataset_name(study, task)
        assert name in run.datasets, (name, list(run.datasets))
        ensemble = run.trajectory(name)
        assert ensemble.metadata["solver"] == "kmc"
        assert ensemble.status == record.get("status", "success")  # a budget stop is kept too
        assert ensemble.stats["events"] == record["events"]  # the task's own ensemble
        dataset = run.datasets[name]
        if study == "sweep":  # the sweep keeps per-replica observables, not densities
            assert any(v.startswith("replica_observables.") for v in dataset.data_vars)
        else:
            assert dataset.sizes["replica"] == ensemble.metadata["replicas"]
            np.testing.assert_array_equal(
                dataset["replicas"].mean("replica").values, ensemble.density
            )  # NaN rows of a budget stop included
    for name in run.frames:  # every CSV is there too
        assert len(run.frames[name].columns) > 0


def test_the_ensemble_is_the_one_the_csvs_were_made_from(smoke_run):
    run = kinetic.open_run(smoke_run("kmc_vs_ode"))
    profiles = run.frames["profiles"]
    for capacity in profiles["capacity"].unique():
        ens = run.datasets[f"ensembles/kmc_L{capacity}"]
        rows = profiles[profiles["capacity"] == capacity]
        # the ensemble mean at each CSV row's (time, species, plane)
        picked = ens["density"].to_numpy()[
            np.searchsorted(ens["time"].values, rows["time"].to_numpy()),
            [list(ens["species"].values).index(s) for s in rows["species"]],
            rows["plane"].to_numpy(),
        ]
        assert picked.size == len(rows) > 0
        np.testing.assert_allclose(picked, rows["mean"].to_numpy(), rtol=1e-14, atol=0.0)


def test_open_run_reads_what_a_killed_run_left(tmp_path, smoke_run):
    """A run killed before it wrote meta.json: the CSVs and datasets it finished are read."""
    out = tmp_path / "run"
    shutil.copytree(smoke_run("kmc_vs_ode"), out)
    (out / "meta.json").unlink()
    (out / "ensembles" / "kmc_L400.nc").unlink()
    run = kinetic.open_run(out)
    assert run.meta is None and not run.complete and run.progress["tasks"]
    assert "ensembles/kmc_L400" not in run.datasets and "ensembles/kmc_L25" in run.datasets
    with pytest.raises(KeyError, match="ensembles/kmc_L25"):  # the message lists what exists
        run.datasets["ensembles/kmc_L400"]


def test_open_run_refuses_a_missing_directory(tmp_path):
    with pytest.raises(ValueError, match="path: no directory"):
        kinetic.open_run(tmp_path / "nothing")


def test_an_interrupted_run_keeps_what_its_ensemble_computed(tmp_path, monkeypatch, capsys):
    config, out, quick = interrupted_run(tmp_path, monkeypatch, capsys)

    run = kinetic.open_run(out)
    assert not run.complete and run.meta["sessions"][-1]["outcome"] == "interrupted"
    assert list(run.datasets) == ["ensembles/kmc_L2000"]
    stopped = run.trajectory("ensembles/kmc_L2000")
    # the signal stops the ensemble (its rows up to the last time reached, NaN after), or on
    # a loaded machine it lands just after the ensemble finished (then all rows are there)
    if stopped.status_code == Trajectory.STATUS_CANCELLED:
        assert stopped.observed < stopped.times.size
        assert np.isnan(stopped.replicas[:, stopped.observed :]).all()
        assert run.datasets["ensembles/kmc_L2000"].attrs["status_code"] == 2
    else:
        assert stopped.success and np.isfinite(stopped.replicas).all()

    assert main(["run", str(config), *quick, "--resume"]) == 0
    capsys.readouterr()
    done = kinetic.open_run(out)
    assert done.complete and sorted(done.datasets) == ["ensembles/kmc_L2000", "ensembles/kmc_L50"]
    finished = done.trajectory("ensembles/kmc_L2000")
    assert finished.success and np.isfinite(finished.replicas).all()
    assert json.loads((out / "meta.json").read_text())["complete"]


def test_the_readme_analysis_of_a_run_runs(smoke_run):
    """The README's three-line analysis with ``kinetic.open_run``, on the smoke run."""
    import re
    from pathlib import Path

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    lines = re.findall(r"^    (run = kinetic\.open_run.*\n(?:    .*\n){2})", readme, re.M)
    assert len(lines) == 1, "the README's open_run example is gone"
    code = re.sub(r"^    ", "", lines[0], flags=re.M).replace(
        '"out/kmc_vs_ode"', repr(str(smoke_run("kmc_vs_ode")))
    )
    namespace = {"kinetic": kinetic}
    exec(compile(code, "README open_run example", "exec"), namespace)
    ens = namespace["ens"]
    assert ens.sizes["replica"] >= 2 and "replicas" in ens


@pytest.mark.parametrize("study", KMC_STUDIES)
def test_the_study_page_names_its_netcdf_files(smoke_run, study):
    """Every netCDF file of the smoke run matches a file pattern the study's page names in
    backticks (``ensembles/kmc_L<capacity>.nc``: ``<...>`` stands for any name part)."""
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "studies" / f"{study}.md").read_text()
    patterns = [
        re.compile("".join("[^/]+" if p.startswith("<") else re.escape(p)
                           for p in re.split(r"(<[^>]+>)", name)))
        for name in re.findall(r"`([\w/<>.=-]+\.nc)`", text)
    ]  # fmt: skip
    run = kinetic.open_run(smoke_run(study))
    assert run.datasets
    for name in run.datasets:
        assert any(p.fullmatch(f"{name}.nc") for p in patterns), f"{study}.md: {name}.nc"


def test_run_context_keeps_what_a_stopped_ensemble_computed(tmp_path, monkeypatch):
    """``RunContext.kmc`` writes the result a cancelled ensemble carries before the exception
    goes on: rows up to the last time every replica reached, NaN after, code CANCELLED."""
    import threading

    from kinetic import Cancelled, Model
    from kinetic.workflow.runs import RunContext

    model = Model.monodisperse(10, 0.5)
    cancel = threading.Event()
    when_all_replicas_observed(monkeypatch, 1, 2, cancel.set)
    ctx = RunContext("kmc_vs_ode", {}, tmp_path, seed=4)
    with pytest.raises(Cancelled) as stop:
        ctx.kmc("kmc_L50", model, np.full(10, 0.5), [0.5, 1.0, 1e9], capacity=50, replicas=2,
                cancel=cancel)  # fmt: skip
    partial = stop.value.result
    assert partial.status_code == Trajectory.STATUS_CANCELLED and partial.observed == 2
    run = kinetic.open_run(tmp_path)
    assert list(run.datasets) == ["ensembles/kmc_L50"]
    kept = run.trajectory("ensembles/kmc_L50")
    assert kept.status == partial.status and kept.observed == 2
    np.testing.assert_array_equal(kept.replicas, partial.replicas)  # NaN rows included
    assert np.isnan(kept.replicas[:, 2]).all() and np.isfinite(kept.replicas[:, :2]).all()


def test_a_stopped_ensemble_that_cannot_be_written_still_stops(tmp_path, monkeypatch):
    import threading

    from kinetic import Cancelled, Model
    from kinetic.workflow.runs import RunContext

    def broken(self, name, result):
        raise OSError("disk full")

    monkeypatch.setattr(RunContext, "write_dataset", broken)
    cancel = threading.Event()
    when_all_replicas_observed(monkeypatch, 0, 2, cancel.set)
    ctx = RunContext("kmc_vs_ode", {}, tmp_path, seed=4)
    with pytest.warns(RuntimeWarning, match="not written .*disk full"), pytest.raises(Cancelled):
        ctx.kmc("kmc_L50", Model.monodisperse(10, 0.5), np.full(10, 0.5), [0.5, 1e9],
                capacity=50, replicas=2, cancel=cancel)  # fmt: skip
