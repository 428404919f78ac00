"""Wall time of kinetic.solve_master against scipy's BDF with a finite-difference Jacobian.

Problem (both rows of a size use the same right-hand side): a column of K planes, x = 0.5,
integrated from t = 0 to t = 1e12.

* mono: alpha = 1, d0 = 1, initial density 0.5 on the lowest 60% of the planes;
* bidisperse: alpha = 2, 0.25 small + 0.125 big grains per site (volume 0.5) on the lowest 60%.

``solve_master`` runs with its defaults (method "auto" -> the compiled RODAS4 kernel,
rtol = 1e-8, atol = 1e-12).  The reference is ``scipy.integrate.solve_ivp(method="BDF")`` on
``kinetic.master._MasterSystem(model, x).rhs`` with the same tolerances and *no* ``jac``
argument, i.e. scipy's dense finite-difference Jacobian (K * S right-hand-side calls per
Jacobian and a dense LU).  The reference is skipped above the size where one run would take
more than about two minutes on a small machine.

Usage::

    python benchmarks/bench_master.py            # 40, 400, 1000, 4000 planes
    python benchmarks/bench_master.py --quick    # 40 and 400 planes, fewer repeats

The top planes of these columns are not empty at t = 1e12 (the stationary tail of 60% filling
reaches the lid for the small columns), so the ColumnTooShortWarning is silenced here: this is
a timing benchmark, not a physics run.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
import warnings

import numpy as np
from scipy.integrate import solve_ivp

import kinetic
from kinetic.master import _MasterSystem

T_END = 1e12
RTOL, ATOL = 1e-8, 1e-12
#: largest column for which the finite-difference-Jacobian BDF reference is run (a 4000-plane
#: run needs ~4000 RHS calls and a dense 4000 x 4000 LU per Jacobian: far beyond two minutes)
REFERENCE_LIMIT = {"mono": 1000, "bidisperse": 400}


def _problem(kind: str, n_planes: int):
    filled = round(0.6 * n_planes)
    if kind == "mono":
        model = kinetic.Model.monodisperse(n_planes, 0.5, alpha=1.0, d0=1.0)
        rho0 = np.zeros((1, n_planes))
        rho0[0, :filled] = 0.5
    else:
        model = kinetic.Model.bidisperse(n_planes, 0.5, alpha=2.0)
        rho0 = np.zeros((2, n_planes))
        rho0[0, :filled] = 0.25
        rho0[1, :filled] = 0.125
    return model, rho0


def _time_kinetic(model, rho0) -> tuple[float, np.ndarray, dict]:
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", kinetic.ColumnTooShortWarning)
        traj = kinetic.solve_master(model, rho0, [T_END])
    elapsed = time.perf_counter() - start
    if not traj.success:
        raise RuntimeError(traj.status)
    return elapsed, traj.final, dict(traj.stats)


def _time_reference(model, rho0) -> tuple[float, np.ndarray, int]:
    system = _MasterSystem(model, model.x)
    start = time.perf_counter()
    result = solve_ivp(
        system.rhs, (0.0, T_END), system.pack(rho0), method="BDF", rtol=RTOL, atol=ATOL
    )
    elapsed = time.perf_counter() - start
    if not result.success:
        raise RuntimeError(result.message)
    return elapsed, system.unpack(result.y[:, -1]), result.nfev


def _median(samples):
    return statistics.median(samples) if samples else float("nan")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small sizes, fewer repeats")
    args = parser.parse_args()
    sizes = [40, 400] if args.quick else [40, 400, 1000, 4000]
    repeats = 3 if args.quick else 7
    reference_repeats = 1 if args.quick else 3

    print(
        f"kinetic {kinetic.__version__}, numpy {np.__version__}, python {platform.python_version()}"
    )
    print(f"{os.cpu_count()} cpu(s); t_end = {T_END:g}, rtol = {RTOL:g}, atol = {ATOL:g}")
    # compile / load the numba cache outside the timings
    for kind in ("mono", "bidisperse"):
        _time_kinetic(*_problem(kind, 5))

    header = (
        f"{'model':<11}{'planes':>7}{'solve_master [s]':>18}{'steps':>7}"
        f"{'BDF+FD jac [s]':>16}{'nfev':>8}{'ratio':>9}{'max |diff|':>12}"
    )
    print()
    print(header)
    print("-" * len(header))
    for kind in ("mono", "bidisperse"):
        for n_planes in sizes:
            model, rho0 = _problem(kind, n_planes)
            runs = [_time_kinetic(model, rho0) for _ in range(repeats)]
            ours = _median([r[0] for r in runs])
            final, stats = runs[-1][1], runs[-1][2]
            if n_planes <= REFERENCE_LIMIT[kind]:
                refs = [_time_reference(model, rho0) for _ in range(reference_repeats)]
                theirs = _median([r[0] for r in refs])
                diff = float(np.abs(refs[-1][1] - final).max())
                ref_text = f"{theirs:>16.4f}{refs[-1][2]:>8d}{theirs / ours:>9.1f}{diff:>12.1e}"
            else:
                ref_text = f"{'skipped (>2 min)':>16}{'':>8}{'':>9}{'':>12}"
            print(f"{kind:<11}{n_planes:>7}{ours:>18.4f}{stats['steps']:>7d}{ref_text}")
    print()
    print(
        f"medians of {repeats} (solve_master) and {reference_repeats} (reference) runs; "
        "ratio = reference / solve_master"
    )


if __name__ == "__main__":
    main()
