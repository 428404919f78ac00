"""Wall time of :func:`kinetic.stationary_law` (the exact finite-L stationary law).

The canonical law costs at most ~5 K N L multiply-adds; in practice less, since only
occupancies within ~1e-280 of the most probable ones are visited, which depends on x: at
x = 0.5 every plane's law is narrow, at x = 1 every plane's law is broad.  Cases: K = 100
planes, L = 1000 sites, N = 1e4 grains (K N L = 1e9) at x = 0.5 and x = 1, and N = 5e4
(K N L = 5e9) at x = 1; and the grand-canonical law of the same cases.  Each figure is the
median wall time of ``--repeats`` runs in one process (one core; the kernel compiles, or
loads from Numba's cache, before the timings).

    python benchmarks/bench_exact_law.py [--repeats 5] [--markdown]
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np
from _table import print_table

import kinetic

CASES = (  # (K, L, N, x)
    (100, 1000, 10_000, 0.5),
    (100, 1000, 10_000, 1.0),
    (100, 1000, 50_000, 1.0),
)


def wall_time(model: kinetic.Model, grains: int, capacity: int, ensemble: str) -> float:
    start = time.perf_counter()
    kinetic.stationary_law(model, grains, capacity=capacity, ensemble=ensemble)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="runs per case (default 5)")
    parser.add_argument("--markdown", action="store_true", help="print a markdown table")
    args = parser.parse_args()
    load = os.getloadavg()[0]
    print(f"# machine: {platform.machine()}, {os.cpu_count()} cpu(s), load {load:.1f}; one core")
    print(f"# median wall seconds of {args.repeats} runs")
    warm = kinetic.Model.monodisperse(5, 0.5)
    for ensemble in ("canonical", "grand"):
        kinetic.stationary_law(warm, 10, capacity=10, ensemble=ensemble)
    rows = []
    for n_planes, capacity, grains, x in CASES:
        model = kinetic.Model.monodisperse(n_planes, x, alpha=1.0)
        times = {"canonical": [], "grand": []}
        for r in range(args.repeats):  # alternate the two, order reversed every repeat
            for ensemble in ("canonical", "grand") if r % 2 == 0 else ("grand", "canonical"):
                times[ensemble].append(wall_time(model, grains, capacity, ensemble))
        rows.append([
            n_planes, capacity, grains, x, f"{n_planes * grains * capacity:.0e}",
            f"{np.median(times['canonical']):.3f}", f"{np.median(times['grand']):.4f}",
        ])  # fmt: skip
    header = ("K", "L", "N", "x", "K N L", "canonical (s)", "grand (s)")
    print_table(header, rows, args.markdown)


if __name__ == "__main__":
    main()
