"""The ``kinetic`` command line: run built-in studies or TOML configs, list them, plot results.

Usage::

    kinetic run STUDY_OR_CONFIG [-o OUTDIR] [--smoke] [--resume | --overwrite] [--workers N]
                [--seed S] [--scheduler ADDRESS] [--check] [--progress-interval SECONDS]
    kinetic status OUTDIR
    kinetic list
    kinetic show STUDY
    kinetic plot OUTDIR

Bad input (command line, config, paths, a :class:`kinetic.workflow.runs.StudyInputError`)
prints one line naming the problem and exits with status 2.  A fault inside a study's
computation shows its traceback, keeps what was computed, is recorded in ``meta.json`` and
exits with status 1.  An interrupted run (Ctrl-C, SIGTERM) saves its checkpoints, says how to
resume and exits with status 130.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import shutil
import signal
import sys
import time
import traceback
from pathlib import Path

__all__ = ["main"]


class _Parser(argparse.ArgumentParser):
    """Usage errors in one line, naming the option (``kinetic run --help`` shows the usage)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def _integer_at_least(minimum: int):
    """An argparse type: an integer >= minimum (argparse names the option in its error)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected an integer >= {minimum}, got {text!r}"
            ) from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"expected an integer >= {minimum}, got {value}")
        return value

    return parse


def _positive_seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds > 0, got {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"expected finite seconds > 0, got {text}")
    return value


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="kinetic",
        description="Granular compaction and segregation in the N-planes model "
        "(Caglioti & Loreto): KMC, master equation and continuum PDE.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    run = sub.add_parser(
        "run",
        help="run a built-in study or a TOML config",
        description="Run a study; writes CSV files, meta.json and figures. OUTDIR holding an "
        "unfinished run of the same config: refused without --resume (continue it) or "
        "--overwrite (start afresh). A finished run of the same config is not redone (a line "
        "says so; --overwrite runs it again). Another run in OUTDIR: refused unless --overwrite.",
    )
    run.add_argument(
        "study",
        metavar="STUDY_OR_CONFIG",
        help="a built-in study name (see 'kinetic list') or a path to a TOML file",
    )
    run.add_argument(
        "-o", "--outdir", type=Path, default=None, help="output directory (default: out/STUDY)"
    )
    run.add_argument(
        "--smoke", action="store_true", help="the study's small smoke size (well under a minute)"
    )
    run.add_argument(
        "--resume",
        action="store_true",
        help="continue the interrupted run of the same config in OUTDIR, skipping finished "
        "tasks (a finished run: nothing to do)",
    )
    run.add_argument(
        "--progress",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="report progress on stderr: bars labelled with the task in a terminal, otherwise "
        "(a log) timestamped lines: each task's start and end and a status line every "
        "--progress-interval seconds (default: on)",
    )
    run.add_argument(
        "--progress-interval",
        type=_positive_seconds,
        default=60.0,
        metavar="SECONDS",
        help="seconds between status lines in a log (default 60)",
    )
    run.add_argument(
        "--workers",
        type=_integer_at_least(1),
        default=None,
        help="worker threads for KMC ensembles (default: all cores)",
    )
    run.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="run a sweep's tasks on the Dask cluster at ADDRESS (tcp://host:8786, or a "
        "scheduler JSON file); default: $KINETIC_SCHEDULER, else local threads",
    )
    run.add_argument(
        "--seed",
        type=_integer_at_least(0),
        default=None,
        help="root seed, an integer >= 0 (default: the config's seed, else 0)",
    )
    run.add_argument(
        "--checkpoint-interval",
        type=_positive_seconds,
        default=300.0,
        metavar="SECONDS",
        help="wall-clock seconds between KMC checkpoints (default 300)",
    )
    run.add_argument(
        "--overwrite",
        action="store_true",
        help="discard the run in OUTDIR (another run, or an unfinished or finished run of this "
        "config) and start afresh; its files are removed once the new run's computation starts",
    )
    run.add_argument("--no-plot", action="store_true", help="skip drawing the figures")
    run.add_argument(
        "--check",
        action="store_true",
        help="check the config (with --smoke: its smoke size too) and exit without running",
    )

    sub.add_parser(
        "list",
        help="list the built-in studies",
        description="List the built-in studies, one line each.",
    )

    show = sub.add_parser(
        "show",
        help="print a study's full default config, every key commented",
        description="Print the full config of a built-in study as TOML, every key documented "
        "(a starting point: 'kinetic show compaction > my.toml').",
    )
    show.add_argument("study", metavar="STUDY", help="a built-in study name (see 'kinetic list')")

    status = sub.add_parser(
        "status",
        help="where a run stands, from its files (finished or not, any shell or machine)",
        description="Print a run's study, config fingerprint, sessions, tasks done and whether "
        "it finished, failed, was interrupted or is running, from the files in OUTDIR.",
    )
    status.add_argument("outdir", type=Path, metavar="OUTDIR")

    plot = sub.add_parser(
        "plot",
        help="draw the figures of a finished run",
        description="Draw figures (PNG and PDF) from the CSVs in OUTDIR.",
    )
    plot.add_argument("outdir", type=Path, metavar="OUTDIR")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``kinetic`` console script; returns the exit status."""
    args = _parser().parse_args(argv)
    try:
        if args.command == "list":
            return _list()
        if args.command == "plot":
            return _plot(args.outdir)
        if args.command == "show":
            return _show(args.study)
        if args.command == "status":
            return _status(args.outdir)
        return _run(args)
    except KeyboardInterrupt as exc:
        print(f"kinetic: {exc or 'interrupted'}; rerun with --resume to continue", file=sys.stderr)
        return 130
    except _user_errors() as exc:
        message = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        print(f"kinetic: error: {message}", file=sys.stderr)
        return 2


def _list() -> int:
    from kinetic import experiments

    width = max(len(name) for name in experiments.STUDIES)
    for name in experiments.STUDIES:
        print(f"{name:<{width}}  {experiments.study_module(name).DESCRIPTION}")
    return 0


def _show(name: str) -> int:
    """Print study ``name``'s built-in config in full, every key documented."""
    from kinetic import experiments
    from kinetic.workflow.config import read_toml
    from kinetic.workflow.schema import render

    module = experiments.study_module(name)
    path = experiments.config_path(name)
    settings = _settings(name, path, False)
    header = (
        f"{name}: {module.DESCRIPTION}\n"
        f"The built-in config with every key shown (unset keys take the default they document).\n"
        f"Run it with: kinetic run FILE.toml"
    )
    text = render(settings, header=header)
    smoke = read_toml(path).get("smoke", {})
    if smoke:
        text += "\n\n# --smoke merges these overrides (same keys as above)\n"
        text += _render_overrides(smoke, "smoke")
    print(text)
    return 0


def _render_overrides(table: dict, where: str) -> str:
    from kinetic.workflow.schema import toml_key, toml_value

    keys = [f"{toml_key(k)} = {toml_value(v)}" for k, v in table.items() if not isinstance(v, dict)]
    parts = [f"[{where}]\n" + "\n".join(keys)] if keys else []
    for key, value in table.items():
        if isinstance(value, dict):
            parts.append(_render_overrides(value, f"{where}.{key}"))
    return "\n\n".join(parts)


def _resolve(study_or_config: str) -> tuple[str, Path]:
    """(study name, config path) of a built-in study name or a TOML file naming its study."""
    from kinetic import experiments
    from kinetic.workflow.config import load_config

    path = Path(study_or_config)
    if not (path.suffix == ".toml" or path.is_file()):
        return study_or_config, experiments.config_path(study_or_config)
    name = load_config(path).get("study", "")
    if not isinstance(name, str) or not name:
        raise ValueError(f'{path}: the config must name its study, e.g. study = "compaction"')
    if name not in experiments.STUDIES:
        raise ValueError(f"{path}: {experiments.unknown_study(name)}")
    return name, path


def _settings(name: str, path: Path, smoke: bool):
    """The config of study ``name`` at ``path``, checked against the study's schema."""
    from kinetic import experiments
    from kinetic.workflow.config import load_settings

    settings = load_settings(path, experiments.study_module(name).Config, smoke=smoke)
    if settings.study not in ("", name):
        raise ValueError(f"{path}: study = {settings.study!r}, but it is run as {name!r}")
    return settings


def _run(args) -> int:
    from kinetic import experiments
    from kinetic.workflow.runs import RunContext, run_fingerprint
    from kinetic.workflow.schema import to_dict

    name, path = _resolve(args.study)
    module = experiments.study_module(name)
    if args.check:
        _settings(name, path, False)
        if args.smoke:
            _settings(name, path, True)
        size = "full and smoke sizes" if args.smoke else "full size"
        print(f"kinetic: {path} is a valid '{name}' config ({size}); nothing was run")
        return 0
    settings = _settings(name, path, args.smoke)
    config = to_dict(settings)
    if args.scheduler and name != "sweep":
        raise ValueError(f"--scheduler sends a sweep's tasks to a cluster; '{name}' is no sweep")
    outdir = args.outdir or Path("out") / name
    seed = args.seed if args.seed is not None else settings.seed
    if args.resume and args.overwrite:
        raise ValueError("--resume continues the run in OUTDIR, --overwrite replaces it: not both")
    try:
        folder = _prepare_outdir(outdir, name, run_fingerprint(name, config, seed), args)
    except _NothingToDo as done:
        print(f"kinetic: {done}")
        return 0
    ctx = RunContext(
        name, config, outdir, seed=seed, smoke=args.smoke, resume=folder.resume,
        progress=args.progress, workers=args.workers, scheduler=args.scheduler,
        checkpoint_interval=args.checkpoint_interval, progress_interval=args.progress_interval,
        settings=settings,
    )  # fmt: skip
    ctx.on_begin(folder.discard_old)
    ctx.on_begin(lambda: ctx.write_meta(complete=False, outcome="running"))
    ctx.on_begin(lambda: ctx.say(f"started in {outdir} (seed {seed})"))
    previous = signal.signal(signal.SIGTERM, _terminate)
    start = time.perf_counter()
    try:
        module.run(ctx)
    except BaseException as exc:
        return _stopped(ctx, folder, exc)
    finally:
        signal.signal(signal.SIGTERM, previous)
    ctx.write_meta(complete=True)
    print(f"kinetic: {name} finished in {time.perf_counter() - start:.1f} s; results in {outdir}")
    if not args.no_plot:
        for figure in _draw(name, outdir):
            print(f"kinetic: wrote {figure}")
    return 0


def _user_errors() -> tuple[type[BaseException], ...]:
    """Exceptions that are bad input (one line, status 2) before the computation starts."""
    from kinetic.workflow.sweep import SweepError

    return ValueError, KeyError, OSError, SweepError


def _stopped(ctx, folder: _Folder, exc: BaseException) -> int:
    """What a run that raised ``exc`` leaves behind and says; re-raises bad input and
    interruptions (``main`` reports them), returns 1 for a fault of the computation."""
    from kinetic.workflow.runs import StudyInputError
    from kinetic.workflow.sweep import SweepError

    if not ctx.computing:  # setup: nothing computed, the folder as it was
        folder.restore()
        if isinstance(exc, (KeyboardInterrupt, *_user_errors())):
            raise exc
    task = ctx.stopped_in
    if isinstance(exc, KeyboardInterrupt):
        if ctx.computing:
            ctx.write_meta(complete=False, outcome="interrupted", interrupted_in=task)
        raise exc
    error = {"type": type(exc).__name__, "message": str(exc), "task": task}
    if ctx.computing:
        ctx.write_meta(complete=False, outcome="failed", error=error)
    if isinstance(exc, StudyInputError | SweepError):
        raise exc
    traceback.print_exception(exc)
    where = f" in task {task}" if task else ""
    kept = f"; what it computed is kept in {ctx.outdir}, the failure recorded in meta.json"
    kept = kept if ctx.computing else ""
    print(f"kinetic: the run failed{where}: {type(exc).__name__}{kept}", file=sys.stderr)
    return 1


class _NothingToDo(Exception):
    """OUTDIR already holds the finished run asked for (the message says so)."""


class _Folder:
    """The output folder's state before a run: whether the run is new there, resumed, or
    replaces one (moved aside until the computation starts, then deleted)."""

    def __init__(self, outdir: Path, *, created: bool, resume: bool, trash: Path | None = None):
        self.outdir, self.created, self.resume, self.trash = outdir, created, resume, trash

    def discard_old(self) -> None:
        """The computation starts: the replaced run goes for good."""
        if self.trash is not None:
            shutil.rmtree(self.trash, ignore_errors=True)
            self.trash = None

    def restore(self) -> None:
        """The run stopped before computing: leave the folder as it was found."""
        if self.trash is not None:
            shutil.rmtree(self.outdir, ignore_errors=True)
            os.replace(self.trash, self.outdir)
            self.trash = None
        elif self.created:
            shutil.rmtree(self.outdir, ignore_errors=True)


def _prepare_outdir(outdir: Path, study: str, fingerprint: str, args) -> _Folder:
    """Refuse to mix runs in one folder, or to redo or drop a run without being asked.

    A new or empty folder takes the run.  A folder holding another run (another study, config
    or seed), or an unfinished run of this config without ``--resume``, is refused unless
    ``--overwrite`` (the old contents are then moved aside, and deleted when the new run's
    computation starts: a run that stops before computing puts them back).  A finished run of
    this config is not redone (:class:`_NothingToDo`, with or without ``--resume``) unless
    ``--overwrite``.  A non-empty folder that holds no run is never touched.
    """
    if not outdir.exists():
        return _Folder(outdir, created=True, resume=False)
    if not outdir.is_dir():
        raise ValueError(f"-o {outdir}: exists and is not a directory")
    if not any(outdir.iterdir()):
        return _Folder(outdir, created=False, resume=False)
    record = _run_record(outdir)
    if record is None:  # never touched, even with --overwrite
        raise ValueError(
            f"-o {outdir}: the folder is not empty and holds no kinetic run "
            f"({_no_record(outdir)}); choose another"
        )
    there = _describe_run(record)
    running = _running_elsewhere(there["info"])
    if running:
        raise ValueError(f"-o {outdir}: {running}; wait for it, or stop it first")
    if args.overwrite:
        trash = outdir.with_name(f".{outdir.name}.replaced-{os.getpid()}")
        os.replace(outdir, trash)
        outdir.mkdir()
        return _Folder(outdir, created=False, resume=False, trash=trash)
    if there["fingerprint"] != fingerprint:
        again = "--resume continues only the same run: " if args.resume else ""
        raise ValueError(
            f"-o {outdir} holds {there['what']}, a different run (study, config or seed); "
            f"{again}choose another folder, or pass --overwrite to replace it"
        )
    if there["info"].get("complete"):
        raise _NothingToDo(
            f"{outdir} already holds this finished '{study}' run ({_how_far(outdir)}); "
            "nothing to do (--overwrite runs it again)"
        )
    if not args.resume:
        raise ValueError(
            f"-o {outdir} holds an unfinished run of this config ({_how_far(outdir)}); "
            "continue it with --resume, or start afresh with --overwrite"
        )
    return _Folder(outdir, created=False, resume=True)


def _describe_run(record: tuple[dict, dict]) -> dict:
    """The fingerprint of the run of ``record`` (:func:`_run_record`), its meta.json and a few
    words on what it is."""
    from kinetic.workflow.runs import run_fingerprint

    info, saved = record
    fingerprint = info.get("fingerprint")
    if fingerprint is None and {"study", "config", "seed"} <= set(info):
        fingerprint = run_fingerprint(info["study"], info["config"], info["seed"])
    if fingerprint is None:
        fingerprint = saved.get("fingerprint")
    study = info.get("study", "unknown")
    state = "a finished" if info.get("complete") else "an unfinished"
    smoke = " smoke" if info.get("smoke") else ""
    seed = f", seed {info['seed']}" if "seed" in info else ""
    return {
        "fingerprint": fingerprint, "info": info,
        "what": f"{state}{smoke} '{study}' run{seed}",
    }  # fmt: skip


def _read_json(path: Path) -> dict:
    """The JSON object in ``path``; {} for a missing or unreadable file, or other JSON."""
    try:
        data = json.loads(path.read_text()) if path.is_file() else {}
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def _run_record(outdir: Path) -> tuple[dict, dict] | None:
    """(meta.json, progress.json) of the kinetic run in ``outdir``, {} for a file that is
    missing or no kinetic record; None when neither is one.  A kinetic record is a JSON
    object with the run's ``fingerprint`` (meta.json: its ``study`` and its ``fingerprint``, or
    an older kinetic's ``config`` and ``seed``), so a folder holding
    another program's meta.json is never taken for a run (nor replaced by --overwrite)."""
    info = _read_json(outdir / "meta.json")
    saved = _read_json(outdir / "progress.json")
    kinetic = "study" in info and ("fingerprint" in info or {"config", "seed"} <= set(info))
    info = info if kinetic else {}
    saved = saved if "fingerprint" in saved else {}
    return (info, saved) if info or saved else None


def _no_record(outdir: Path) -> str:
    """Why ``outdir`` holds no kinetic run, in a few words."""
    if not outdir.exists():
        return "no such folder"
    if not outdir.is_dir():
        return "not a folder"
    there = [name for name in ("meta.json", "progress.json") if (outdir / name).is_file()]
    if not there:
        return "no meta.json or progress.json"
    return f"its {' and '.join(there)} {'is' if len(there) == 1 else 'are'} not kinetic's"


def _running_elsewhere(info: dict) -> str | None:
    """Why the folder is busy, when meta.json's last session is still running in a live
    process of this machine (other than this one); else None."""
    sessions = info.get("sessions") or []
    last = sessions[-1] if sessions else {}
    if last.get("outcome") != "running" or last.get("host") != platform.node():
        return None
    pid = last.get("pid")
    if not isinstance(pid, int) or pid == os.getpid() or not _alive(pid):
        return None
    return f"a kinetic process (pid {pid}) is running this run now, since {last.get('started')}"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _session_state(info: dict) -> str:
    """How the last session of a run ended, in words."""
    sessions = info.get("sessions") or []
    if info.get("complete"):
        last = sessions[-1] if sessions else {}
        return f"finished {last.get('ended', '')}".strip()
    if not sessions:
        return "unfinished"
    last = sessions[-1]
    outcome, ended = last.get("outcome"), last.get("ended") or last.get("started")
    if outcome == "running":
        if last.get("host") == platform.node() and _alive_pid(last.get("pid")):
            return f"running now (pid {last.get('pid')}, started {last.get('started')})"
        where = f" on {last.get('host')}" if last.get("host") != platform.node() else ""
        return (
            f"running{where} (pid {last.get('pid')}) or stopped without a word (killed?), "
            f"last written {ended}"
        )
    if outcome == "failed":
        error = last.get("error") or info.get("error") or {}
        task = f" in task {error['task']}" if error.get("task") else ""
        message = (str(error.get("message") or "").strip().splitlines() or [""])[0][:200]
        return f"failed{task} at {ended}: {error.get('type')}: {message}"
    task = last.get("interrupted_in") or info.get("interrupted_in")
    return f"interrupted{f' in task {task}' if task else ''} at {ended}"


def _alive_pid(pid) -> bool:
    return isinstance(pid, int) and (pid == os.getpid() or _alive(pid))


def _how_far(outdir: Path) -> str:
    """How far the run in ``outdir`` got ("2 of 5 tasks done, interrupted in task kmc_L400
    at <time>"), from its files."""
    info = _read_json(outdir / "meta.json")
    done, planned = _tasks(info, _read_json(outdir / "progress.json"))
    return f"{_count_done(done, planned)}, {_session_state(info)}"


def _tasks(info: dict, saved: dict) -> tuple[dict, list]:
    """(tasks done, tasks planned) of a run: progress.json's record, else meta.json's."""
    done = saved.get("tasks") or info.get("tasks") or {}
    return done, saved.get("planned") or info.get("planned") or []


def _count_done(done, planned) -> str:
    if planned:
        return f"{len(done)} of {len(planned)} tasks done"
    return f"{len(done)} task{'' if len(done) == 1 else 's'} done"


def _short_digest(fingerprint) -> str:
    """16 hex digits naming a run's fingerprint (a dict of parts, or an old run's string)."""
    if not fingerprint:
        return "unknown"
    if isinstance(fingerprint, str):
        return fingerprint[:16]
    text = json.dumps(fingerprint, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _status(outdir: Path) -> int:
    """Print where the run in ``outdir`` stands, from its files alone."""
    record = _run_record(outdir)
    if record is None:
        raise ValueError(f"{outdir} holds no kinetic run ({_no_record(outdir)})")
    info, saved = record
    fingerprint = _short_digest(info.get("fingerprint") or saved.get("fingerprint"))
    smoke = " (smoke size)" if info.get("smoke") else ""
    seed = f", seed {info['seed']}" if "seed" in info else ""
    print(
        f"{outdir}: '{info.get('study', 'unknown')}' run{smoke}{seed}, "
        f"config fingerprint {fingerprint}"
    )
    print(f"state: {_session_state(info)}")
    done, planned = _tasks(info, saved)
    names = ", ".join(list(done)[:8]) + (", ..." if len(done) > 8 else "")
    print(f"tasks: {_count_done(done, planned)}{': ' + names if names else ''}")
    pending = [t for t in planned if t not in done]
    if pending:
        shown = ", ".join(pending[:8]) + (", ..." if len(pending) > 8 else "")
        print(f"to do: {shown}")
    now = time.time()
    for checkpoint in sorted((outdir / "checkpoints").glob("*.pkl")):
        age = _progress_duration(now - checkpoint.stat().st_mtime)
        print(f"checkpoint: {checkpoint.stem} (saved {age} ago)")
    sessions = info.get("sessions") or []
    if sessions:
        outcomes = ", ".join(str(x.get("outcome")) for x in sessions)
        ended = [x for x in sessions if x.get("outcome") != "running"]
        wall = sum(float(x.get("wall_time", 0.0)) for x in ended)
        # a running session (or one killed without a word) records its wall time at its end
        uncounted = (
            "" if len(ended) == len(sessions) else " (a session marked running: not counted)"
        )
        print(
            f"sessions: {len(sessions)} ({outcomes}), {_progress_duration(wall)} of wall time"
            f"{uncounted}"
        )
    if not info.get("complete") and _running_elsewhere(info) is None:  # not while it runs
        print(f"continue with: {_resume_command(info, outdir)}")
    return 0


def _resume_command(info: dict, outdir: Path) -> str:
    """The command that continues the run: its own command line with --resume, when
    meta.json recorded a ``kinetic run``."""
    import shlex

    command = [str(word) for word in info.get("command") or []]
    if len(command) < 3 or command[1] != "run":
        return f"kinetic run <its config> -o {outdir} --resume"
    words = ["kinetic", *(w for w in command[1:] if w not in ("--overwrite", "--resume"))]
    return shlex.join([*words, "--resume"])


def _progress_duration(seconds: float) -> str:
    from kinetic._progress import duration

    return duration(seconds)


def _terminate(signum, frame):
    raise KeyboardInterrupt("terminated by SIGTERM")


def _draw(name: str, outdir: Path) -> list[Path]:
    import importlib

    import matplotlib

    matplotlib.use("Agg")
    module = importlib.import_module(f"kinetic.analysis.{name}")
    return module.plot(outdir)


def _plot(outdir: Path) -> int:
    record = _run_record(outdir)
    info = record[0] if record is not None else {}
    if not info:
        why = "its meta.json is missing or unreadable" if record else _no_record(outdir)
        raise ValueError(f"{outdir} holds no finished run ({why})")
    name = info["study"]
    if not info.get("complete", False):
        raise ValueError(
            f"{outdir} holds an unfinished '{name}' run; finish it with "
            f"'kinetic run ... -o {outdir} --resume', then plot"
        )
    try:
        figures = _draw(name, outdir)
    except FileNotFoundError as exc:
        missing = Path(exc.filename).name if exc.filename else "a file"
        raise ValueError(f"{outdir}: the '{name}' run is missing {missing}") from None
    for figure in figures:
        print(f"kinetic: wrote {figure}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
