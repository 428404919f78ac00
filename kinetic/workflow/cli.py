"""The ``kinetic`` command line: run built-in studies or TOML configs, list them, plot results.

    kinetic run STUDY_OR_CONFIG [-o OUTDIR] [--smoke] [--resume] [--workers N] [--seed S]
                [--scheduler ADDRESS]
    kinetic list
    kinetic plot OUTDIR

Errors print one line naming the problem and exit with status 2; an interrupted run (Ctrl-C,
SIGTERM) saves its checkpoints, says how to resume and exits with status 130.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import sys
import time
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
        description="Run a study; writes CSV files, meta.json and figures.",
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
        help="continue an interrupted run in OUTDIR, skipping finished tasks",
    )
    run.add_argument(
        "--progress",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="progress bars (default: on when stderr is a terminal)",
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
        help="replace the results of another run in OUTDIR (they are removed first)",
    )
    run.add_argument("--no-plot", action="store_true", help="skip drawing the figures")

    sub.add_parser(
        "list",
        help="list the built-in studies",
        description="List the built-in studies, one line each.",
    )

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
    from kinetic.workflow.sweep import SweepError

    try:
        if args.command == "list":
            return _list()
        if args.command == "plot":
            return _plot(args.outdir)
        return _run(args)
    except KeyboardInterrupt as exc:
        print(f"kinetic: {exc or 'interrupted'}; rerun with --resume to continue", file=sys.stderr)
        return 130
    except (ValueError, OSError, KeyError, SweepError) as exc:
        message = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        print(f"kinetic: error: {message}", file=sys.stderr)
        return 2


def _list() -> int:
    from kinetic import experiments

    width = max(len(name) for name in experiments.STUDIES)
    for name in experiments.STUDIES:
        print(f"{name:<{width}}  {experiments.study_module(name).DESCRIPTION}")
    return 0


def _resolve(study_or_config: str) -> tuple[str, Path]:
    from kinetic import experiments

    path = Path(study_or_config)
    if path.suffix == ".toml" or path.is_file():
        return "", path
    return study_or_config, experiments.config_path(study_or_config)


def _run(args) -> int:
    from kinetic import experiments
    from kinetic.workflow.config import load_config
    from kinetic.workflow.runs import RunContext, run_fingerprint

    name, path = _resolve(args.study)
    config = load_config(path, smoke=args.smoke)
    name = name or config.get("study", "")
    if not name:
        raise ValueError(f'{path}: the config must name its study, e.g. study = "compaction"')
    module = experiments.study_module(name)
    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers must be an integer >= 1, got {args.workers}")
    if args.checkpoint_interval <= 0:
        raise ValueError("--checkpoint-interval must be > 0 seconds")
    if "sweep" in config and name != "sweep":
        raise ValueError(f'{path}: [sweep] is read by the sweep study only (study = "sweep")')
    if args.scheduler and "sweep" not in config:
        raise ValueError(
            f"--scheduler sends a sweep's tasks to a cluster, but {path} declares no [sweep]"
        )
    outdir = args.outdir or Path("out") / name
    seed = args.seed if args.seed is not None else int(config.get("seed", 0))
    progress = sys.stderr.isatty() if args.progress is None else args.progress
    if args.resume and args.overwrite:
        raise ValueError("--resume continues the run in OUTDIR, --overwrite replaces it: not both")
    created = _prepare_outdir(outdir, name, run_fingerprint(name, config, seed), args)
    ctx = RunContext(
        name, config, outdir, seed=seed, smoke=args.smoke, resume=args.resume,
        progress=progress, workers=args.workers, scheduler=args.scheduler,
        checkpoint_interval=args.checkpoint_interval,
    )  # fmt: skip
    previous = signal.signal(signal.SIGTERM, _terminate)
    start = time.perf_counter()
    try:
        module.run(ctx)
    except (ValueError, KeyError) as exc:
        if created and not ctx.info["tasks"] and not any(ctx.checkpoint_dir.glob("*.pkl")):
            shutil.rmtree(outdir, ignore_errors=True)  # invalid input: leave nothing behind
        else:
            ctx.write_meta(complete=False, outcome="failed", error=str(exc))
        raise
    except KeyboardInterrupt:
        ctx.write_meta(complete=False, outcome="interrupted")
        raise
    except BaseException as exc:
        ctx.write_meta(complete=False, outcome="failed", error=str(exc) or type(exc).__name__)
        raise
    finally:
        signal.signal(signal.SIGTERM, previous)
    ctx.write_meta(complete=True)
    print(f"kinetic: {name} finished in {time.perf_counter() - start:.1f} s; results in {outdir}")
    if not args.no_plot:
        for figure in _draw(name, outdir):
            print(f"kinetic: wrote {figure}")
    return 0


def _prepare_outdir(outdir: Path, study: str, fingerprint: str, args) -> bool:
    """Refuse to mix runs in one folder; returns True when the folder is new.

    A folder holding another run (another study, config or seed) is refused unless
    ``--overwrite`` (its contents are then moved aside and deleted before the run starts, so
    a crash leaves the old run or the new one, never a mix); the same run may be continued
    with ``--resume`` or run again.  A non-empty folder that holds no run is never touched.
    """
    if not outdir.exists():
        return True
    if not outdir.is_dir():
        raise ValueError(f"-o {outdir}: exists and is not a directory")
    if not any(outdir.iterdir()):
        return False
    meta, progress = outdir / "meta.json", outdir / "progress.json"
    if not (meta.is_file() or progress.is_file()):
        raise ValueError(
            f"-o {outdir}: the folder is not empty and holds no kinetic run; choose another"
        )
    there = _describe_run(meta, progress)
    if there["fingerprint"] == fingerprint or args.resume:
        return False  # the same run again, or --resume (which checks the run itself)
    if not args.overwrite:
        raise ValueError(
            f"-o {outdir} holds {there['what']}; choose another folder, or pass --overwrite "
            "to replace it"
        )
    trash = outdir.with_name(f".{outdir.name}.replaced-{os.getpid()}")
    os.replace(outdir, trash)
    shutil.rmtree(trash, ignore_errors=True)
    return True


def _describe_run(meta: Path, progress: Path) -> dict:
    """The fingerprint of the run in a folder and a few words on what it is."""
    from kinetic.workflow.runs import run_fingerprint

    info: dict = {}
    if meta.is_file():
        try:
            info = json.loads(meta.read_text())
        except (OSError, ValueError):
            info = {}
    fingerprint = info.get("fingerprint")
    if fingerprint is None and {"study", "config", "seed"} <= set(info):
        fingerprint = run_fingerprint(info["study"], info["config"], info["seed"])
    if fingerprint is None and progress.is_file():
        try:
            fingerprint = json.loads(progress.read_text()).get("fingerprint")
        except (OSError, ValueError):
            fingerprint = None
    study = info.get("study", "unknown")
    state = "a finished" if info.get("complete") else "an unfinished"
    smoke = " smoke" if info.get("smoke") else ""
    seed = f", seed {info['seed']}" if "seed" in info else ""
    return {"fingerprint": fingerprint, "what": f"{state}{smoke} '{study}' run{seed}"}


def _terminate(signum, frame):
    raise KeyboardInterrupt("terminated by SIGTERM")


def _draw(name: str, outdir: Path) -> list[Path]:
    import importlib

    import matplotlib

    matplotlib.use("Agg")
    module = importlib.import_module(f"kinetic.analysis.{name}")
    return module.plot(outdir)


def _plot(outdir: Path) -> int:
    meta = outdir / "meta.json"
    if not meta.is_file():
        raise ValueError(f"{outdir} holds no finished run (no meta.json)")
    info = json.loads(meta.read_text())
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
