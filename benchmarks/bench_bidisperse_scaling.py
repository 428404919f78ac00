"""The O(1/L) error of bond scaling in the bidisperse chain, against the exact chain.

The bidisperse chain is reversible only up to O(1/L), so a factor that multiplies a hop and
its reverse alike (:class:`kinetic.BondScaling`) keeps its stationary law only to that order.
This script measures that error where both chains reach: the segregation study's mixed start
(K = 30, rho^s = 0.3, rho^b = 0.1 on the lowest 9 planes, alpha = 2) at a gravity x where the
exact chain reaches the stationary state within the run, at several plane capacities L.  Both
ensembles (independent seeds) are observed at log-spaced times to ``--t-end``; each replica's
observables are averaged over the late times ``t >= --t-late`` (stationary there), and the
difference of the two ensembles' means is printed with its standard error (replicas
independent), z, and L x difference: an O(1/L) error shows as an L x difference that does not
shrink with L; noise as z of order 1.

    python benchmarks/bench_bidisperse_scaling.py                   # x = 0.5, L = 10 20 40
    python benchmarks/bench_bidisperse_scaling.py --capacity 20 --replicas 64 --x 0.3

Both modes run the study's bond-scaling settings (``[long.accelerated.bond_scaling]``:
margin 100, collective_margin 400) unless ``--margin`` / ``--collective-margin`` say otherwise.

``--long T`` instead measures the cost of the segregation study's long-time protocol
(experiments/segregation.toml ``[long]``: K = 40, x = 0.15 for both species, L = 20, the
mixed block rho^s = 0.3, rho^b = 0.15 on the lowest 12 planes) run to time T with
``--replicas`` replicas on one worker: events, wall time, the scaled bonds and the run's own
scaling-error estimate.

    python benchmarks/bench_bidisperse_scaling.py --long 1e12 --replicas 4
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import kinetic
from kinetic import BondScaling, Model, centre_of_mass, segregation_index, simulate_kmc


def start(model: Model, capacity: int) -> np.ndarray:
    """The segregation study's smoke start: a mixed block on the lowest 30 % of the planes."""
    rho = np.zeros((2, model.n_planes))
    fill = round(0.3 * model.n_planes)
    rho[0, :fill], rho[1, :fill] = 0.3, 0.1
    return kinetic.counts_from_density(model, rho, capacity=capacity)


def late_means(model: Model, run, late: np.ndarray) -> dict[str, np.ndarray]:
    """Per replica: the observables averaged over the late observation times."""
    density = run.replicas[:, late]
    centre = centre_of_mass(model, density)
    values = {
        "segregation_index": segregation_index(model, density),
        "centre_small": centre[..., 0],
        "centre_big": centre[..., 1],
    }
    return {key: value.mean(axis=1) for key, value in values.items()}


def measure(
    x: float, capacity: int, replicas: int, t_end: float, t_late: float, seed: int, settings
):
    model = Model.bidisperse(30, x, alpha=2.0)
    counts = start(model, capacity)
    times = np.logspace(0, np.log10(t_end), 25)
    late = times >= t_late
    kw = dict(capacity=capacity, replicas=replicas, workers=1)
    t0 = time.perf_counter()
    exact = simulate_kmc(model, counts=counts, times=times, seed=seed, **kw)
    t1 = time.perf_counter()
    fast = simulate_kmc(
        model, counts=counts, times=times, seed=seed + 1, acceleration=settings, **kw
    )
    t2 = time.perf_counter()
    e, a = late_means(model, exact, late), late_means(model, fast, late)
    print(
        f"x = {x:g}, L = {capacity}, {replicas} replicas each, t in [{t_late:g}, {t_end:g}] "
        f"({late.sum()} times); events accelerated / exact = "
        f"{fast.stats['events'] / exact.stats['events']:.3f}, guard trips "
        f"{fast.stats['guard_trips']}, wall {t1 - t0:.1f} + {t2 - t1:.1f} s",
        flush=True,
    )
    for key in e:
        difference = a[key].mean() - e[key].mean()
        sem = np.hypot(a[key].std(ddof=1), e[key].std(ddof=1)) / np.sqrt(replicas)
        print(
            f"  {key:18s} exact {e[key].mean():8.4f}  accelerated {a[key].mean():8.4f}  "
            f"difference {difference:+.4f} +- {sem:.4f} (z = {difference / sem:+.2f})  "
            f"L x difference {capacity * difference:+.3f} +- {capacity * sem:.3f}",
            flush=True,
        )


def long_cost(t_end: float, replicas: int, seed: int, settings) -> None:
    """Events and wall time of the segregation study's accelerated long-time run to t_end."""
    model = Model.bidisperse(40, 0.15, alpha=2.0)
    capacity = 20
    rho = np.zeros((2, model.n_planes))
    rho[0, :12], rho[1, :12] = 0.3, 0.15
    counts = kinetic.counts_from_density(model, rho, capacity=capacity)
    times = np.logspace(-1, 12, 27)
    times = times[times <= t_end * (1 + 1e-12)]
    t0 = time.perf_counter()
    run = simulate_kmc(model, counts=counts, times=times, capacity=capacity, replicas=replicas,
                       seed=seed, workers=1, acceleration=settings)  # fmt: skip
    wall = time.perf_counter() - t0
    index = segregation_index(model, run.replicas)
    print(
        f"long protocol to t = {times[-1]:.3g}, {replicas} replicas: {run.stats['events']} "
        f"events ({run.stats['events'] / replicas:.4g} per replica), wall {wall:.1f} s, guard "
        f"trips {run.stats['guard_trips']}, final index {index[:, -1].mean():.4f} +- "
        f"{index[:, -1].std(ddof=1) / np.sqrt(replicas):.4f}, scaled bonds (median over "
        f"replicas) at the last time {run.stats['scaled_bonds'][-1]:.1f}; estimated scaling "
        f"error: largest {np.nanmax(run.stats['scaling_error']):.4f} (tolerance "
        f"{settings.tolerance:g})",
        flush=True,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--x", type=float, default=0.5)
    parser.add_argument("--capacity", type=int, action="append")
    parser.add_argument("--replicas", type=int, default=32)
    parser.add_argument("--t-end", type=float, default=1e6)
    parser.add_argument("--t-late", type=float, default=1e5)
    parser.add_argument("--seed", type=int, default=2026)
    parser.add_argument("--long", type=float, default=None, metavar="T")
    parser.add_argument("--margin", type=float, default=100.0)
    parser.add_argument("--collective-margin", type=float, default=400.0)
    args = parser.parse_args()
    settings = BondScaling(margin=args.margin, collective_margin=args.collective_margin)
    if args.long is not None:
        long_cost(args.long, args.replicas, args.seed, settings)
        return
    for capacity in args.capacity or [10, 20, 40]:
        measure(args.x, capacity, args.replicas, args.t_end, args.t_late, args.seed, settings)


if __name__ == "__main__":
    main()
