"""Write ``docs/performance.md`` from the benchmarks: every figure on the page from one run.

Each section of the page runs one benchmark of this folder in its quick mode with
``--markdown`` (one process at a time, ``OPENBLAS_NUM_THREADS=1``), copies the markdown
tables it prints (lines starting with ``|``) and its notes (lines starting with ``# ``), and
puts above each table the exact command that printed it, with the load average before and
after it.  The benchmarks take the medians of their own repeats.  The page starts with the
machine (cores, CPU model, RAM, Python, NumPy, Numba), the date, the commit and the load
average before and after the whole run, and says that its figures are from that run.  The
prose around the tables is the template below; it explains what the figures mean and
quotes none of them.  The page is written atomically (a temporary file, then a rename).

    python benchmarks/make_performance.py                 # every section (~10-20 minutes)
    python benchmarks/make_performance.py --only kmc,yardstick
    python benchmarks/make_performance.py --list
    python benchmarks/make_performance.py --canned DIR    # the outputs DIR/<name>.txt instead
                                                          # of running (to test the assembly)
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import shlex
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
PAGE = ROOT / "docs" / "performance.md"


@dataclass(frozen=True)
class Section:
    """One section of the page: a benchmark's command and the prose around its tables."""

    name: str
    title: str
    args: tuple[str, ...]  # after ``python``; the script path relative to the checkout
    before: str  # prose above the tables: what is measured
    after: str = ""  # prose below them: how to read the figures (no figures)

    @property
    def command(self) -> str:
        return "python " + shlex.join(self.args)


SECTIONS = (
    Section(
        "master",
        'Master equation: the integrator `method="auto"` picks',
        ("benchmarks/bench_master.py", "--quick", "--markdown"),
        "Median wall seconds of `kinetic.solve_master` with each integrator: the long run "
        "(x = 0.1 from density 0.5 on the lowest 60 % of the planes to t = 1e12) and the short "
        "one (x = 0.5 to t = 10), default tolerances (rtol = 1e-8, atol = 1e-12); `max err` is "
        "the largest density difference from a tight-tolerance reference, `vs best` the time "
        "over the fastest method's in the same row group.  `--quick` runs two sizes per model "
        "and one run per method.",
        "The rule of `kinetic.master.auto_method` (`AUTO_RODAS4_PLANES`, `AUTO_USER_BDF_PLANES`)"
        " was set from the full table, `python benchmarks/bench_master.py` (up to K = 2000 "
        "planes, medians of 3 interleaved runs): rodas4 for the built-in functions up to the "
        "crossover with BDF (one species) or LSODA (two), BDF for user functions "
        "(`Model.general`) on short columns and Radau above, where BDF and LSODA also lose "
        "accuracy (the clipped user activity cannot drive a negative excursion back).  "
        "`--json FILE` writes every row and sample.",
    ),
    Section(
        "kmc",
        "KMC: events per second",
        ("benchmarks/bench_kmc.py", "--quick", "--markdown"),
        "Events per second of `simulate_kmc` (L = 1000 sites per plane, grains on the lowest "
        "60 % of the column at density 0.3 or 0.8, monodisperse and bidisperse): one worker; "
        "with grain tracking (`track cost` the fraction of speed it costs); two replicas on two "
        "workers against two on one (`speed-up`); a plain NumPy Gillespie loop of the same "
        'chain (`x numpy` the kernel\'s speed over it); and `algorithm="composition"` '
        "(composition-rejection, its runs alternating with the tree's; `c/tree` the ratio).  "
        "`--quick`: K = 100 and 1e4 planes, medians of 3 runs.",
        "Read the ratios, not the absolute rates, on a shared machine.  `c/tree` is why "
        "`simulate_kmc`'s docstring advises the sum tree up to K ~ 100 planes and "
        "composition-rejection for tall columns.  The note on kernel calls is the rate at "
        "which a run observed at more times than it has events is bounded: every observation "
        "time and protocol switch ends a kernel call.  The full table (K = 10 to 1e4) is "
        "`python benchmarks/bench_kmc.py`.",
    ),
    Section(
        "yardstick",
        "KMC: the tree kernel against a yardstick, and the cost of bond scaling",
        ("benchmarks/bench_yardstick.py", "--events", "1e6", "--repeats", "5", "--markdown"),
        "Events per second of one replica (K = 100, L = 1000, x = 0.5, density 0.3 on the "
        "lowest 60 %), four kernels on the same events, alternating, medians of the repeats by "
        "wall and by CPU time: `yardstick`, a minimal Numba kernel written from the chain's "
        "definition; `exact`, the package's kernel without acceleration; `scaled`, its "
        "bond-scaling specialisation with every bond scaled (the bookkeeping's worst case); "
        "`unscaled stage`, the same in a stage that scales no bond.  `/ exact` is the median "
        "of the per-repeat ratios.",
        "The note says whether the four ran the same events to the same final state for one "
        "seed (they should: it checks the package's chain against the yardstick).  The cost of "
        "whole accelerated runs, stage changes included, is part 4 of "
        "`python benchmarks/bench_reach.py` (`--parts 4`).",
    ),
    Section(
        "scaling_accuracy",
        "Bond scaling against the exact chain, and the cost of its error estimate",
        ("benchmarks/bench_scaling_accuracy.py", "--case", "x0.1", "--case", "x0.8", "--markdown"),
        "Two cases of the validation grid of bond scaling at its defaults (64 replicas of the "
        "exact and of the accelerated chain, independent seeds, 16 log-spaced times from t = 1 "
        "to 1e4): the worst two-sample \\|z\\| over the observables and times, the events "
        "the acceleration saves, the guard's trips, the wall seconds of both ensembles (one "
        'worker), and the scaling-error estimate (`stats["scaling_error*"]`): its largest '
        "value, how the measured difference d compares with it and its wall seconds, also as "
        "a fraction of the accelerated run's.",
        "The seeds are fixed, so the accuracy columns are the same on every machine and "
        "number of workers; only the seconds change.  The whole grid (21 cases, the table "
        "of the guide's long-runs section) is `python benchmarks/bench_scaling_accuracy.py "
        "--all`.",
    ),
    Section(
        "exact_law",
        "Exact stationary law",
        ("benchmarks/bench_exact_law.py", "--repeats", "3", "--markdown"),
        "Median wall seconds of `kinetic.stationary_law` on one core, K = 100 planes, "
        "L = 1000 sites, alpha = 1 (the kernel compiled or loaded from Numba's cache before the "
        "timings): the canonical law (exact, fixed grain count) and the grand-canonical one "
        "(one fugacity), alternating.",
        "At x = 0.5 every plane's law is narrow, at x = 1 broad, so the canonical law costs "
        "more there; the grand-canonical law costs a Newton iteration of K L per step.",
    ),
    Section(
        "linear_noise",
        "Linear noise",
        (
            "benchmarks/bench_linear_noise.py",
            "--sizes",
            "40",
            "200",
            "1000",
            "--old-max-k",
            "1000",
            "--old-frozen",
            "--markdown",
        ),
        "Wall seconds of `kinetic.linear_noise` at the compaction study's start (x = 0.1, "
        "density 0.5 on the lowest 60 % of the planes, outputs to t = 1e12, L = 1000) at "
        "three column heights, against the code of an earlier revision taking the same "
        "frozen-Jacobian step on every step (`--old-frozen`: at K = 1000 that revision's "
        "default took RK4 substeps of the ODEs themselves on most steps instead).",
        "`--old REV` times an earlier revision beside it and prints how far apart the answers "
        "are; `--conditioning` how much the answer moves when only the master equation's "
        "`rtol` changes.",
    ),
    Section(
        "linear_noise_rk4",
        "Linear noise against the earlier RK4 substeps",
        (
            "benchmarks/bench_linear_noise.py",
            "--sizes",
            "1000",
            "--old-max-k",
            "1000",
            "--t-end",
            "1e4",
            "--markdown",
        ),
        "The K = 1000 run of the section above to t = 1e4 against the earlier revision at its "
        "default, which took RK4 substeps of the ODEs themselves (not the frozen-Jacobian "
        "step) on most steps above 320 variables.",
        "The difference is the frozen-Jacobian scheme's own error, second order in the step, "
        "which the RK4 substeps did not make: the scheme the package now takes at every size.",
    ),
    Section(
        "linear_noise_accuracy",
        "Linear noise: the scheme's own error",
        ("benchmarks/bench_linear_noise.py", "--sizes", "40", "--accuracy", "1e5", "--markdown"),
        "The frozen-Jacobian scheme on the compaction study's start at K = 40 to t = 1e5, at "
        "`linear_noise`'s default grid (`steps_per_decade`, `max_change`) and three refined ones, "
        "against classical RK4 substeps of the ODEs themselves (J and the noise re-evaluated "
        "at every stage; too slow for a long run, and converged: the note gives how far they "
        "move on a grid twice as fine).",
        "The first row is the accuracy of the correction and the covariance that "
        "`linear_noise` returns by default; the next two refine the geometric grid "
        "(`steps_per_decade`), the last the halving of steps over which the mean field moves "
        "(`max_change`), each at the cost the steps and wall seconds show.",
    ),
)

INTRO = """\
# Performance

This page is generated: `{command}` ran every benchmark below in one session and wrote it;
**every figure on it is from that run**, on the machine and at the commit recorded here.
Each table names the command that printed it (from a git checkout: the installed package
does not hold `benchmarks/`) and the load average around it.  The benchmarks alternate what
they compare within one process and report medians of their repeats, so compare figures
within one table; absolute seconds move with the machine and its load.  To bring the page up
to date, run the generator again (`--only NAME` for some sections).  The docstrings keep only
the qualitative rules that follow from these figures.

The run:

- date: {date}; commit: {commit}
- machine: {cpu}, {cores} logical cores, {ram} RAM, {system}
- software: Python {python}, NumPy {numpy}, Numba {numba}, SciPy {scipy}, kinetic {kinetic}
- load average (1, 5, 15 min): before {load_before}; after {load_after}
- wall time of the whole run: {wall}
"""

OUTRO = """\
## Bond-scaling acceleration: reach and accuracy

The guide's section [Long runs](guide.md#long-runs-following-compaction-over-many-decades)
holds the tables of the accelerated KMC, each with the command that measures it: the physical
time reached per wall-clock second, exact chain against bond scaling, and the accuracy kept
(`python benchmarks/bench_reach.py`), the validation of the defaults against the exact chain
over a grid of cases (`python benchmarks/bench_scaling_accuracy.py --all`) and the guard's
trips (`python benchmarks/bench_guard_trips.py`).  They take from minutes to an hour, so this
generator does not run them.

## Other benchmarks (not run here)

- `python benchmarks/bench_continuum.py`: wall time, function and Jacobian evaluations of
  `kinetic.solve_continuum` against the number of cells, BDF and Radau.
- `python benchmarks/bench_ensemble.py [--repeats 3] [--no-budget]`: events per second with
  more replicas than workers, as the replicas take turns chunk by chunk, and how far a 10 s
  budget gets.
- `python benchmarks/bench_sweep.py [--quick] [--repeats N]`: a sweep on the local executor and
  on a Dask LocalCluster against a plain `simulate_kmc` call of the same replicas.
"""


# ------------------------------------------------------------------ the machine
def machine() -> dict[str, str]:
    """Cores, CPU model, RAM and the versions, for the page's header."""
    import numba
    import numpy
    import scipy

    import kinetic

    cpu = platform.processor() or platform.machine()
    ram = "unknown"
    try:
        with open("/proc/cpuinfo") as handle:
            cpu = next(
                (line.split(":", 1)[1].strip() for line in handle if line.startswith("model name")),
                cpu,
            )
        with open("/proc/meminfo") as handle:
            kb = next(int(line.split()[1]) for line in handle if line.startswith("MemTotal"))
            ram = f"{kb / 2**20:.1f} GiB"
    except (OSError, StopIteration):
        pass
    return {
        "cpu": cpu, "cores": str(os.cpu_count()), "ram": ram,
        "system": f"{platform.system()} {platform.release()}",
        "python": platform.python_version(), "numpy": numpy.__version__,
        "numba": numba.__version__, "scipy": scipy.__version__, "kinetic": kinetic.__version__,
    }  # fmt: skip


def commit() -> str:
    """The checkout's commit, ``+ local changes`` when the work tree differs from it."""
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, check=True,
                             capture_output=True, text=True).stdout.strip()  # fmt: skip
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT,
                               check=True, capture_output=True, text=True).stdout  # fmt: skip
    except (OSError, subprocess.CalledProcessError):
        return "unknown (not a git checkout)"
    return rev + (" + local changes" if dirty.strip() else "")


def load() -> str:
    return ", ".join(f"{v:.2f}" for v in os.getloadavg())


# ------------------------------------------------------------------ running and assembling
@dataclass(frozen=True)
class Result:
    """What one section's benchmark printed, with the load around it."""

    section: Section
    output: str
    load_before: str
    load_after: str
    seconds: float


def run(section: Section) -> Result:
    """Run the section's benchmark from the checkout; a failure is a ``RuntimeError``."""
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}
    before, start = load(), time.perf_counter()
    proc = subprocess.run([sys.executable, *section.args], cwd=ROOT, env=env,
                          capture_output=True, text=True)  # fmt: skip
    if proc.returncode != 0:
        raise RuntimeError(
            f"{section.command} failed (exit {proc.returncode}):\n{proc.stderr[-2000:]}"
        )
    return Result(section, proc.stdout, before, load(), time.perf_counter() - start)


def tables_and_notes(output: str) -> tuple[list[str], list[str]]:
    """The markdown tables (each one string) and the notes a benchmark printed.

    A table is a run of consecutive lines starting with ``|``; a note a line starting with
    ``# `` (without it; the machine line is dropped: the page has its own).  A benchmark
    that printed no table is a ``ValueError``.
    """
    tables, notes, current = [], [], []
    for line in output.splitlines():
        if line.startswith("|"):
            current.append(line.rstrip())
            continue
        if current:
            tables.append("\n".join(current))
            current = []
        if line.startswith("# ") and not line[2:].startswith("machine"):
            notes.append(line[2:].strip())
    if current:
        tables.append("\n".join(current))
    if not tables:
        raise ValueError("output: the benchmark printed no markdown table (lines starting '|')")
    return tables, notes


def section_text(result: Result) -> str:
    """One section: title, prose, then per table its command and load, the notes, the prose."""
    s = result.section
    tables, notes = tables_and_notes(result.output)
    parts = [f"## {s.title}", s.before]
    for table in tables:
        parts.append(
            f"Command: `{s.command}` (load average {result.load_before} before, "
            f"{result.load_after} after; {result.seconds:.0f} s):"
        )
        parts.append(table)
    if notes:
        parts.append("Printed with the table: " + "; ".join(notes) + ".")
    if s.after:
        parts.append(s.after)
    return "\n\n".join(parts) + "\n"


def not_run_text(section: Section, reason: str) -> str:
    """A section whose benchmark was not run: said on the page, not left out silently."""
    return f"## {section.title}\n\n{section.before}\n\nNot in this run: {reason}\n"


def assemble(
    texts: list[str], info: dict[str, str], load_before: str, load_after: str, wall: float,
    command: str, date: str, revision: str,
) -> str:  # fmt: skip
    """The whole page from the sections' texts and the run's record."""
    head = INTRO.format(command=command, date=date, commit=revision, load_before=load_before,
                        load_after=load_after, wall=f"{wall / 60:.1f} min", **info)  # fmt: skip
    return "\n".join([head, *texts, OUTRO])


def has_markdown_flag(section: Section) -> bool:
    """Whether the section's script accepts ``--markdown`` (read from its source)."""
    return "--markdown" in (ROOT / section.args[0]).read_text()


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file in the same folder and a rename."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as handle:
            handle.write(text)
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    names = [s.name for s in SECTIONS]
    parser.add_argument("--only", default=None, help=f"comma-separated of {', '.join(names)}")
    parser.add_argument("--list", action="store_true", help="print the sections' commands")
    parser.add_argument("--output", type=Path, default=PAGE, help="the page (docs/performance.md)")
    parser.add_argument("--canned", type=Path, default=None,
                        help="read DIR/<name>.txt instead of running the benchmarks")  # fmt: skip
    args = parser.parse_args(argv)
    if args.list:
        print("\n".join(f"{s.name}: {s.command}" for s in SECTIONS))
        return
    chosen = names if args.only is None else args.only.split(",")
    unknown = sorted(set(chosen) - set(names))
    if unknown:
        parser.error(f"--only: unknown section(s) {unknown}; choose from {names}")
    command = "python benchmarks/make_performance.py" + (
        f" --only {args.only}" if args.only else ""
    )
    load_before, start, revision = load(), time.perf_counter(), commit()
    texts = []
    for section in SECTIONS:
        if section.name not in chosen:
            texts.append(not_run_text(section, f"not selected (`--only`); `{section.command}`."))
            continue
        if args.canned is not None:
            output = (args.canned / f"{section.name}.txt").read_text()
            texts.append(section_text(Result(section, output, "canned", "canned", 0.0)))
        elif not has_markdown_flag(section):
            texts.append(not_run_text(section, f"`{section.args[0]}` has no `--markdown` mode."))
        else:
            print(f"running {section.command}", file=sys.stderr, flush=True)
            texts.append(section_text(run(section)))
    date = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    page = assemble(texts, machine(), load_before, load(), time.perf_counter() - start,
                    command, date, revision)  # fmt: skip
    write_atomic(args.output, page)
    print(f"wrote {args.output}", file=sys.stderr)


if __name__ == "__main__":
    main()
