"""KMC throughput: events per second of ``simulate_kmc`` against a plain NumPy Gillespie loop.

Scenarios: K = 10, 100, 1e3, 1e4 planes with L = 1000 sites per plane, grains on the lowest 60%
of the column at a low (0.3) or high (0.8) density; monodisperse and bidisperse; with and
without grain tracking; 1 and 2 workers; the sum-tree algorithm (default) and, in the
``composition`` column, composition-rejection (one worker, no tracking, its runs alternating
with those of the ``1 worker`` tree figure; ``c/tree`` the ratio).  Each figure is the median
of several runs; the machine is shared, so read ratios measured in the same run rather than
absolute numbers.  A last line measures the cost of a kernel call: a small column observed
at 20000 times (a few events between observations), as kernel calls per second and events
per second.

    python benchmarks/bench_kmc.py            # full table (a few minutes)
    python benchmarks/bench_kmc.py --quick    # K = 100 and 1e4 only, fewer repeats
    python benchmarks/bench_kmc.py --quick --markdown   # the table as markdown (the docs page)
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np
from _table import print_table

import kinetic
from kinetic.rates import rate_tables

CAPACITY = 1000
TARGET_EVENTS = 3_000_000


def initial_state(model: kinetic.Model, density: float) -> np.ndarray:
    rho = np.zeros((model.n_species, model.n_planes))
    filled = max(1, int(0.6 * model.n_planes))
    if model.n_species == 1:
        rho[0, :filled] = density
    else:  # equal volume of small and big grains
        rho[0, :filled] = density / 2
        rho[1, :filled] = density / 2 / model.sizes[1]
    return rho


def events_per_second(model, rho, *, track, workers, replicas, repeats, algorithms=("tree",)):
    """Median events/s of simulate_kmc over ``repeats`` runs sized to ~TARGET_EVENTS.

    With several ``algorithms`` their runs alternate (order reversed every repeat), so that a
    shared machine's load drifts into all of them alike; returns one median per algorithm.
    """
    pilot = kinetic.simulate_kmc(model, rho, [1e-3], capacity=CAPACITY, seed=0)
    rate = max(pilot.stats["events"], 1) / 1e-3  # events per unit time, one replica
    t_end = TARGET_EVENTS / rate
    figures = {algorithm: [] for algorithm in algorithms}
    for r in range(repeats):
        for algorithm in algorithms if r % 2 == 0 else algorithms[::-1]:
            run = kinetic.simulate_kmc(
                model,
                rho,
                [t_end],
                capacity=CAPACITY,
                replicas=replicas,
                seed=r + 1,
                workers=workers,
                track_grains=track,
                algorithm=algorithm,
            )
            figures[algorithm].append(run.stats["events"] / run.stats["wall_time"])
    medians = [float(np.median(figures[algorithm])) for algorithm in algorithms]
    return medians[0] if len(algorithms) == 1 else medians


def numpy_gillespie(model, rho, n_events: int, seed: int = 0) -> float:
    """The same chain as a straightforward NumPy direct method; returns events per second."""
    tables = rate_tables(model, CAPACITY)
    counts = kinetic.counts_from_density(model, rho, capacity=CAPACITY).T.copy()  # (K, S)
    occ = counts @ tables.sizes
    xs = model.x
    p_up, p_down = xs / (1 + xs), 1 / (1 + xs)
    rng = np.random.default_rng(seed)
    species = np.arange(model.n_species)
    start = time.perf_counter()
    t = 0.0
    for _ in range(n_events):
        act = tables.act[species, counts]  # (K, S)
        up = np.zeros_like(act)
        down = np.zeros_like(act)
        up[:-1] = act[:-1] * p_up * tables.mob[species, occ[1:, None]]
        down[1:] = act[1:] * p_down * tables.mob[species, occ[:-1, None]]
        rates = np.concatenate([up.ravel(), down.ravel()])
        cumulative = np.cumsum(rates)
        total = cumulative[-1]
        t += rng.exponential(1 / total)
        channel = int(np.searchsorted(cumulative, rng.random() * total, side="right"))
        direction, index = divmod(channel, up.size)
        j, i = divmod(index, model.n_species)
        target = j + 1 if direction == 0 else j - 1
        counts[j, i] -= 1
        counts[target, i] += 1
        occ[j] -= tables.sizes[i]
        occ[target] += tables.sizes[i]
    return n_events / (time.perf_counter() - start)


def call_overhead(repeats: int, n_times: int = 20_000) -> tuple[float, float]:
    """Median kernel calls per second and events per second when every observation time
    ends a kernel call a few events after it started (K = 10, L = 20, one replica)."""
    model = kinetic.Model.monodisperse(10, 0.5, alpha=1.0)
    rho = initial_state(model, 0.5)
    times = np.linspace(0.1, 0.1 * n_times, n_times)
    calls, events = [], []
    for r in range(repeats):
        run = kinetic.simulate_kmc(model, rho, times, capacity=20, seed=r + 1)
        calls.append(n_times / run.stats["wall_time"])
        events.append(run.stats["events"] / run.stats["wall_time"])
    return float(np.median(calls)), float(np.median(events))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer sizes and repeats")
    parser.add_argument("--repeats", type=int, default=None, help="runs per figure (3 / 5)")
    parser.add_argument("--markdown", action="store_true", help="print a markdown table")
    args = parser.parse_args()
    sizes = (100, 10_000) if args.quick else (10, 100, 1_000, 10_000)
    repeats = args.repeats or (3 if args.quick else 5)
    print(
        f"# machine: {platform.machine()}, {platform.processor() or 'cpu'}, "
        f"python {platform.python_version()}, numba kernels (cache)"
    )
    print(f"# L = {CAPACITY}, ~{TARGET_EVENTS:.0e} events per run, median of {repeats} runs")
    header = (
        "K", "model", "density", "1 worker", "tracked", "track cost", "2 workers", "speed-up",
        "numpy", "x numpy", "composition", "c/tree",
    )  # fmt: skip
    rows = []
    # compile once outside the timings
    warm = kinetic.Model.monodisperse(10, 0.5)
    kinetic.simulate_kmc(warm, initial_state(warm, 0.5), [0.1], capacity=10, track_grains=True)
    kinetic.simulate_kmc(
        warm, initial_state(warm, 0.5), [0.1], capacity=10, algorithm="composition"
    )
    for n_planes in sizes:
        for kind in ("mono", "bidisperse"):
            model = (
                kinetic.Model.monodisperse(n_planes, 0.5, alpha=1.0)
                if kind == "mono"
                else kinetic.Model.bidisperse(n_planes, 0.5, alpha=2.0)
            )
            for density in (0.3, 0.8):
                rho = initial_state(model, density)
                one, composition = events_per_second(
                    model, rho, track=False, workers=1, replicas=1, repeats=repeats,
                    algorithms=("tree", "composition"),
                )  # fmt: skip
                tracked = events_per_second(
                    model, rho, track=True, workers=1, replicas=1, repeats=repeats
                )
                serial = events_per_second(
                    model, rho, track=False, workers=1, replicas=2, repeats=repeats
                )
                parallel = events_per_second(
                    model, rho, track=False, workers=2, replicas=2, repeats=repeats
                )
                reference = numpy_gillespie(model, rho, 2000 if n_planes <= 1000 else 300)
                rows.append([
                    n_planes, kind, f"{density:.1f}", f"{one:.3e}", f"{tracked:.3e}",
                    f"{1 - tracked / one:.0%}", f"{parallel:.3e}", f"{parallel / serial:.2f}",
                    f"{reference:.2e}", f"{one / reference:.0f}", f"{composition:.3e}",
                    f"{composition / one:.2f}",
                ])  # fmt: skip
                if not args.markdown:
                    print(f"# done: K = {n_planes}, {kind}, density {density}", flush=True)
    print_table(header, rows, args.markdown)
    calls, events = call_overhead(repeats)
    print(
        f"# kernel-call overhead (K = 10, L = 20, 20000 observation times): "
        f"{calls:.3e} calls/s, {events:.3e} events/s"
    )


if __name__ == "__main__":
    main()
