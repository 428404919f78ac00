"""How far the KMC reaches: exact against bond-scaling acceleration, and the accuracy it keeps.

The column of the long-run issue: K = 40 planes, M = 15 (uniform start rho = 0.375), alpha = 1.
Five parts, each printing a table (``--quick`` shrinks them):

0. the exact chain alone: the physical time one replica reaches in a fixed wall-clock budget
   (``--budget``, as in part 1), and its events per unit time at x = 0.1, L = 1000 between
   t = 1e4 and 1e5;
1. reach: for x = 0.3, 0.18, 0.1 and L = 100, 1000, the physical time one replica of the exact
   chain reaches in a fixed wall-clock budget, against the accelerated chain run to t = 1e12
   (median wall time of several one-replica runs, one core), and the accelerated ensemble's
   1 - <rho_0..9> against the ODE: at the last time, and the worst |relative deviation| and
   |z| over [1e6, 1e12].  ``bias`` is the exact chain's own finite-L deviation from the ODE,
   estimated by Richardson extrapolation (ensembles at L and L/2: bias(L) = m(L/2) - m(L)),
   and ``z(R)`` the z-score of the extrapolated mean 2 m(L) - m(L/2) against the ODE.
2. accuracy against events at L = 1000, x = 0.1 and 0.18: BondScaling over its margin, and a
   rebuild of the issue's prototype rule (stages of 2e4 events; a bond balanced within 20 %
   over a stage scaled to fire about ``target`` times per stage, an unbalanced one restored
   x10, a rarely firing scaled one raised x2) over its target.  The error is the mean over
   [1e6, 1e12] of |m - m_ref| / m_ref, where m_ref is the accelerated chain at margin 1000
   (whose agreement with the exact chain and the ODE parts 1 and 3 and the tests show):
   against the ODE itself the finite-L bias (0.5-0.9 % over [1e6, 1e12] here:
   ``benchmarks/finite_l_bias.py``) would hide the method's error.
3. a big column: K = 80, L = 1e4, x = 0.05 to t = 1e14, wall time per replica and the
   deviation from the ODE at t = 1e8, 1e11, 1e14.
4. events per second of the exact chain (``acceleration=None``) and of the accelerated one
   (default ``BondScaling``) on the same column, each run for about the same events: the
   cost of the scaling's bookkeeping per event, in a real run (``benchmarks/bench_yardstick.py``
   times the kernel's two specialisations on the same events).

    python benchmarks/bench_reach.py            # all parts (about 40 minutes on 2 cores)
    python benchmarks/bench_reach.py --quick    # smaller ensembles (a few minutes)
    python benchmarks/bench_reach.py --quick --budget 10 --parts 013   # the README's table
"""

from __future__ import annotations

import argparse
import platform
import time
import warnings

import numpy as np
from _table import format_table, print_table

import kinetic
from kinetic import BondScaling, Model, simulate_kmc, solve_master
from kinetic._kernels import kmc as kmc_kernels
from kinetic.rates import rate_tables

K, M = 40, 15
T_END = 1e12


def column(x: float, capacity: int, n_planes: int = K) -> tuple[Model, np.ndarray]:
    model = Model.monodisperse(n_planes, x, alpha=1.0)
    return model, kinetic.counts_from_density(
        model, np.full(n_planes, M / n_planes), capacity=capacity
    )


def lowest(density: np.ndarray) -> np.ndarray:
    """1 - <rho_0..9> over the last axes (species, planes)."""
    return 1.0 - density[..., 0, :10].mean(axis=-1)


def ode_lowest(model, counts, capacity, times) -> np.ndarray:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the uniform start fills the top plane
        ode = solve_master(model, counts / capacity, times, rtol=1e-8, atol=1e-12)
    return lowest(ode.density)


def ensemble(model, counts, capacity, times, replicas, seed, acceleration):
    run = simulate_kmc(model, counts=counts, times=times, capacity=capacity, replicas=replicas,
                       seed=seed, acceleration=acceleration)  # fmt: skip
    values = lowest(run.replicas)
    return values.mean(axis=0), kinetic.standard_error(values), run


def one_replica_wall(model, counts, capacity, times, acceleration, repeats):
    walls, events = [], []
    for r in range(repeats):
        run = simulate_kmc(model, counts=counts, times=times, capacity=capacity, seed=100 + r,
                           workers=1, acceleration=acceleration)  # fmt: skip
        walls.append(run.stats["wall_time"])
        events.append(run.stats["events"])
    return float(np.median(walls)), float(np.median(events))


# ------------------------------------------------------------------ the prototype
def prototype_run(model, counts0, times, capacity, seed, target, stage_events=20_000):
    """The prototype rule, on the package's tree kernel with factors held fixed per stage.

    The kernel's factor of bond k is ``min(1, allow[k] max_i sigma[i, U])``; with ``sigma = 1``
    it is ``allow[k]`` (at most 1) for every bond holding a grain, whatever its state: the
    rule's own factors, passed as ``allow``, stay fixed through a kernel call.
    """
    tables = rate_tables(model, capacity)
    counts = np.ascontiguousarray(counts0.T).astype(np.int64)
    occ = counts @ tables.sizes
    n_planes = model.n_planes
    p_up, p_down = model.x / (1 + model.x), 1 / (1 + model.x)
    tree = np.zeros(2 * (1 << max(1, int(np.ceil(np.log2(n_planes))))))
    members = np.zeros((1, 1, 1), dtype=np.int32)
    factor = np.ones(n_planes - 1)  # the rule's factors
    bond = np.ones(n_planes - 1)  # the kernel's: factor, and 1 on an empty bond (no hop)
    sigma = np.ones((1, 2 * capacity + 1))
    fires = np.zeros((2, n_planes - 1), dtype=np.int64)
    # guard[0] = 2 never trips
    scaling = kmc_kernels.Scaling(bond, sigma, fires, np.array([2.0, 1.0]), factor)
    state = kmc_kernels.State(counts, occ)
    rates = kmc_kernels.Rates(tables.act, tables.mob, tables.sizes, p_up, p_down)
    rng = np.random.Generator(np.random.PCG64(seed))
    t, events, in_stage = 0.0, 0, 0
    out = np.zeros((len(times), model.n_species, n_planes))
    for i, t_obs in enumerate(times):
        while t < t_obs:
            kmc_kernels.set_bond_factors(bond, counts, occ, sigma, factor)
            t, moved, _ = kmc_kernels.advance_tree(
                state, rates, tree, t, t_obs, stage_events - in_stage, rng, False, members, scaling
            )
            events += moved
            in_stage += moved
            if in_stage >= stage_events:
                n = fires[0] + fires[1]
                rare = n < target / 2
                balanced = np.abs(fires[0] - fires[1]) <= 0.2 * n
                scaled = factor < 1.0
                new = factor.copy()
                down = balanced & ~rare & (n > target)
                new[down] = factor[down] * target / n[down]
                up = scaled & ~balanced & ~rare
                new[up] = np.minimum(1.0, 10 * factor[up])
                raise2 = scaled & rare
                new[raise2] = np.minimum(1.0, 2 * factor[raise2])
                factor[:] = new
                fires[:] = 0
                in_stage = 0
        out[i] = counts.T / capacity
    return out, events


# ------------------------------------------------------------------ the parts
def reach_table(
    quick: bool, replicas: int | None = None, budget: float | None = None,
    xs=(0.3, 0.18, 0.1), acceleration="bond-scaling",
) -> None:  # fmt: skip
    budget = budget or (2.0 if quick else 10.0)
    replicas = replicas or (16 if quick else 32)
    repeats = 3 if quick else 5
    times = np.logspace(6, 12, 13)
    print(
        f"\n## 1. reach: exact for {budget:g} s of wall time vs accelerated to t = 1e12 (one "
        f"replica, one core, median of {repeats}); accuracy with {replicas} replicas"
    )
    header = (
        "x", "L", f"exact: t reached in {budget:g} s", "accel: wall s to 1e12", "events",
        "t/s", "rel. dev. @1e12", "worst rel. dev.", "worst \\|z\\|", "bias (Richardson)",
        "\\|z\\| extrapolated", "guard trips",
    )  # fmt: skip
    print(format_table(header, [], markdown=True), flush=True)  # then a row per case
    for x in xs:
        for capacity in (100, 1000):
            model, counts = column(x, capacity)
            t_exact = _time_reached(model, counts, capacity, budget)
            wall, events = one_replica_wall(
                model, counts, capacity, [1.0, T_END], acceleration, repeats
            )
            ode = ode_lowest(model, counts, capacity, times)
            mean, sem, run = ensemble(model, counts, capacity, times, replicas, 7, acceleration)
            half = capacity // 2
            _, counts_half = column(x, half)
            mean_h, sem_h, run_h = ensemble(model, counts_half, half, times, replicas, 8,
                                            acceleration)  # fmt: skip
            rel = mean / ode - 1.0
            z = (mean - ode) / sem
            z_richardson = (2 * mean - mean_h - ode) / np.hypot(2 * sem, sem_h)
            bias = np.mean((mean_h - mean) / ode)
            trips = run.stats["guard_trips"] + run_h.stats["guard_trips"]
            row = ([
                x, capacity, f"{t_exact:.2g}", f"{wall:.3g}", f"{events:.2g}",
                f"{T_END / wall:.2g}", f"{100 * rel[-1]:+.2f} %",
                f"{100 * rel[np.argmax(np.abs(rel))]:+.2f} %", f"{np.abs(z).max():.1f}",
                f"{100 * bias:+.2f} %", f"{np.abs(z_richardson).max():.1f}", trips,
            ])  # fmt: skip
            print("| " + " | ".join(str(c) for c in row) + " |", flush=True)


def exact_reach(quick: bool, budget: float | None = None, xs=(0.3, 0.18, 0.1)) -> None:
    """Part 0: the exact chain alone - how far one replica gets in the budget, and its events
    per unit time at x = 0.1, L = 1000 between t = 1e4 and 1e5 (the surface's back-and-forth)."""
    budget = budget or (2.0 if quick else 10.0)
    print(f"\n## 0. the exact chain: t reached in {budget:g} s (one replica, one core)")
    rows = []
    for x in xs:
        for capacity in (100, 1000):
            model, counts = column(x, capacity)
            t_exact = _time_reached(model, counts, capacity, budget)
            rows.append([x, capacity, f"{t_exact:.2g}", f"{t_exact / budget:.2g}"])
    print_table(("x", "L", f"t reached in {budget:g} s", "t/s"), rows, markdown=True)
    model, counts = column(0.1, 1000)
    # the same seed runs the same path: the run to 1e4 is the first part of the run to 1e5
    events = [
        simulate_kmc(model, counts=counts, times=t, capacity=1000, seed=3, workers=1).stats[
            "events"
        ]
        for t in ([1e4], [1e4, 1e5])
    ]
    print(f"# x = 0.1, L = 1000, one exact replica: {events[0]:.3g} events to t = 1e4, "
          f"{events[1]:.3g} to 1e5: {(events[1] - events[0]) / 9e4:.0f} events per time unit "
          "for the whole column in between")  # fmt: skip


def _time_reached(model, counts, capacity, budget) -> float:
    """Physical time one exact replica reaches in ``budget`` seconds (observed densely)."""
    times = np.logspace(-2, 12, 141)
    run = simulate_kmc(model, counts=counts, times=times, capacity=capacity, seed=2, workers=1,
                       max_wall_time=budget)  # fmt: skip
    # a stopped run keeps every requested row (NaN after the last reached): ``observed``
    return float(run.times[run.observed - 1]) if run.observed else 0.0


def accuracy_curve(quick: bool, xs=(0.1, 0.18)) -> None:
    replicas = 16 if quick else 64
    capacity = 1000
    times = np.logspace(6, 12, 13)
    margins = (10.0, 30.0, 100.0) if quick else (5.0, 10.0, 20.0, 50.0, 100.0, 300.0)
    # target x (bonds = 39) must stay below the 2e4-event stage, or the prototype scales
    # nothing and runs at the exact chain's speed (it would not reach 1e12 for hours)
    targets = (30.0, 300.0) if quick else (30.0, 100.0, 300.0, 1000.0)
    print(f"\n## 2. accuracy against events, L = {capacity}, {replicas} replicas per point; "
          "error = mean over [1e6, 1e12] of |m/m_ref - 1|, m_ref = margin 1000")  # fmt: skip
    for x in xs:
        model, counts = column(x, capacity)
        ref, ref_sem, _ = ensemble(model, counts, capacity, times, replicas, 11,
                                   BondScaling(margin=1000.0))  # fmt: skip
        noise = np.mean(ref_sem / ref) * np.sqrt(2)
        print(f"x = {x}: noise level of one point ~ {noise:.4f}")
        print(f"  {'method':>26} {'events/replica':>14} {'error':>8} {'s/replica':>9}")
        for margin in margins:
            start = time.perf_counter()
            mean, _, run = ensemble(model, counts, capacity, times, replicas, 12,
                                    BondScaling(margin=margin))  # fmt: skip
            wall = (time.perf_counter() - start) * run.stats["workers"] / replicas
            error = np.mean(np.abs(mean / ref - 1.0))
            events = run.stats["events"] / replicas
            label = f"bond scaling, margin {margin:g}"
            print(f"  {label:>26} {events:>14.3g} {error:>8.4f} {wall:>9.3f}")
        for target in targets:
            start = time.perf_counter()
            results = [prototype_run(model, counts, times, capacity, 500 + r, target)
                       for r in range(replicas)]  # fmt: skip
            wall = (time.perf_counter() - start) / replicas
            mean = np.mean([lowest(r[0]) for r in results], axis=0)
            events = np.mean([r[1] for r in results])
            error = np.mean(np.abs(mean / ref - 1.0))
            print(f"  {f'prototype, target {target:g}':>26} {events:>14.3g} {error:>8.4f} "
                  f"{wall:>9.3f}", flush=True)  # fmt: skip


def big_column(quick: bool, acceleration="bond-scaling") -> None:
    capacity, x = 10_000, 0.05
    model, counts = column(x, capacity, n_planes=80)
    times = np.array([1e8, 1e11, 1e14])
    replicas = 2
    print(f"\n## 3. big column: K = 80, L = {capacity}, x = {x}, to t = 1e14, "
          f"{replicas} replicas on {replicas} threads")  # fmt: skip
    ode = ode_lowest(model, counts, capacity, times)
    mean, sem, run = ensemble(model, counts, capacity, times, replicas, 21, acceleration)
    per_replica = run.stats["wall_time"] * run.stats["workers"] / replicas
    deviation = np.round(mean / ode - 1.0, 4).tolist()
    print(
        f"  events/replica {run.stats['events'] / replicas:.3g}, wall per replica (one core) "
        f"{per_replica:.2f} s; relative deviation from the ODE at t = 1e8, 1e11, 1e14: "
        f"{deviation} (one sem: {np.round(sem / ode, 4).tolist()})"
    )


def exact_cost(quick: bool) -> None:
    repeats = 3 if quick else 7
    print(f"\n## 4. events per second, exact against scaled (one replica, median of {repeats}, "
          "alternating; the scaled run to the time where it has done as many events)")  # fmt: skip
    for x, capacity in ((0.1, 1000), (0.5, 1000)):
        model, counts = column(x, capacity)
        t_end = 3e6 / (100.0 * capacity / 1000)
        # the scaled chain does fewer events per unit time: double its horizon until it does
        # as many as the exact one (its events/s includes the stage changes' own work)
        exact_events = simulate_kmc(model, counts=counts, times=[t_end], capacity=capacity, seed=0,
                                    workers=1).stats["events"]  # fmt: skip
        t_scaled = t_end
        while True:
            pilot = simulate_kmc(model, counts=counts, times=[t_scaled], capacity=capacity, seed=0,
                                 workers=1, acceleration="bond-scaling")  # fmt: skip
            if pilot.stats["events"] >= exact_events or t_scaled > 1e12:
                break
            t_scaled *= 2.0
        rates = {"None": [], "bond-scaling": []}
        cases = (("None", None, t_end), ("bond-scaling", "bond-scaling", t_scaled))
        for r in range(repeats):
            for label, acceleration, t_stop in cases if r % 2 == 0 else cases[::-1]:
                run = simulate_kmc(model, counts=counts, times=[t_stop], capacity=capacity, seed=r,
                                   workers=1, acceleration=acceleration)  # fmt: skip
                rates[label].append(run.stats["events_per_second"])
        none, scaled = (float(np.median(v)) for v in rates.values())
        ratio = float(np.median(np.array(rates["bond-scaling"]) / np.array(rates["None"])))
        print(
            f"  x = {x}, L = {capacity}: None {none:.3e}/s, bond-scaling {scaled:.3e}/s to "
            f"t = {t_scaled:.3g} ({pilot.stats['scaled_bonds'][-1]:.0f} of {K - 1} bonds "
            f"scaled at its end); scaled/exact {ratio:.2f} (median of the per-repeat ratios)"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smaller ensembles and grids")
    parser.add_argument("--parts", default="01234", help="which parts to run, e.g. 13")
    parser.add_argument("--accuracy-x", default="0.1,0.18", help="x values of part 2")
    parser.add_argument("--replicas", type=int, default=None, help="of part 1 (16 / 32)")
    parser.add_argument("--budget", type=float, default=None, help="part 1's exact s (2 / 10)")
    parser.add_argument("--xs", default="0.3,0.18,0.1", help="x values of parts 0 and 1")
    parser.add_argument("--per-bond", action="store_true",
                        help="parts 1, 3: the per-bond rule (collective=False)")  # fmt: skip
    args = parser.parse_args()
    xs = tuple(float(v) for v in args.accuracy_x.split(","))
    xs_reach = tuple(float(v) for v in args.xs.split(","))
    acceleration = BondScaling(collective=False) if args.per_bond else "bond-scaling"
    print(f"# acceleration: {acceleration}")
    print(f"# machine: {platform.machine()}, {platform.processor() or 'cpu'}, python "
          f"{platform.python_version()}, kinetic {kinetic.__version__}")  # fmt: skip
    model, counts = column(0.3, 50)
    for warm in (None, "bond-scaling"):  # compile outside the timings
        simulate_kmc(model, counts=counts, times=[1.0, 1e4], capacity=50, seed=0, acceleration=warm)
    prototype_run(model, counts, [1e4], 50, 0, 30.0)
    parts = {
        "0": exact_reach,
        "1": reach_table,
        "2": accuracy_curve,
        "3": big_column,
        "4": exact_cost,
    }
    for key in args.parts:
        if key == "0":
            exact_reach(args.quick, args.budget, xs_reach)
        elif key == "1":
            reach_table(args.quick, args.replicas, args.budget, xs_reach, acceleration)
        elif key == "3":
            big_column(args.quick, acceleration)
        elif key == "2":
            accuracy_curve(args.quick, xs)
        else:
            parts[key](args.quick)


if __name__ == "__main__":
    main()
