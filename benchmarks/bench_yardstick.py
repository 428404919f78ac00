"""The tree kernel against a yardstick: a minimal Numba kernel of the same chain.

The yardstick (:func:`yardstick_advance`, about 50 lines) is written from the chain's
definition in docs/physics.md ("The particle model behind the equations"), not from the
package's kernel: one species, every grain a rate-1 clock, so plane j's hop rates are

    up:   n_j p_up g(n_{j+1}/L)        down:   n_j p_down g(n_{j-1}/L)

(no hop through the floor or the lid; ``g`` tabulated over n = 0..L, zero where the target is
full).  It caches both rates of every plane, keeps the planes' totals in the leaves of a
binary sum tree, selects a plane by descending the tree and a direction by one comparison,
and after a hop recomputes the rates of the planes within one bond of source and target and
their ancestors.  Nothing else: no tracking, no species loop, no scaling, no round-off
guards.  It draws its random numbers as the package does (exponential waiting time, then one
uniform for the channel), so with the same seed it runs the same events: the benchmark checks
that, which also makes the yardstick an independent check of the package's chain.

The figures are events per second of one replica on the same problem (K planes, L sites,
gravity ratio x, grains on the lowest 60 % of the column at a density), four ways:

* ``yardstick``: the kernel below;
* ``exact``: the package's rejection-free kernel ``advance_tree`` with ``scaling=None`` (what
  ``simulate_kmc(..., algorithm="tree")`` runs without acceleration);
* ``scaled``: the same kernel's bond-scaling specialisation with every bond scaled by exactly
  1/2 (every rate halves exactly: the same events at half speed, run to twice the time), so
  every hop recomputes both neighbouring factors and counts for the guard - the worst case of
  the bookkeeping;
* ``unscaled stage``: the bond-scaling specialisation in a stage that scales no bond
  (``allow = inf``, factors 1), whose bonds the bookkeeping skips.

They run in the same process, alternating (the order rotates every repeat), each from the
same initial state for the same events.  The table gives the median events/s of the repeats
by wall time and by the thread's CPU time (on a shared machine the CPU time is the steadier),
and the median over repeats of each kernel's ratio to ``exact`` in that repeat, with the load
average at the start and end.

    python benchmarks/bench_yardstick.py                 # K = 100, L = 1000, x = 0.5
    python benchmarks/bench_yardstick.py --repeats 9 --events 5e6 --density 0.8
    python benchmarks/bench_yardstick.py --old /tmp/old_kmc.py    # against an older kernel
    python benchmarks/bench_yardstick.py --markdown               # the table as markdown
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import platform
import sys
import time

import numpy as np
from _table import print_table
from numba import njit

import kinetic
from kinetic._kernels import kmc as kmc_kernels
from kinetic.rates import rate_tables


# ------------------------------------------------------------------ the yardstick
@njit(cache=True, nogil=True)
def yardstick_advance(n, g, p_up, t, t_stop, rng):
    """Run the one-species chain (``n`` grains per plane, changed in place, ``g`` the
    mobility table over 0..L, ``p_up`` the up probability) from t to t_stop; returns the
    number of hops."""
    k = n.size
    p_down = 1.0 - p_up
    leaves = 1
    while leaves < k:
        leaves *= 2
    tree = np.zeros(2 * leaves)  # leaves + j: plane j's total; node: sum of its children
    up = np.zeros(k)
    down = np.zeros(k)
    for j in range(k):
        up[j] = n[j] * p_up * g[n[j + 1]] if j + 1 < k else 0.0
        down[j] = n[j] * p_down * g[n[j - 1]] if j > 0 else 0.0
        tree[leaves + j] = up[j] + down[j]
    for node in range(leaves - 1, 0, -1):
        tree[node] = tree[2 * node] + tree[2 * node + 1]
    events = 0
    while True:
        total = tree[1]
        if total <= 0.0:
            return events
        t += rng.standard_exponential() / total
        if t >= t_stop:
            return events
        r = rng.random() * total
        node = 1
        while node < leaves:  # descend: left child if r below its sum, else right
            left = tree[2 * node]
            right = r >= left
            r -= left * right
            node = 2 * node + right
        j = node - leaves
        target = j + 1 if r < up[j] else j - 1
        n[j] -= 1
        n[target] += 1
        events += 1
        low = max(min(j, target) - 1, 0)  # the planes whose rates the hop changed
        high = min(max(j, target) + 1, k - 1)
        for p in range(low, high + 1):
            up[p] = n[p] * p_up * g[n[p + 1]] if p + 1 < k else 0.0
            down[p] = n[p] * p_down * g[n[p - 1]] if p > 0 else 0.0
            tree[leaves + p] = up[p] + down[p]
        low = (leaves + low) >> 1
        high = (leaves + high) >> 1
        while low >= 1:  # their ancestors, level by level
            for node in range(low, high + 1):
                tree[node] = tree[2 * node] + tree[2 * node + 1]
            low >>= 1
            high >>= 1


# ------------------------------------------------------------------ the package's kernel
def _package_run(counts0, tables, p_up, t_end, seed, scaled=None, kernels=kmc_kernels):
    """One run of the package's tree kernel; returns (events, wall s, cpu s, final counts).

    ``scaled``: None (the exact chain), ``"half"`` (every bond scaled by exactly 1/2: stage
    table ``sigma = 1/2``, ``allow = 1``; every rate halves exactly, so the chain is the exact
    one at half speed, run to twice the time: the same events, with every factor recomputed
    after every hop - the worst case of the bookkeeping) or ``"none"`` (a stage that scales no
    bond: ``allow = inf``, factors 1).  The guard never trips (imbalance fraction 1).
    """
    n_planes = counts0.shape[0]
    counts = counts0.copy()
    occ = counts @ tables.sizes
    state = kernels.State(counts, occ)
    pu = np.array([p_up])
    rates = kernels.Rates(tables.act, tables.mob, tables.sizes, pu, 1.0 - pu)
    tree = np.zeros(2 * (1 << max(1, int(np.ceil(np.log2(n_planes))))))
    members = np.zeros((1, 1, 1), dtype=np.int32)
    scaling = None
    if scaled is not None:
        capacity = tables.act.shape[1] - 1
        half = scaled == "half"
        sigma = np.full((1, 2 * capacity + 1), 0.5 if half else 1.0)
        allow = np.full(n_planes - 1, 1.0 if half else np.inf)
        bond = np.ones(n_planes - 1)
        kernels.set_bond_factors(bond, counts, occ, sigma, allow)
        fires = np.zeros((2, n_planes - 1), dtype=np.int64)
        # a third entry 0 for kernels older than this benchmark (then a "held fixed" flag)
        scaling = kernels.Scaling(bond, sigma, fires, np.array([1.0, 1.0, 0.0]), allow)
        if half:
            t_end *= 2.0
    rng = np.random.default_rng(seed)
    wall, cpu = time.perf_counter(), time.thread_time()
    _, events, _ = kernels.advance_tree(
        state, rates, tree, 0.0, t_end, 1 << 62, rng, False, members, scaling
    )
    return events, time.perf_counter() - wall, time.thread_time() - cpu, counts[:, 0]


def _yardstick_run(counts0, tables, p_up, t_end, seed):
    n = counts0[:, 0].copy()
    rng = np.random.default_rng(seed)
    wall, cpu = time.perf_counter(), time.thread_time()
    events = yardstick_advance(n, tables.mob[0], p_up, 0.0, t_end, rng)
    return events, time.perf_counter() - wall, time.thread_time() - cpu, n


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--planes", type=int, default=100, help="K (default 100)")
    parser.add_argument("--capacity", type=int, default=1000, help="L (default 1000)")
    parser.add_argument("--x", type=float, default=0.5, help="gravity ratio (default 0.5)")
    parser.add_argument("--alpha", type=float, default=1.0, help="frustration (default 1)")
    parser.add_argument("--density", type=float, default=0.3, help="of the lowest 60 %%")
    parser.add_argument("--events", type=float, default=3e6, help="per run (about)")
    parser.add_argument("--repeats", type=int, default=9, help="runs of each (median)")
    parser.add_argument(
        "--old",
        help="also time another version of kinetic/_kernels/kmc.py (a file, e.g. from "
        "`git show REV:kinetic/_kernels/kmc.py > /tmp/old_kmc.py`): rows 'old exact', "
        "'old scaled'",
    )
    parser.add_argument("--markdown", action="store_true", help="print a markdown table")
    args = parser.parse_args()
    model = kinetic.Model.monodisperse(args.planes, args.x, alpha=args.alpha)
    rho = np.zeros(args.planes)
    rho[: max(1, int(0.6 * args.planes))] = args.density
    tables = rate_tables(model, args.capacity)
    counts0 = np.ascontiguousarray(
        kinetic.counts_from_density(model, rho, capacity=args.capacity).T
    ).astype(np.int64)
    p_up = args.x / (1.0 + args.x)
    runs = {
        "yardstick": lambda t, seed: _yardstick_run(counts0, tables, p_up, t, seed),
        "exact": lambda t, seed: _package_run(counts0, tables, p_up, t, seed),
        "scaled": lambda t, seed: _package_run(counts0, tables, p_up, t, seed, "half"),
        "unscaled stage": lambda t, seed: _package_run(counts0, tables, p_up, t, seed, "none"),
    }
    if args.old:
        spec = importlib.util.spec_from_file_location("old_kmc", args.old)
        old = importlib.util.module_from_spec(spec)
        sys.modules["old_kmc"] = old  # Numba's cache finds a kernel's module by its name
        spec.loader.exec_module(old)
        runs["old exact"] = lambda t, seed: _package_run(
            counts0, tables, p_up, t, seed, kernels=old
        )
        runs["old scaled"] = lambda t, seed: _package_run(
            counts0, tables, p_up, t, seed, "half", kernels=old
        )
    names = list(runs)
    for name in names:  # compile outside the timings
        runs[name](1e-3, 0)
    pilot = runs["exact"](1.0, 0)[0]
    t_end = args.events / max(pilot, 1)
    # the same chain four ways: the same seed gives the same events and the same final state
    check = [runs[name](t_end / 10, 99) for name in names]
    same = all(c[0] == check[0][0] and np.array_equal(c[3], check[0][3]) for c in check)
    load0 = os.getloadavg()
    wall = {name: [] for name in names}
    cpu = {name: [] for name in names}
    for r in range(args.repeats):
        order = names[r % len(names) :] + names[: r % len(names)]
        for name in order:
            events, seconds, thread_seconds, _ = runs[name](t_end, r + 1)
            wall[name].append(events / seconds)
            cpu[name].append(events / thread_seconds)
    load1 = os.getloadavg()
    print(
        f"# {platform.machine()}, python {platform.python_version()}; K = {args.planes}, "
        f"L = {args.capacity}, x = {args.x}, alpha = {args.alpha}, density {args.density} on "
        f"the lowest 60 %, ~{args.events:.0e} events per run, median of {args.repeats} "
        f"alternating runs; load average {load0[0]:.2f} -> {load1[0]:.2f}; same events and "
        f"final state for one seed: {same}"
    )
    rows = []
    for name in names:
        # the ratio is the median of the per-repeat ratios: one repeat runs all under one load
        ratio = np.median(np.array(wall[name]) / np.array(wall["exact"]))
        ratio_cpu = np.median(np.array(cpu[name]) / np.array(cpu["exact"]))
        rows.append([
            name, f"{np.median(wall[name]):.4e}", f"{np.median(cpu[name]):.4e}", f"{ratio:.3f}",
            f"{ratio_cpu:.3f}",
        ])  # fmt: skip
    header = ("kernel", "events/s", "(cpu time)", "/ exact", "(cpu)")
    print_table(header, rows, args.markdown)


if __name__ == "__main__":
    main()
