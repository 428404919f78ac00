"""Wall time of :func:`kinetic.continuum.solve_continuum` against grid size and integrator.

Prints a table (no timed assertions).  Run: ``python benchmarks/bench_continuum.py``.
"""

from __future__ import annotations

import time

import numpy as np

import kinetic
from kinetic.continuum import solve_continuum


def main() -> None:
    model = kinetic.Model.monodisperse(10, 0.5, alpha=1.0)
    beta, height = 2.0, 1.0
    times = np.concatenate([[0.0], np.geomspace(1e-3, 100.0, 20)])

    def initial(X):
        return 0.3 + 0.2 * np.cos(np.pi * X / height)

    print(f"{'method':>6} {'n_cells':>8} {'wall [s]':>9} {'nfev':>6} {'njev':>5} {'nlu':>5}")
    for method in ("BDF", "Radau"):
        for n in (50, 200, 1000, 5000):
            start = time.perf_counter()
            traj = solve_continuum(
                model, initial, times, beta=beta, height=height, n_cells=n, method=method
            )
            wall = time.perf_counter() - start
            s = traj.stats
            print(f"{method:>6} {n:>8} {wall:>9.3f} {s['nfev']:>6} {s['njev']:>5} {s['nlu']:>5}")


if __name__ == "__main__":
    main()
