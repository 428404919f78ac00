"""How long does ``kinetic.linear_noise`` take at the compaction study's settings, against the
code of an earlier revision, and how far apart are their answers?

Problem: ``Model.monodisperse(K, x=0.1, alpha=1)``, density 0.5 on the lowest 60 % of the
planes (``experiments/compaction.toml``), 151 outputs log-spaced from 1e-3 to 1e12, L = 1000.

The earlier code (``--old``, a git revision; default b94ac8b, the code before the one-pass
carried covariance and the banded base series, whose stepper above 320 variables also took RK4
substeps; 35a8c91 is the code before the envelope doublings, e099a3a the code before issue 19's
part 4) is loaded from ``git show <rev>:kinetic/theory/linear_noise.py``
(``kinetic/system_size.py`` before the module moved) as a module of the installed package,
with that revision's Numba kernels (``kinetic/_kernels/linear_noise.py``) where it has them, so
both run in the same process on the same machine, each at its own default tolerances, after
one small warm-up run each (Numba compilation).  Each K runs old, new, old, new, ...
(``--repeats`` times each, interleaved, so drifts of a shared machine hit both alike).  The
table gives the median wall seconds, the planes the steps worked on, the steps, and the
largest difference of the answers per quantity, ``max_t max|new - old| / max|old|`` at time t
(normwise per output time), with the first output time at which some quantity differs by more
than 1e-8.  The old code is run only up to ``--old-max-k`` planes.

What the differences mean.  Up to 320 variables old and new take the same steps (the same
grid, the same exact frozen-Jacobian step by scaling and squaring); the new one sums the base
series on its bands (bit for bit the dense sums) and carries the covariance in one fused pass
(round-off), and up to 120 variables (K = 40) it is the same code.  Above 320 variables the
old code took RK4 substeps of the ODEs themselves wherever its operation count found them
cheaper, which differ from the frozen-Jacobian scheme by the scheme's second-order error;
``--old-frozen`` switches them off in the old code, so that both take the scheme's own step
everywhere and differ by round-off only.  (Against e099a3a the mean field differs too: the
master equation at rtol 1e-8 now, 1e-10 before.)  Two floors bound what "the same" can mean
late in the run, both printed for the smallest K:

* ``--floor``: the round-off of the late steps, measured as the same scheme with one doubling
  more per long step (``_TAYLOR_NORM`` 1 instead of 2): the doublings of a step at t ~ 1e11
  (m ~ 35) grow the rounding of the slow modes like ``2^m eps``, ~1e-6 of the covariance;
* ``--conditioning``: the new code with the master equation at rtol 1e-10, atol 1e-14 against
  its defaults: near jammed planes ``exp(-alpha / (1 - u))`` amplifies the mean field's error.

The scheme itself is checked against an independent solution of the same discretisation (the
matrix exponential of the vectorised Lyapunov system on every step) to 1e-8 at every output
time in tests/test_linear_noise.py.  How far that discretisation is from the ODEs themselves,
``--accuracy T_END`` (no timings): the new code at the smallest K, at its default grid and
three refined ones, against classical RK4 substeps of the ODEs (J and the noise re-evaluated
at every stage, ``h |J| <= 0.7``: too slow beyond t ~ 1e6), whose own convergence it prints
(RK4 again on a grid twice as fine).

Usage::

    nice env OPENBLAS_NUM_THREADS=1 python benchmarks/bench_linear_noise.py
    ... --sizes 40 200 --repeats 3 --floor --conditioning
    ... --sizes 1000 --old-max-k 0 --repeats 3       # the new code alone at K = 1000
    ... --sizes 40 200 1000 --old-max-k 1000 --old-frozen   # the same scheme, old and new
    ... --sizes 1000 --old-max-k 1000 --t-end 1e4    # against the old RK4 substeps
    ... --markdown                          # tables for docs/performance.md (notes: '# ')
    ... --sizes 1000 --old-max-k 0 --t-end 1e3   # the new code alone, a shorter run
    ... --sizes 40 --accuracy 1e5         # the scheme's own error, against RK4 substeps
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import os
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
from _table import print_table

from kinetic import Model, counts_from_density
from kinetic.theory import linear_noise as new_module

ROOT = Path(__file__).resolve().parents[1]
QUANTITIES = ("mean_field", "correction", "covariance")


def old_module(rev: str):
    """The linear-noise module at ``rev``, imported inside the installed package (where its
    relative imports resolve): ``kinetic/theory/linear_noise.py``, or ``kinetic/system_size.py``
    at revisions before the move."""
    for where, package_name in (
        ("kinetic/theory/linear_noise.py", "kinetic.theory"),
        ("kinetic/system_size.py", "kinetic"),
    ):
        shown = subprocess.run(
            ["git", "-C", str(ROOT), "show", f"{rev}:{where}"], capture_output=True, text=True
        )
        if shown.returncode == 0:
            source, package = shown.stdout, package_name
            break
    else:
        raise SystemExit(f"error: no linear-noise module at revision {rev}")
    tag = rev.replace("-", "_").replace("~", "_")
    module = _load(source, f"{package}._linear_noise_{tag}")
    kernel = subprocess.run(
        ["git", "-C", str(ROOT), "show", f"{rev}:kinetic/_kernels/linear_noise.py"],
        capture_output=True,
        text=True,
    )
    if kernel.returncode == 0 and hasattr(module, "_taylor"):
        # the Numba kernels of that revision too (the module imports the installed ones)
        module._taylor = _load(kernel.stdout, f"kinetic._kernels._linear_noise_{tag}")
    return module


def _load(source: str, name: str):
    path = Path(tempfile.mkdtemp()) / f"{name.rsplit('.', 1)[-1]}.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def problem(k: int, capacity: int, t_end: float = 1e12):
    model = Model.monodisperse(k, 0.1, 1.0)
    rho = np.zeros(k)
    rho[: int(0.6 * k)] = 0.5
    counts = counts_from_density(model, rho, capacity=capacity)
    count = 1 + round(float(10 * np.log10(t_end / 1e-3)))  # 10 per decade, 151 to 1e12
    return model, counts, np.geomspace(1e-3, t_end, count)


def gaps(new, old) -> dict[str, np.ndarray]:
    """Per quantity, ``max|new - old| / max|old|`` at each output time (normwise per time)."""
    out = {}
    for name in QUANTITIES:
        a, b = getattr(new, name), getattr(old, name)
        n = a.shape[0]
        scale = np.max(np.abs(b).reshape(n, -1), axis=1)
        gap = np.max(np.abs(a - b).reshape(n, -1), axis=1)
        out[name] = gap / np.where(scale > 0, scale, 1.0)
    return out


def difference(new, old) -> dict[str, float]:
    """Per quantity, the largest of :func:`gaps` over the output times."""
    return {name: float(np.max(gap)) for name, gap in gaps(new, old).items()}


def first_above(new, old, times, level=1e-8) -> str:
    """The first output time at which some quantity differs by more than ``level``."""
    worst = np.max(np.stack(list(gaps(new, old).values())), axis=0)
    above = np.flatnonzero(worst > level)
    return f"{times[above[0]]:.2g}" if above.size else "never"


def run(module, model, counts, times, capacity, **kwargs):
    start = time.perf_counter()
    out = module.linear_noise(model, counts, times, capacity=capacity, **kwargs)
    return time.perf_counter() - start, out


def steppers(stats: dict) -> str:
    return (
        f"{stats['steps']} steps: {stats['eigen_steps']} eigen, "
        f"{stats['propagator_steps']} propagator, {stats['rk4_steps']} rk4"
    )


@contextlib.contextmanager
def setting(name: str, value):
    """The new module's constant ``name`` set to ``value`` inside the block."""
    saved = getattr(new_module, name)
    setattr(new_module, name, value)
    try:
        yield
    finally:
        setattr(new_module, name, saved)


def floor(model, counts, times, capacity):
    """The round-off floor: the default run and the same scheme with one doubling more per
    long step (the base series on ``||s J|| <= 1`` instead of 2)."""
    _, base = run(new_module, model, counts, times, capacity)
    with setting("_TAYLOR_NORM", 1.0):
        _, other = run(new_module, model, counts, times, capacity)
    return base, other


# (steps_per_decade, max_change): the defaults, then the base grid refined, then the refinement
GRIDS = ((24, 0.01), (48, 0.01), (96, 0.01), (24, 0.0025))


def rk4_reference(model, counts, times, capacity, steps_per_decade=24, max_change=0.01):
    """The same expansion by classical RK4 substeps of the ODEs themselves (``h |J| <= 0.7``,
    J and the noise re-evaluated on the mean field at every stage), on the given grid."""
    with setting("_RK4_ABOVE", 0):
        return run(
            new_module, model, counts, times, capacity,
            steps_per_decade=steps_per_decade, max_change=max_change,
        )  # fmt: skip


def accuracy(k: int, capacity: int, t_end: float, markdown: bool) -> None:
    """The frozen-Jacobian scheme's own error at its default grid and three refined ones, against
    RK4 substeps (converged: the same on a grid twice as fine, which the last note prints)."""
    if not 0 < t_end <= 1e6:
        raise SystemExit("error: --accuracy T_END must be in (0, 1e6] (RK4 substeps: h |J| <= 0.7)")
    model, counts, times = problem(k, capacity, t_end)
    say = print if not markdown else (lambda text, **kw: print("# " + text, **kw))
    say(
        f"linear_noise, K = {k}, x = 0.1, 0.5 on 60 % of the planes, {times.size} outputs to "
        f"t = {t_end:g}, L = {capacity}: the scheme against RK4 substeps; load average "
        f"{os.getloadavg()[0]:.1f} at the start"
    )
    run(new_module, *problem(6, capacity, 1.0), capacity)  # compile
    ref_wall, reference = rk4_reference(model, counts, times, capacity)
    rows = []
    for steps, change in GRIDS:
        wall, out = run(
            new_module, model, counts, times, capacity,
            steps_per_decade=steps, max_change=change,
        )  # fmt: skip
        worst = gaps(out, reference)
        row = [steps, change, out.stats["steps"], f"{wall:.1f}"]
        for name in ("correction", "covariance"):
            at = int(np.argmax(worst[name]))
            row += [f"{worst[name][at]:.1e} (t = {times[at]:.2g})"]
        rows.append(row)
    header = ["steps_per_decade", "max_change", "steps", "wall s"]
    header += ["error correction", "error covariance"]
    print_table(header, rows, markdown)
    _, finer = rk4_reference(model, counts, times, capacity, 48, 0.005)
    check = difference(finer, reference)
    say(
        "error: max over the output times of max|scheme - rk4| / max|rk4| at that time; the "
        f"RK4 reference ({ref_wall:.1f} s) against RK4 on the grid 48, 0.005: "
        + ", ".join(f"{name} {value:.1e}" for name, value in check.items())
        + f"; load average {os.getloadavg()[0]:.1f} at the end"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[40, 200])
    parser.add_argument("--capacity", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--old", default="b94ac8b", help="git revision of the old code")
    parser.add_argument("--old-max-k", type=int, default=200)
    parser.add_argument(
        "--old-frozen",
        action="store_true",
        help="run the old code with its RK4 substeps off (_DENSE_LIMIT raised): the "
        "frozen-Jacobian step at every size, the scheme the new code takes",
    )
    parser.add_argument("--save", help="save each K's new and old answers to SAVE_K<k>.npz")
    parser.add_argument("--t-end", type=float, default=1e12, help="last output time")
    parser.add_argument("--conditioning", action="store_true")
    parser.add_argument("--floor", action="store_true", help="measure the round-off floor")
    parser.add_argument(
        "--accuracy",
        type=float,
        metavar="T_END",
        help="instead of the timings: the scheme's own error at the smallest K to T_END "
        "(<= 1e6), at its default grid and three refined ones, against RK4 substeps",
    )
    parser.add_argument("--markdown", action="store_true", help="print markdown tables")
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    if args.accuracy is not None:
        accuracy(min(args.sizes), args.capacity, args.accuracy, args.markdown)
        return
    old = old_module(args.old) if args.old_max_k > 0 else None
    if old is not None and args.old_frozen:
        old._DENSE_LIMIT = 10**9
    say = print if not args.markdown else (lambda text, **kw: print("# " + text, **kw))
    say(
        f"linear_noise, x = 0.1, 0.5 on 60 % of the planes, {problem(2, 1, args.t_end)[2].size} "
        f"outputs to t = {args.t_end:g}, L = {args.capacity}; old = {args.old}; each at its "
        f"default tolerances; load average {os.getloadavg()[0]:.1f} at the start"
    )
    for module in (old, new_module):  # compile the Numba kernels before any timing
        if module is not None:
            run(module, *problem(6, args.capacity, 1.0), args.capacity)
    rows = []
    for k in args.sizes:
        model, counts, times = problem(k, args.capacity, args.t_end)
        walls = {"new": [], "old": []}
        results = {}
        with_old = old is not None and k <= args.old_max_k
        for _ in range(args.repeats):
            for label, module in (("old", old), ("new", new_module)):
                if label == "old" and not with_old:
                    continue
                wall, results[label] = run(module, model, counts, times, args.capacity)
                walls[label].append(wall)
                if not args.markdown:
                    print(f"  K = {k} {label}: {wall:.1f} s", flush=True)
        if args.save:
            np.savez(
                f"{args.save}_K{k}.npz",
                times=times,
                **{f"{label}_{name}": getattr(result, name)
                   for label, result in results.items() for name in QUANTITIES},
            )  # fmt: skip
        stats = results["new"].stats
        lo, hi = stats["planes_stepped"]
        row = [k, f"{lo}-{hi}", stats["steps"], f"{statistics.median(walls['new']):.1f}"]
        if with_old:
            gap = difference(results["new"], results["old"])
            old_wall = statistics.median(walls["old"])
            row += [f"{old_wall:.1f}", f"{old_wall / statistics.median(walls['new']):.1f}x"]
            row += [f"{gap[name]:.1e}" for name in QUANTITIES]
            row += [first_above(results["new"], results["old"], times)]
        else:
            row += ["-"] * 6
        rows.append(row)
        if not args.markdown:
            print(f"    [{steppers(stats)}]", flush=True)
    header = ["K", "planes stepped", "steps", "new s", "old s", "speed-up"]
    header += [f"diff {name}" for name in QUANTITIES] + ["first t > 1e-8"]
    print_table(header, rows, args.markdown)
    say(
        f"medians of {args.repeats} interleaved runs; diff: max over the output times of "
        "max|new - old| / max|old| at that time; load average "
        f"{os.getloadavg()[0]:.1f} at the end"
    )
    k = min(args.sizes)
    model, counts, times = problem(k, args.capacity, args.t_end)
    if args.floor:
        base, other = floor(model, counts, times, args.capacity)
        gap = difference(other, base)
        say(
            f"round-off floor, K = {k}: the same scheme with one doubling more per long step: "
            + ", ".join(f"{name} {value:.1e}" for name, value in gap.items())
            + f"; first t above 1e-8: {first_above(other, base, times)}"
        )
    if args.conditioning:
        wall, base = run(new_module, model, counts, times, args.capacity)
        tight_wall, tight = run(
            new_module, model, counts, times, args.capacity, rtol=1e-10, atol=1e-14
        )
        gap = difference(tight, base)
        say(
            f"conditioning, K = {k}: the mean field at rtol 1e-10, atol 1e-14 against the "
            "defaults: "
            + ", ".join(f"{name} {value:.1e}" for name, value in gap.items())
            + f"; first t above 1e-8: {first_above(tight, base, times)}; wall "
            f"{tight_wall:.1f} s against {wall:.1f} s"
        )


if __name__ == "__main__":
    main()
