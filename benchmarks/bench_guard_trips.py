"""How often does bond scaling's guard restart the clock, at equilibrium and in a transient?

Bond scaling keeps the chain's exact finite-L stationary law at every stage: the factors
depend only on what a hop across the bond cannot change and on the run's age. The guard
(``BondScaling.guard_imbalance``, ``guard_firings``) restarts the age when a scaled bond
carries a net flow; the restart time depends on the hops so far, so a run in which the guard
trips has factors that depend on its own history, and the exactness argument holds only while
``stats["guard_trips"]`` is 0. This script counts the trips per replica at the defaults:

- ``equilibrium``: the column starts at its stationary profile (whole grains,
  ``kinetic.stationary_profile`` at the same mass), so it is in equilibrium up to O(1/sqrt(L))
  fluctuations from t = 0 on;
- ``transient``: a uniform start (M / K on every plane), the usual compaction run.

Each row: x, start, replicas, the trips summed over replicas and per replica, the stages per
replica and the events per replica, for K = 40, L = 200, M = 15, to t = 1e7 (the cost grows
with x: at x = 0.5 a replica makes 1.7e7 events; on a loaded 2-core machine x = 0.1 and 0.3
took about a minute each, x = 0.5 fourteen). Usage::

    python benchmarks/bench_guard_trips.py [--replicas 16] [--t-end 1e7] [--xs 0.1 0.3 0.5]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from kinetic import Model, counts_from_density, simulate_kmc, stationary_profile


def run(x: float, start: str, replicas: int, t_end: float, capacity: int, seed: int) -> dict:
    model = Model.monodisperse(40, x)
    mass = 15.0
    if start == "equilibrium":
        rho = stationary_profile(model, mass)[0]
    else:
        rho = np.full(model.n_planes, mass / model.n_planes)
    counts = counts_from_density(model, rho, capacity=capacity)
    times = np.logspace(0, np.log10(t_end), 9)
    begin = time.perf_counter()
    traj = simulate_kmc(
        model, counts / capacity, times, capacity=capacity, replicas=replicas,
        seed=seed, acceleration="bond-scaling", workers=1,
    )  # fmt: skip
    wall = time.perf_counter() - begin
    trips, stages, events = (traj.stats[k] for k in ("guard_trips", "stages", "events"))
    return {
        "x": x, "start": start, "replicas": replicas, "trips": trips,
        "trips_per_replica": trips / replicas, "stages_per_replica": stages / replicas,
        "events_per_replica": events / replicas, "wall_s": wall,
    }  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--replicas", type=int, default=16)
    parser.add_argument("--t-end", type=float, default=1e7)
    parser.add_argument("--capacity", type=int, default=200)
    parser.add_argument("--xs", type=float, nargs="+", default=[0.1, 0.3, 0.5])
    parser.add_argument("--seed", type=int, default=2026)
    args = parser.parse_args()
    print(f"K = 40, L = {args.capacity}, M = 15, to t = {args.t_end:g}, defaults of BondScaling")
    print("x     start        replicas  trips  per replica  stages/replica  events/replica  wall s")
    for x in args.xs:
        for start in ("equilibrium", "transient"):
            r = run(x, start, args.replicas, args.t_end, args.capacity, args.seed)
            print(
                f"{r['x']:<5g} {r['start']:<12} {r['replicas']:>8} {r['trips']:>6} "
                f"{r['trips_per_replica']:>12.3f} {r['stages_per_replica']:>15.1f} "
                f"{r['events_per_replica']:>15.3g} {r['wall_s']:>7.1f}"
            )


if __name__ == "__main__":
    main()
