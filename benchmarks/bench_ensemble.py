"""Ensemble scheduling: events per second with more replicas than workers, and how far a budget
gets.

The replicas advance together, one chunk (up to the next observation time) at a time, the one
furthest behind first.  This measures what that costs and gains:

- ``long chunks``: K = 100, L = 1000, ~1e6 events per replica in 10 chunks, 6 replicas on 2
  workers;
- ``short chunks``: K = 10, L = 20 observed at 20000 times (a few events per kernel call, the
  worst case for per-chunk scheduling), 2 replicas and 6 replicas on 2 workers, and 6 on 1;
- ``budget``: the issue-20 case, K = 40, x = 0.3, L = 1000, times 1 ... 1e8, 6 replicas on 2
  workers, ``max_wall_time`` = 10 s: the last time every replica reached, and events/s.

Each figure is the median of ``--repeats`` runs.  The machine is shared: compare figures
measured in alternating runs (for instance this script run from two checkouts in turn).

    python benchmarks/bench_ensemble.py [--repeats 3] [--no-budget]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import kinetic


def _median_rate(runs) -> float:
    return float(np.median([run.stats["events"] / run.stats["wall_time"] for run in runs]))


def long_chunks(repeats: int) -> float:
    """~1e6 events per replica in 10 chunks."""
    model = kinetic.Model.monodisperse(100, 0.5, alpha=1.0)
    rho = np.zeros(100)
    rho[:60] = 0.3
    pilot = kinetic.simulate_kmc(model, rho, [1e-3], capacity=1000, seed=0)
    t_end = 1e6 / (max(pilot.stats["events"], 1) / 1e-3)
    times = np.linspace(t_end / 10, t_end, 10)
    runs = [
        kinetic.simulate_kmc(model, rho, times, capacity=1000, replicas=6, workers=2, seed=r)
        for r in range(repeats)
    ]
    return _median_rate(runs)


def short_chunks(repeats: int, replicas: int, workers: int) -> tuple[float, float]:
    model = kinetic.Model.monodisperse(10, 0.5, alpha=1.0)
    rho = np.zeros(10)
    rho[:6] = 0.5
    times = np.linspace(0.1, 2000.0, 20_000)
    runs = [
        kinetic.simulate_kmc(
            model, rho, times, capacity=20, replicas=replicas, workers=workers, seed=r
        )
        for r in range(repeats)
    ]
    chunks = float(np.median([replicas * times.size / run.stats["wall_time"] for run in runs]))
    return _median_rate(runs), chunks


def budget(repeats: int) -> tuple[float, float]:
    model = kinetic.Model.monodisperse(40, 0.3)
    rho = np.full(40, 0.375)
    reached, rates = [], []
    for r in range(repeats):
        run = kinetic.simulate_kmc(
            model, rho, np.logspace(0, 8, 9), capacity=1000, replicas=6, workers=2,
            max_wall_time=10.0, seed=r + 1,
        )  # fmt: skip
        reached.append(float(run.times[run.observed - 1]) if run.observed else 0.0)
        rates.append(run.stats["events"] / run.stats["wall_time"])
    return float(np.median(reached)), float(np.median(rates))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--no-budget", action="store_true", help="skip the 10 s budget runs")
    args = parser.parse_args()
    warm = kinetic.Model.monodisperse(10, 0.5)
    kinetic.simulate_kmc(warm, np.full(10, 0.5), [0.1], capacity=10)  # compile outside
    start = time.perf_counter()
    print(f"# kinetic from {kinetic.__file__}, median of {args.repeats} runs")
    print(f"long chunks, 6 replicas / 2 workers: {long_chunks(args.repeats):.3e} events/s")
    for replicas, workers in ((2, 2), (6, 2), (6, 1)):
        events, chunks = short_chunks(args.repeats, replicas, workers)
        print(
            f"short chunks, {replicas} replicas / {workers} workers: {events:.3e} events/s, "
            f"{chunks:.3e} chunks/s"
        )
    if not args.no_budget:
        reached, rate = budget(args.repeats)
        print(
            f"budget 10 s, 6 replicas / 2 workers: reached t = {reached:g} by every replica, "
            f"{rate:.3e} events/s"
        )
    print(f"# {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
