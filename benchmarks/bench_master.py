"""Which integrator should ``solve_master(method="auto")`` use?  Wall time, steps and accuracy.

Every method runs as ``kinetic.solve_master`` runs it: ``"rodas4"`` (the compiled Rosenbrock
kernel, built-in functions only), and scipy's ``"BDF"``, ``"Radau"`` (sparse analytic Jacobian)
and ``"LSODA"`` (banded analytic Jacobian), all at the defaults rtol = 1e-8, atol = 1e-12.  A
further row, ``BDF+FD``, is ``scipy.integrate.solve_ivp(method="BDF")`` with scipy's dense
finite-difference Jacobian (no ``jac``), run on the small columns only.

Problems (a column of K planes, initial density on the lowest 60% of the planes, 24 outputs
log-spaced from 1e-3 to t_end):

* ``mono``: ``Model.monodisperse(K, x, alpha=1)``, density 0.5;
* ``bidisperse``: ``Model.bidisperse(K, x, alpha=2)``, 0.25 small + 0.125 big grains per site;
* ``general``: ``Model.general`` with the monodisperse f, g written as user functions with
  exact derivatives (rodas4 does not apply);
* scenario ``long``: x = 0.1, t_end = 1e12 (the deep compaction regime);
  scenario ``short``: x = 0.5, t_end = 10 (the fast transient only).

Each (problem, method) runs ``--repeats`` times (default 3), interleaved: repeat r runs every
method once before repeat r + 1, so slow drifts of a shared machine hit all methods alike.  The
table shows the median wall time, the accepted steps (``stats["steps"]``: real integrator steps,
also for the scipy methods), ``nfev``, and the largest absolute density error at the outputs
against a tight reference (rodas4 at rtol = 1e-11, atol = 1e-15; Radau at the same tolerances
for the general model).  A method whose first run takes longer than ``--cap`` seconds is not
repeated (its row shows ``n = 1``).

Usage::

    nice env OPENBLAS_NUM_THREADS=1 python benchmarks/bench_master.py          # 15-30 min
    nice env OPENBLAS_NUM_THREADS=1 python benchmarks/bench_master.py --quick  # ~3 min
    ... --json results.json                                 # also write every sample

The ColumnTooShortWarning is silenced here: this is a timing benchmark, not a physics run.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
import warnings

import numpy as np
from _table import print_table
from scipy.integrate import solve_ivp

import kinetic
from kinetic.master import _MasterSystem

RTOL, ATOL = 1e-8, 1e-12
SCENARIOS = {"long": (0.1, 1e12), "short": (0.5, 10.0)}
SIZES = {"mono": [50, 200, 1000, 2000], "bidisperse": [100, 500, 1000], "general": [50, 200]}
QUICK_SIZES = {"mono": [50, 200], "bidisperse": [100], "general": [50]}
#: the dense finite-difference BDF row is run up to this many unknowns (K * species)
FD_LIMIT = 200
#: Radau runs up to this many unknowns for the built-in models (it was 17x slower than the
#: best method at 200 planes and 4.8x at 500 in trial runs: the time goes to the others); it
#: runs at every size of the general model
RADAU_LIMIT = 500
N_OUTPUTS = 24


def _user_mono():
    def f(r):
        return r

    def df(r):
        return np.ones_like(r)

    def g(r):
        hole = 1.0 - r
        with np.errstate(divide="ignore", under="ignore"):
            return np.where(hole > 0, hole * np.exp(-1.0 / np.where(hole > 0, hole, 1.0)), 0.0)

    def dg(r):
        hole = 1.0 - r
        safe = np.where(hole > 0, hole, 1.0)
        return np.where(hole > 0, -g(r) * (1.0 / safe + 1.0 / safe**2), 0.0)

    return f, g, df, dg


def problem(kind: str, n_planes: int, x: float):
    filled = round(0.6 * n_planes)
    if kind == "bidisperse":
        model = kinetic.Model.bidisperse(n_planes, x, alpha=2.0)
        rho0 = np.zeros((2, n_planes))
        rho0[0, :filled] = 0.25
        rho0[1, :filled] = 0.125
        return model, rho0
    if kind == "mono":
        model = kinetic.Model.monodisperse(n_planes, x, alpha=1.0)
    else:
        f, g, df, dg = _user_mono()
        model = kinetic.Model.general(n_planes, x, f, g, df=df, dg=dg)
    rho0 = np.zeros((1, n_planes))
    rho0[0, :filled] = 0.5
    return model, rho0


def run_master(model, rho0, times, method, rtol=RTOL, atol=ATOL):
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", kinetic.ColumnTooShortWarning)
        traj = kinetic.solve_master(model, rho0, times, method=method, rtol=rtol, atol=atol)
    elapsed = time.perf_counter() - start
    if not traj.success:
        raise RuntimeError(f"{method}: {traj.status}")
    return elapsed, traj.density, traj.stats


def run_dense_fd(model, rho0, times):
    system = _MasterSystem(model, model.x)
    start = time.perf_counter()
    result = solve_ivp(
        system.rhs, (0.0, times[-1]), system.pack(rho0), method="BDF", t_eval=times,
        rtol=RTOL, atol=ATOL,
    )  # fmt: skip
    elapsed = time.perf_counter() - start
    if not result.success:
        raise RuntimeError(result.message)
    density = np.stack([system.unpack(result.y[:, j]) for j in range(times.size)])
    return elapsed, density, {"steps": None, "nfev": result.nfev}


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as handle:
            for line in handle:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    load = os.getloadavg() if hasattr(os, "getloadavg") else ("?",)
    return (
        f"{cpu}, {os.cpu_count()} cpu(s), load {load[0]:.2f}; python {platform.python_version()}"
        f", numpy {np.__version__}, kinetic {kinetic.__version__}"
    )


def bench_one(kind, n_planes, scenario, repeats, cap):
    x, t_end = SCENARIOS[scenario]
    model, rho0 = problem(kind, n_planes, x)
    times = np.logspace(-3, np.log10(t_end), N_OUTPUTS)
    methods = ["BDF", "LSODA"]
    if kind == "general" or n_planes * model.n_species <= RADAU_LIMIT:
        methods.append("Radau")
    if kind != "general":
        methods.insert(0, "rodas4")
    ref_method = "rodas4" if kind != "general" else "Radau"
    _, reference, _ = run_master(model, rho0, times, ref_method, rtol=1e-11, atol=1e-15)
    runners = {m: (lambda m=m: run_master(model, rho0, times, m)) for m in methods}
    if n_planes * model.n_species <= FD_LIMIT:
        runners["BDF+FD"] = lambda: run_dense_fd(model, rho0, times)
    samples = {m: [] for m in runners}
    info = {}
    for r in range(repeats):
        for m, runner in runners.items():
            if r > 0 and samples[m][0] > cap:
                continue
            elapsed, density, stats = runner()
            samples[m].append(elapsed)
            info[m] = (stats, float(np.max(np.abs(density - reference))))
    rows = []
    for m in runners:
        stats, err = info[m]
        rows.append({
            "scenario": scenario, "model": kind, "planes": n_planes, "species": model.n_species,
            "method": m, "median_s": statistics.median(samples[m]), "samples": samples[m],
            "steps": stats["steps"], "nfev": stats["nfev"], "max_error": err,
        })  # fmt: skip
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="two small sizes per model, 1 run")
    parser.add_argument("--repeats", type=int, default=None, help="runs per method (default 3)")
    parser.add_argument("--cap", type=float, default=15.0, help="no repeats above this [s]")
    parser.add_argument("--json", default=None, help="write every row and sample here")
    parser.add_argument("--scenario", choices=[*SCENARIOS, "all"], default="all")
    parser.add_argument("--model", choices=[*SIZES, "all"], default="all")
    parser.add_argument("--markdown", action="store_true", help="print one markdown table")
    args = parser.parse_args()
    repeats = args.repeats or (1 if args.quick else 3)
    sizes = QUICK_SIZES if args.quick else SIZES
    scenarios = list(SCENARIOS) if args.scenario == "all" else [args.scenario]
    kinds = list(SIZES) if args.model == "all" else [args.model]

    print(f"# {machine()}")
    print(f"# rtol = {RTOL:g}, atol = {ATOL:g}; {N_OUTPUTS} outputs; medians of {repeats} runs")
    for kind in ("mono", "bidisperse"):  # compile / load the numba cache outside the timings
        run_master(*problem(kind, 5, 0.5), np.array([1.0]), "rodas4")
    header = (
        f"{'scenario':<9}{'model':<11}{'K':>6}{'method':>8}{'median [s]':>12}{'n':>3}"
        f"{'steps':>8}{'nfev':>9}{'max |err|':>11}{'vs best':>9}"
    )
    if not args.markdown:
        print()
        print(header)
        print("-" * len(header))
    every, table = [], []
    start = time.perf_counter()
    for scenario in scenarios:
        for kind in kinds:
            for n_planes in sizes[kind]:
                rows = bench_one(kind, n_planes, scenario, repeats, args.cap)
                best = min(r["median_s"] for r in rows)
                for r in rows:
                    steps = "-" if r["steps"] is None else str(r["steps"])
                    cells = [
                        scenario, kind, n_planes, r["method"], f"{r['median_s']:.4f}",
                        len(r["samples"]), steps, r["nfev"], f"{r['max_error']:.1e}",
                        f"{r['median_s'] / best:.2f}",
                    ]  # fmt: skip
                    table.append(cells)
                    if not args.markdown:
                        print(
                            f"{scenario:<9}{kind:<11}{n_planes:>6}{r['method']:>8}"
                            f"{r['median_s']:>12.4f}{len(r['samples']):>3}{steps:>8}"
                            f"{r['nfev']:>9}{r['max_error']:>11.1e}{r['median_s'] / best:>9.2f}",
                            flush=True,
                        )
                every.extend(rows)
    if args.markdown:
        header = ("scenario", "model", "K", "method", "median s", "n", "steps", "nfev",
                  "max err", "vs best")  # fmt: skip
        print_table(header, table, markdown=True)
    print()
    print(f"# total {time.perf_counter() - start:.0f} s; {machine()}")
    if args.json:
        with open(args.json, "w") as handle:
            json.dump({"machine": machine(), "rows": every}, handle, indent=1)


if __name__ == "__main__":
    main()
