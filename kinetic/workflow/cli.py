"""The ``kinetic`` command line: run built-in studies or TOML configs, list them, plot results.

    kinetic run STUDY_OR_CONFIG [-o OUTDIR] [--smoke] [--resume] [--workers N] [--seed S]
                [--scheduler ADDRESS] [--check] [--overwrite]
    kinetic list
    kinetic show STUDY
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
        if args.command == "show":
            return _show(args.study)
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
        raise ValueError(
            f"{path}: unknown study {name!r}; built-in studies: {', '.join(experiments.STUDIES)}"
        )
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
