"""How long does ``kinetic.linear_noise`` take at the compaction study's settings, against the
code of an earlier revision, and how far apart are their answers?

Problem: ``Model.monodisperse(K, x=0.1, alpha=1)``, density 0.5 on the lowest 60 % of the
planes (``experiments/compaction.toml``), 151 outputs log-spaced from 1e-3 to 1e12, L = 1000.

The earlier code (``--old``, a git revision; default the commit before the speed-up) is
loaded from ``git show <rev>:kinetic/theory/linear_noise.py`` (``kinetic/system_size.py`` before
the module moved) as a module of the installed package, with that revision's Numba kernels
(``kinetic/_kernels/linear_noise.py``) where it has them,
so both run in the same process on the same machine.  Each K runs old, new, old, new, ...
(``--repeats`` times each, interleaved, so drifts of a shared machine hit both alike); the
table shows the median wall seconds, the steps and which stepper took them, and the largest
difference of the answers, per quantity ``max_t max|new - old| / max|old|`` at time t
(normwise per output time).  The old code is run only up to ``--old-max-k`` planes (above 320
variables it falls back to RK4 substeps of size ~1 that cannot reach t = 1e12).

What the differences mean: the answers are fixed only to the accuracy of the mean field they
are built on.  Near jammed planes the mobility ``exp(-alpha / (1 - u))`` turns a relative
error of the mean field into a much larger one of the rates, so that the old code itself
moves by ~1e-6 at t = 1e12 when only the master equation's rtol changes from 1e-10 to 1e-11
(``--conditioning`` prints that, for the smallest K).  The old code's eigenbasis steps also
accepted up to 1e-4 (worst case) of round-off.  The exact same scheme, done independently
with matrix exponentials of the vectorised system, is checked to 1e-8 in
tests/test_linear_noise.py.

Usage::

    nice env OPENBLAS_NUM_THREADS=1 python benchmarks/bench_linear_noise.py
    ... --sizes 40 80 --repeats 3          # quicker
    ... --sizes 1000 --old-max-k 0         # the new code alone
    ... --sizes 1000 --old-max-k 0 --t-end 1e4   # a shorter run
    ... --old c3995db --sizes 40 200       # against the code before the per-step planes,
                                           # the banded Taylor base and its adaptive order
"""

from __future__ import annotations

import argparse
import importlib.util
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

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
    counts = counts_from_density(model, rho, capacity)
    count = 1 + round(float(10 * np.log10(t_end / 1e-3)))  # 10 per decade, 151 to 1e12
    return model, counts, np.geomspace(1e-3, t_end, count)


def difference(new, old) -> dict[str, float]:
    out = {}
    for name in QUANTITIES:
        a, b = getattr(new, name), getattr(old, name)
        n = a.shape[0]
        scale = np.max(np.abs(b).reshape(n, -1), axis=1)
        gap = np.max(np.abs(a - b).reshape(n, -1), axis=1)
        out[name] = float(np.max(gap / np.where(scale > 0, scale, 1.0)))
    return out


def run(module, model, counts, times, capacity, **kwargs):
    start = time.perf_counter()
    out = module.linear_noise(model, counts, times, capacity=capacity, **kwargs)
    return time.perf_counter() - start, out


def steppers(stats: dict) -> str:
    return (
        f"{stats['steps']} steps: {stats['eigen_steps']} eigen, "
        f"{stats['propagator_steps']} propagator, {stats['rk4_steps']} rk4"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[40, 80, 200, 1000])
    parser.add_argument("--capacity", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--old", default="804c6a5", help="git revision of the old code")
    parser.add_argument("--old-max-k", type=int, default=200)
    parser.add_argument("--t-end", type=float, default=1e12, help="last output time")
    parser.add_argument("--conditioning", action="store_true")
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    old = old_module(args.old) if args.old_max_k > 0 else None
    print(
        f"linear_noise, x = 0.1, 0.5 on 60 % of the planes, t to {args.t_end:g}, "
        f"L = {args.capacity}"
    )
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
                print(f"  K = {k} {label}: {wall:.1f} s", flush=True)
        new_wall = statistics.median(walls["new"])
        line = f"K = {k:5d} ({results['new'].stats['planes_kept']} planes kept): new "
        line += f"{new_wall:8.1f} s [{steppers(results['new'].stats)}]"
        if with_old:
            old_wall = statistics.median(walls["old"])
            gaps = difference(results["new"], results["old"])
            line += f"; old {old_wall:8.1f} s [{steppers(results['old'].stats)}]"
            line += f"; speed-up {old_wall / new_wall:.1f}x; max relative difference "
            line += ", ".join(f"{name} {gap:.1e}" for name, gap in gaps.items())
        print(line, flush=True)
    if args.conditioning and old is not None:
        k = min(args.sizes)
        model, counts, times = problem(k, args.capacity, args.t_end)
        _, base = run(old, model, counts, times, args.capacity)
        _, tight = run(old, model, counts, times, args.capacity, rtol=1e-11)
        gaps = difference(tight, base)
        print(
            f"conditioning, K = {k}: the old code at rtol 1e-11 against rtol 1e-10: "
            + ", ".join(f"{name} {gap:.1e}" for name, gap in gaps.items())
        )


if __name__ == "__main__":
    main()
