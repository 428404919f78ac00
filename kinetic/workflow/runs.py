"""Running a study: output directory, atomic files, metadata, resumable tasks.

Every file is written to a temporary name in the same directory and renamed into place, so a
killed run never leaves a truncated CSV.  A study is a sequence of named *tasks*; a finished
task's outputs are recorded in ``progress.json`` and a rerun with ``resume=True`` skips it.
Long KMC tasks checkpoint their replicas through :func:`kinetic.simulate_kmc`'s
``checkpoint`` argument (path from :meth:`RunContext.checkpoint_path`).

A run has two phases.  *Setup* reads the config and builds the inputs (models, initial
states, times); a ``ValueError`` there is bad input.  The *computation* starts with the first
task (or :meth:`RunContext.begin`); from then on only :class:`StudyInputError` is bad input,
anything else is a fault of the computation, recorded in ``meta.json`` with its task.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import platform
import subprocess
import time
import warnings
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .. import _progress
from .._atomic import atomic_write_bytes, atomic_write_text
from .._identity import changes
from .._kernels import SOURCE_DIGEST
from .._version import __version__
from ..solver_stats import KMCStats

__all__ = [
    "RunContext",
    "StudyInputError",
    "atomic_write_bytes",
    "atomic_write_text",
    "kmc_record",
    "run_fingerprint",
]


class StudyInputError(ValueError):
    """Bad input found while a study computes (a config value only the computation can judge,
    an unreachable cluster): the ``kinetic`` command reports it in one line, exit status 2.

    Any other exception raised during the computation is a fault: the command shows its
    traceback, keeps what was computed and records the failure in ``meta.json``.
    """


def jsonable(value):
    """``value`` with mappings, sequences, arrays, NumPy scalars and paths made JSON types."""
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    return value


def git_commit() -> str | None:
    """The checkout's commit, when the package runs from a git checkout."""
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


def environment() -> dict:
    """Versions of the stack and what the machine is, for meta.json."""
    import importlib.metadata
    import os
    import sys

    versions = {"kinetic": __version__, "python": platform.python_version()}
    for package in ("numpy", "scipy", "numba", "pandas"):
        try:
            versions[package] = importlib.metadata.version(package)
        except importlib.metadata.PackageNotFoundError:
            versions[package] = None
    return {
        "versions": versions,
        "machine": {
            "architecture": platform.machine(),
            "cpu": _cpu_model(),
            "cores": os.cpu_count(),
            "system": platform.platform(),
            "host": platform.node(),
        },
        "command": list(sys.argv),
    }


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as cpuinfo:
            for line in cpuinfo:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def kmc_record(run) -> dict:
    """What ``meta.json`` keeps of a KMC run: how far it got, the events it executed, its
    status and, with acceleration, the settings and the scaling it used at its last time."""
    stats: KMCStats = run.stats
    reached = run.observed
    record = {
        "time_reached": float(run.times[reached - 1]) if reached else 0.0,
        "status": run.status,
        "events": int(stats.events),
        "wall_time": float(stats.wall_time_total),
        "acceleration": run.metadata.get("acceleration"),
    }
    if record["acceleration"] is not None:
        last = reached - 1 if reached else None
        record.update(
            stages=int(stats.stages),
            guard_trips=int(stats.guard_trips),
            final_scaling_min=None if last is None else float(stats.scaling_min[last]),
            final_scaling_median=None if last is None else float(stats.scaling_median[last]),
            final_scaled_bonds=None if last is None else float(stats.scaled_bonds[last]),
            **_scaling_error_record(stats, run.times, reached),
        )
    return record


def _scaling_error_record(stats: KMCStats, times: np.ndarray, reached: int) -> dict:
    """The scaling-error estimate (:mod:`kinetic.scaling_error`) at the times reached:
    per time, its largest value and where, the tolerance and the margin that meets it (None
    where not finite: not estimated, or no margin tried meets it)."""
    error = np.asarray(stats.scaling_error[:reached], dtype=float)
    known = np.isfinite(error)
    worst = int(np.argmax(np.where(known, error, -1.0))) if known.any() else None
    margin = float(stats.scaling_error_margin)
    return {
        "scaling_error": [float(v) if np.isfinite(v) else None for v in error],
        "scaling_error_max": None if worst is None else float(error[worst]),
        "scaling_error_max_time": None if worst is None else float(times[worst]),
        "scaling_error_tolerance": float(stats.scaling_error_tolerance),
        "scaling_error_margin": margin if math.isfinite(margin) else None,
    }


def run_fingerprint(study: str, config: Mapping, seed: int) -> dict:
    """What makes two runs the same run, part by part (JSON types, so that a fingerprint read
    back from ``progress.json`` or ``meta.json`` compares equal): the study, every value of
    its config (one part per key, ``"config model.x"``), the seed, the package version and
    the digest of the kernel sources.  :func:`kinetic._identity.changes` names the parts two
    fingerprints differ in."""
    parts = {"study": study, "seed": int(seed)}

    def flatten(table: Mapping, prefix: str) -> None:
        for key, value in table.items():
            if isinstance(value, Mapping):
                flatten(value, f"{prefix}{key}.")
            else:
                parts[f"config {prefix}{key}"] = value

    flatten(dict(config), "")
    parts.update({"kinetic version": __version__, "kernel sources": SOURCE_DIGEST})
    return jsonable(parts)


class RunContext:
    """What a study sees: its config, seeds, output directory and resumable tasks.

    Parameters
    ----------
    study : str
        Study name (recorded in metadata).
    config : mapping
        The merged configuration (plain TOML data: it is what the run's fingerprint and
        ``meta.json`` record).
    outdir : path
        Output directory (created).
    seed : int
        Root seed of the study; tasks derive their seeds with :meth:`seed_for`.
    smoke, resume, progress : bool
    workers : int or None
        Worker threads for KMC ensembles (and for the local executor of sweeps).
    scheduler : str or None
        Dask scheduler address or scheduler file for sweeps
        (:func:`kinetic.workflow.executors.executor_for`; None: ``$KINETIC_SCHEDULER`` or
        local threads).
    checkpoint_interval : float
        Seconds of wall clock between KMC checkpoints.
    progress_interval : float
        Seconds between progress status lines when standard error is no terminal.
    settings : dataclass, optional
        ``config`` already checked against the study's schema (its module's ``Config``), by
        whoever read it (the command line); the study reads it as :attr:`settings`.

    Attributes
    ----------
    computing : bool
        True once the computation has started (:meth:`begin`).
    current_task : str or None
        The task being computed (None between tasks).
    stopped_in : str or None
        The task an exception (a fault, an interrupt) left, for the failure record.
    planned : list of str
        Every task of the run, when the study has declared them (:meth:`plan`).
    """

    def __init__(
        self,
        study: str,
        config: Mapping,
        outdir: str | Path,
        *,
        seed: int = 0,
        smoke: bool = False,
        resume: bool = False,
        progress: bool = False,
        workers: int | None = None,
        scheduler: str | None = None,
        checkpoint_interval: float = 300.0,
        progress_interval: float = _progress.DEFAULT_INTERVAL,
        settings: Any = None,
    ):
        self.study = study
        self.config = dict(config)
        self.outdir = Path(outdir)
        self.outdir.mkdir(parents=True, exist_ok=True)
        self.seed = int(seed)
        self.smoke, self.resume, self.progress = smoke, resume, progress
        self.workers = workers
        self.scheduler = scheduler
        self.checkpoint_interval = float(checkpoint_interval)
        self.progress_interval = float(progress_interval)
        self.computing = False
        self.current_task: str | None = None
        self.stopped_in: str | None = None
        self.planned: list[str] = []
        self._on_begin: list[Callable[[], None]] = []
        self._start = time.perf_counter()
        self._progress_file = self.outdir / "progress.json"
        self._fingerprint = run_fingerprint(study, self.config, self.seed)
        self._done: dict[str, dict] = {}
        self._settings = settings
        if resume and self._progress_file.is_file():
            saved = json.loads(self._progress_file.read_text())
            changed = changes(saved.get("fingerprint"), self._fingerprint)
            if changed:
                raise ValueError(
                    f"{self.outdir} holds a different run ({'; '.join(changed)}): "
                    "run without --resume or choose another output directory"
                )
            self._done = saved["tasks"]
        elif not resume:
            self._progress_file.unlink(missing_ok=True)
            for stale in self.checkpoint_dir.glob("*.pkl"):
                stale.unlink()
        self.info: dict = {"tasks": {}}
        for name, record in self._done.items():
            self.info["tasks"][name] = record
        # earlier sessions of a resumed run (each with its start, wall time and outcome)
        self._sessions: list[dict] = []
        meta = self.outdir / "meta.json"
        if resume and meta.is_file():
            try:
                earlier = json.loads(meta.read_text())
            except (OSError, ValueError):
                earlier = {}
            if earlier.get("fingerprint") == self._fingerprint:
                self._sessions = list(earlier.get("sessions", []))
        self._started = time.strftime("%Y-%m-%dT%H:%M:%S%z")

    @property
    def settings(self):
        """The config checked against the study's schema, as the caller passed it (the
        workflow does not know the studies: the command line parses the config once)."""
        if self._settings is None:
            raise RuntimeError(
                f"this RunContext of study {self.study!r} was made without settings: pass "
                "settings=parse(<the study module's Config>, config)"
            )
        return self._settings

    # -------------------------------------------------------------- seeds and tasks
    def seed_for(self, *key: int | str) -> np.random.SeedSequence:
        """A SeedSequence derived deterministically from the study seed and ``key``.

        The whole key is hashed (SHA-256) into the spawn key, so distinct keys give
        independent streams and the same key always gives the same one.
        """
        digest = hashlib.sha256(repr(tuple(str(k) for k in key)).encode()).digest()
        words = tuple(int.from_bytes(digest[i : i + 4], "little") for i in range(0, 16, 4))
        return np.random.SeedSequence(self.seed, spawn_key=words)

    def plan(self, tasks) -> None:
        """Declare every task the run will compute (``kinetic status`` shows how many are
        left); call it during setup."""
        self.planned = [str(task) for task in tasks]

    def done(self, task: str) -> bool:
        """True when ``task`` completed in an earlier run that is being resumed."""
        return task in self._done

    def finish(self, task: str, **record) -> None:
        """Mark ``task`` complete (atomically), with what it wants in the metadata."""
        self.begin()
        record = jsonable(record)
        self._done[task] = record
        self.info["tasks"][task] = record
        state = {"fingerprint": self._fingerprint, "tasks": self._done, "planned": self.planned}
        atomic_write_text(self._progress_file, json.dumps(state, indent=1))
        checkpoint = self.checkpoint_path(task)
        checkpoint.unlink(missing_ok=True)

    def task(
        self, name: str, compute: Callable[[], tuple[Mapping[str, pd.DataFrame], Mapping]]
    ) -> dict[str, pd.DataFrame]:
        """A resumable task: CSV files computed once, then read back.

        ``compute()`` returns ``({file: frame}, record)``: the task's CSV files (paths under
        the output directory) and what ``meta.json`` keeps of it.  The first time the files
        are written atomically and the task is recorded done (its record lists the files);
        a resumed run skips ``compute``.  Either way the frames come back as read from the
        files, so a fresh and a resumed run go on from the same numbers.
        """
        self.begin()
        if self.done(name):
            self.say(f"{name}: done in an earlier session, read back")
        else:
            self.say(f"{name}: started")
            start = time.perf_counter()
            with self._in_task(name):
                frames, record = compute()
                for file, frame in frames.items():
                    self.write_csv(file, frame)
                self.finish(name, **record, files=list(frames))
            self.say(f"{name}: finished in {_progress.duration(time.perf_counter() - start)}")
        return {file: self.read_csv(file) for file in self._done[name]["files"]}

    # -------------------------------------------------------------- phases
    def begin(self) -> None:
        """Start the computation (called by the first task; a study whose computation does
        not start with a task calls it once its inputs are checked).  Runs the callbacks of
        :meth:`on_begin` once."""
        if self.computing:
            return
        self.computing = True
        for callback in self._on_begin:
            callback()

    def on_begin(self, callback: Callable[[], None]) -> None:
        """Call ``callback()`` when the computation starts."""
        self._on_begin.append(callback)

    @contextlib.contextmanager
    def _in_task(self, name: str):
        """``name`` is the current task: in failure records and progress labels."""
        outer = self.current_task
        self.current_task = name
        try:
            with _progress.task_label(f"{self.study}: {name}"):
                with _progress.reporting(self.progress_interval):
                    yield
        except BaseException:
            self.stopped_in = self.stopped_in or name
            raise
        finally:
            self.current_task = outer

    def say(self, message: str) -> None:
        """With progress on: a timestamped line ``<study>: <message>`` on standard error."""
        if self.progress:
            _progress.log(f"{self.study}: {message}")

    @property
    def checkpoint_dir(self) -> Path:
        return self.outdir / "checkpoints"

    def checkpoint_path(self, task: str) -> Path:
        """The checkpoint file of ``task``, in the run's ``checkpoints/`` folder."""
        safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in task)
        return self.checkpoint_dir / f"{safe}.pkl"

    def kmc(self, task: str, model, initial=None, times=None, **kwargs):
        """:func:`kinetic.simulate_kmc` for ``task``: seeded from the task name, checkpointed
        to :meth:`checkpoint_path`, with the run's workers and progress setting.

        The ensemble (per-replica densities, tracers, bond factors) is written to
        :meth:`dataset_path` (``ensembles/<task>.nc``, :func:`kinetic.save`) as soon as it
        returns, and so is what a stopped run computed (the ``result`` of
        :class:`kinetic.Cancelled` / :class:`kinetic.Interrupted`, NaN rows after the last
        time reached) before the exception goes on."""
        from .._ensemble import Cancelled, Interrupted
        from ..kmc import simulate_kmc

        self.begin()
        kwargs.setdefault("seed", self.seed_for(task))
        with self._in_task(task):
            try:
                run = simulate_kmc(
                    model, initial, times, workers=self.workers, progress=self.progress,
                    checkpoint=self.checkpoint_path(task),
                    checkpoint_interval=self.checkpoint_interval, **kwargs,
                )  # fmt: skip
            except (Cancelled, Interrupted) as stopped:
                if stopped.result is not None:
                    try:
                        self.write_dataset(self.dataset_path(task), stopped.result)
                    except Exception as exc:  # the stop goes on; say what was not kept
                        warnings.warn(
                            f"{task}: the stopped ensemble was not written to "
                            f"{self.dataset_path(task)}: {exc}", RuntimeWarning, stacklevel=2,
                        )  # fmt: skip
                raise
            self.write_dataset(self.dataset_path(task), run)
            return run

    # -------------------------------------------------------------- outputs
    def write_csv(self, name: str, frame: pd.DataFrame) -> Path:
        """Write ``frame`` to ``outdir/name`` atomically."""
        self.begin()
        return atomic_write_text(self.outdir / name, frame.to_csv(index=False))

    def read_csv(self, name: str) -> pd.DataFrame:
        return pd.read_csv(self.outdir / name)

    def dataset_path(self, task: str) -> str:
        """Where :meth:`kmc` writes the ensemble of ``task``: ``ensembles/<task>.nc``
        (relative to the output directory)."""
        return f"ensembles/{self.checkpoint_path(task).stem}.nc"

    def write_dataset(self, name: str, result) -> Path:
        """Write ``result`` (a :class:`kinetic.Trajectory`, ...) to ``outdir/name`` as netCDF
        (:func:`kinetic.save`, atomic); :func:`kinetic.open_run` reads it back."""
        from ..storage import save

        return save(result, self.outdir / name)

    def write_meta(self, **extra) -> Path:
        """Write ``meta.json``: config, seed, versions, machine, command line, git commit, the
        sessions of the run (each start, wall time, host, process id and outcome: running,
        complete, interrupted or failed, a failure with its ``error``; a resumed run lists
        every earlier session), the cumulative wall time and the task records.  ``extra``
        adds keys: ``complete`` (bool), ``outcome`` and ``error`` (a failure: ``type``,
        ``message`` and the ``task`` it happened in)."""
        wall = time.perf_counter() - self._start
        outcome = "complete" if extra.get("complete") else extra.get("outcome", "interrupted")
        session = {
            "started": self._started, "wall_time": wall, "outcome": outcome,
            "host": platform.node(), "pid": os.getpid(),
            "ended": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        }  # fmt: skip
        if extra.get("error") is not None:
            session["error"] = extra["error"]
        sessions = [*self._sessions, session]
        meta = {
            "study": self.study,
            "fingerprint": self._fingerprint,
            "config": self.config,
            "seed": self.seed,
            "smoke": self.smoke,
            "workers": self.workers,
            "kinetic_version": __version__,
            "git_commit": git_commit(),
            "python": platform.python_version(),
            "numpy": np.__version__,
            "wall_time": sum(float(x.get("wall_time", 0.0)) for x in sessions),
            "resumed": len(sessions) > 1,
            "sessions": sessions,
            "planned": self.planned,
            **environment(),
            **self.info,
            **extra,
        }
        return atomic_write_text(self.outdir / "meta.json", json.dumps(jsonable(meta), indent=1))
