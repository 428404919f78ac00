"""Composition-rejection (CR) SSA for the KMC particle chain, measured against the sum tree.

Prototype for the issue "add an O(1) composition-rejection variant if it pays at large K -
measure".  :func:`advance_cr` simulates exactly the chain of ``kinetic._kernels.kmc.advance_tree``
(same rate tables from ``kinetic.kmc._tables``, same per-plane rates from ``_plane_rate``, same
channel order inside a plane) with the composition-rejection method of Slepoy, Thompson &
Plimpton, J. Chem. Phys. 128, 205101 (2008):

* every plane with a positive total exit rate r_j sits in one group g, the power-of-two bin
  ``[2^g r_min, 2^(g+1) r_min)`` (``r_min`` a power of two below any positive plane rate the
  tables allow, so g = frexp exponent of r_j - e_lo); planes with zero rate are in no group;
* a group is selected by a linear search over the group sums, from the highest non-empty group
  down (the heaviest groups first, so the expected number of steps stays small);
* a plane in the group is selected by rejection: a uniform member, accepted with probability
  ``r_j / 2^(g+1) r_min`` (>= 1/2); one uniform gives both the member (integer part of u n) and
  the acceptance test (its fractional part), and, given acceptance, ``frac * 2^(g+1) r_min`` is
  uniform on [0, r_j) and picks the channel by the same linear scan as ``advance_tree``;
* after a move the (up to 4) planes within one bond of source and target get their rates
  recomputed from the integer state and move between groups by O(1) swap-removal (member lists
  with position indices); group sums and the total are updated incrementally and re-summed
  exactly every ``RESUM_EVENTS`` events and at the start of every call.

    python benchmarks/cr_prototype.py            # validation + full table (a few minutes)
    python benchmarks/cr_prototype.py --quick    # fewer replicas and repeats

Timings are kernel-only (the kernels are called directly, as ``_Replica._kernel`` calls
``advance_tree``), tree and CR interleaved in the same run, median of several runs.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import time

import numpy as np
from numba import njit

import kinetic
from kinetic._kernels.kmc import _plane_rate, advance_tree
from kinetic.kmc import _tables

RESUM_EVENTS = 1 << 16  # exact re-summation of the group sums against floating-point drift
CAPACITY = 1000
BENCH_EVENTS = 2_000_000
N_STATS = 6  # trials, group-search steps, re-sums, sum of occupied groups at re-sums, ...


# --------------------------------------------------------------------------------------------
# The CR kernel
# --------------------------------------------------------------------------------------------


def group_range(act, mob, p_up, p_down):
    """(e_lo, n_groups): plane rates r > 0 have frexp exponents e_lo .. e_lo + n_groups - 1.

    Every positive channel rate is at least min(act > 0) min(p > 0) min(mob > 0) and a plane
    rate is a sum of channel rates, so r_min = 2^(e_lo - 1) is below every positive plane rate;
    every plane rate is at most sum_i max(act_i) (p_up_i + p_down_i) max(mob_i).
    """
    lows, high = [], 0.0
    for i in range(act.shape[0]):
        a, m = act[i][act[i] > 0], mob[i][mob[i] > 0]
        p = np.array([p_up[i], p_down[i]])
        p = p[p > 0]
        if a.size and m.size and p.size:
            lows.append(a.min() * p.min() * m.min())
            high += a.max() * p.sum() * m.max()
    if not lows:
        return 0, 1
    e_lo = math.frexp(min(lows))[1]
    e_hi = math.frexp(high)[1]
    return e_lo, e_hi - e_lo + 1


class Workspace:
    """The CR state arrays (the analogue of ``tree`` for ``advance_tree``)."""

    def __init__(self, n_planes, act, mob, p_up, p_down):
        self.e_lo, n_groups = group_range(act, mob, p_up, p_down)
        self.rate = np.zeros(n_planes)  # r_j, an exact function of the integer state
        self.group_of = np.full(n_planes, -1, dtype=np.int64)  # -1: zero rate, in no group
        self.pos = np.zeros(n_planes, dtype=np.int64)  # index of j in its group's member list
        self.members = np.zeros((n_groups, n_planes), dtype=np.int32)
        self.gcount = np.zeros(n_groups, dtype=np.int64)
        self.gsum = np.zeros(n_groups)
        # upper[g] = 2^(g+1) r_min: the acceptance bound of group g
        self.upper = np.array([math.ldexp(1.0, g + self.e_lo) for g in range(n_groups)])
        self.stats = np.zeros(N_STATS, dtype=np.int64)

    def args(self):
        return (
            self.rate, self.group_of, self.pos, self.members, self.gcount, self.gsum,
            self.upper, self.e_lo, self.stats,
        )  # fmt: skip


@njit(cache=True, nogil=True, inline="always")
def _group(r, e_lo, n_groups):
    g = math.frexp(r)[1] - e_lo  # r in [2^(e-1), 2^e) = [2^g r_min, 2^(g+1) r_min)
    if g < 0 or g >= n_groups:
        raise ValueError("plane rate outside the group range of the tables")
    return g


@njit(cache=True, nogil=True, inline="always")
def _insert(j, g, r, group_of, pos, members, gcount, gsum):
    k = gcount[g]
    members[g, k] = j
    pos[j] = k
    gcount[g] = k + 1
    group_of[j] = g
    gsum[g] += r


@njit(cache=True, nogil=True, inline="always")
def _remove(j, g, r, group_of, pos, members, gcount, gsum):
    k = pos[j]
    last = gcount[g] - 1
    moved = members[g, last]
    members[g, k] = moved
    pos[moved] = k
    gcount[g] = last
    group_of[j] = -1
    if last == 0:
        gsum[g] = 0.0  # an empty group sums to exactly zero
    else:
        gsum[g] -= r


@njit(cache=True, nogil=True)
def _resum(rate, members, gcount, gsum):
    """Exact group sums from the member rates; returns (total, occupied groups)."""
    total = 0.0
    occupied = 0
    for g in range(gcount.size):
        s = 0.0
        for k in range(gcount[g]):
            s += rate[members[g, k]]
        gsum[g] = s
        total += s
        if gcount[g] > 0:
            occupied += 1
    return total, occupied


@njit(cache=True, nogil=True)
def build_groups(counts, occ, act, mob, p_up, p_down, rate, group_of, pos, members, gcount,
                 gsum, e_lo):  # fmt: skip
    """Fill the groups from scratch; returns (total rate, highest non-empty group)."""
    n_planes = counts.shape[0]
    n_groups = gcount.size
    gcount[:] = 0
    gsum[:] = 0.0
    g_hi = -1
    for j in range(n_planes):
        r = _plane_rate(j, counts, occ, act, mob, p_up, p_down)
        rate[j] = r
        group_of[j] = -1
        if r > 0.0:
            g = _group(r, e_lo, n_groups)
            _insert(j, g, r, group_of, pos, members, gcount, gsum)
            if g > g_hi:
                g_hi = g
    total, _ = _resum(rate, members, gcount, gsum)
    return total, g_hi


@njit(cache=True, nogil=True)
def advance_cr(
    counts,
    occ,
    act,
    mob,
    sizes,
    p_up,
    p_down,
    t,
    t_stop,
    max_events,
    rng,
    rate,
    group_of,
    pos,
    members,
    gcount,
    gsum,
    upper,
    e_lo,
    stats,
):
    """Run the chain from t towards t_stop by composition-rejection; returns (t, events).

    Same contract as ``advance_tree``: t = t_stop when the next waiting time crosses it, else
    the time of the last of ``max_events`` events.  ``stats`` accumulates (acceptance trials,
    group-search steps, re-summations, occupied groups summed over re-summations, groups in
    the search range summed over re-summations, largest relative drift of the total seen at a
    re-summation in units of 1e-18).
    """
    n_planes, n_species = counts.shape
    n_groups = gcount.size
    total, g_hi = build_groups(
        counts, occ, act, mob, p_up, p_down, rate, group_of, pos, members, gcount, gsum, e_lo
    )
    trials = 0
    steps = 0
    events = 0
    since_resum = 0
    while events < max_events:
        if g_hi < 0 or total <= 0.0:
            break
        dt = rng.standard_exponential() / total
        if t + dt >= t_stop:
            break
        t += dt
        # Composition: linear search over the group sums, heaviest (highest) group first.
        r = rng.random() * total
        g = g_hi
        chosen = -1
        while g >= 0:
            steps += 1
            if gcount[g] > 0:
                chosen = g
                s = gsum[g]
                if r < s:
                    break
                r -= s
            g -= 1
        g = chosen  # past the last group (round-off): the last non-empty one visited
        # Rejection: uniform member, accepted with probability rate / upper[g] >= 1/2.
        n = gcount[g]
        bound = upper[g]
        while True:
            trials += 1
            v = rng.random() * n
            k = int(v)
            if k >= n:
                k = n - 1
            j = members[g, k]
            r = (v - k) * bound  # given acceptance, uniform on [0, rate[j])
            if r < rate[j]:
                break
        # Scan the plane's channels: species-major, up before down (as advance_tree).
        species = -1
        target = -1
        last_i = -1
        last_target = -1
        for i in range(n_species):
            a = act[i, counts[j, i]]
            if a == 0.0:
                continue
            if j + 1 < n_planes:
                c = a * p_up[i] * mob[i, occ[j + 1]]
                if c > 0.0:
                    last_i, last_target = i, j + 1
                    if r < c:
                        species, target = i, j + 1
                        break
                    r -= c
            if j > 0:
                c = a * p_down[i] * mob[i, occ[j - 1]]
                if c > 0.0:
                    last_i, last_target = i, j - 1
                    if r < c:
                        species, target = i, j - 1
                        break
                    r -= c
        if species < 0:  # round-off in the scan: the last open channel of the plane
            species, target = last_i, last_target
        counts[j, species] -= 1
        counts[target, species] += 1
        occ[j] -= sizes[species]
        occ[target] += sizes[species]
        events += 1
        # O(1) update of the planes within one bond of source and target.
        low = max(min(j, target) - 1, 0)
        high = min(max(j, target) + 1, n_planes - 1)
        for plane in range(low, high + 1):
            new = _plane_rate(plane, counts, occ, act, mob, p_up, p_down)
            old = rate[plane]
            if new == old:
                continue
            og = group_of[plane]
            ng = -1
            if new > 0.0:
                ng = _group(new, e_lo, n_groups)
            if og == ng:
                gsum[og] += new - old
            else:
                if og >= 0:
                    _remove(plane, og, old, group_of, pos, members, gcount, gsum)
                if ng >= 0:
                    _insert(plane, ng, new, group_of, pos, members, gcount, gsum)
                    if ng > g_hi:
                        g_hi = ng
            rate[plane] = new
            total += new - old
        while g_hi >= 0 and gcount[g_hi] == 0:
            g_hi -= 1
        since_resum += 1
        if since_resum == RESUM_EVENTS:
            since_resum = 0
            exact, occupied = _resum(rate, members, gcount, gsum)
            if exact > 0.0:
                drift = int(abs(total - exact) / exact * 1e18)
                if drift > stats[5]:
                    stats[5] = drift
            total = exact
            stats[2] += 1
            stats[3] += occupied
            g_lo = g_hi
            for gg in range(g_hi, -1, -1):
                if gcount[gg] > 0:
                    g_lo = gg
            stats[4] += g_hi - g_lo + 1
    stats[0] += trials
    stats[1] += steps
    if events >= max_events:
        return t, events
    return t_stop, events


def run_cr(counts, occ, tables, p_up, p_down, t, t_stop, max_events, rng, work):
    """One kernel call, as ``_Replica._kernel`` would make it."""
    return advance_cr(
        counts, occ, tables.act, tables.mob, tables.sizes, p_up, p_down, t, t_stop, max_events,
        rng, *work.args(),
    )  # fmt: skip


def run_tree(counts, occ, tables, p_up, p_down, t, t_stop, max_events, rng, tree, members):
    return advance_tree(
        counts, occ, tables.act, tables.mob, tables.sizes, p_up, p_down, tree, t, t_stop,
        max_events, rng, False, members,
    )  # fmt: skip


def tree_array(n_planes):
    return np.zeros(2 * (1 << max(1, int(np.ceil(np.log2(n_planes))))))


def check_workspace(counts, occ, tables, p_up, p_down, work):
    """Invariants of the CR state against the integer state; returns the worst sum drift."""
    n_planes = counts.shape[0]
    rates = np.array(
        [
            _plane_rate.py_func(j, counts, occ, tables.act, tables.mob, p_up, p_down)
            for j in range(n_planes)
        ]
    )
    assert np.array_equal(rates, work.rate), "stored plane rates differ from the state"
    seen = np.zeros(n_planes, dtype=bool)
    worst = 0.0
    for g in range(work.gcount.size):
        planes = work.members[g, : work.gcount[g]]
        for k, j in enumerate(planes):
            assert work.group_of[j] == g and work.pos[j] == k and not seen[j]
            seen[j] = True
            assert work.upper[g] / 2 <= rates[j] < work.upper[g], "plane in the wrong group"
        exact = rates[planes].sum()
        if exact > 0:
            worst = max(worst, abs(work.gsum[g] - exact) / exact)
    assert np.array_equal(seen, rates > 0), "zero-rate planes in a group or positive ones missing"
    assert np.all(work.group_of[rates == 0] == -1)
    return worst


# --------------------------------------------------------------------------------------------
# Validation: same chain => same distribution
# --------------------------------------------------------------------------------------------


def _z_mean(a, b):
    se = np.sqrt(a.var(axis=0, ddof=1) / a.shape[0] + b.var(axis=0, ddof=1) / b.shape[0])
    diff = a.mean(axis=0) - b.mean(axis=0)
    return np.where(se > 0, diff / np.where(se > 0, se, 1), np.where(diff == 0, 0.0, np.inf))


def _z_var(a, b):
    def moments(x):
        n = x.shape[0]
        v = x.var(axis=0, ddof=1)
        m4 = ((x - x.mean(axis=0)) ** 4).mean(axis=0)
        return v, np.maximum(m4 - v**2 * (n - 3) / (n - 1), 0.0) / n

    va, sa = moments(a)
    vb, sb = moments(b)
    se = np.sqrt(sa + sb)
    diff = va - vb
    return np.where(se > 0, diff / np.where(se > 0, se, 1), np.where(diff == 0, 0.0, np.inf))


def validate(name, model, rho, times, replicas, capacity=20, seed=12345):
    tables = _tables(model, capacity)
    counts0 = kinetic.counts_from_density(model, rho, capacity)  # (S, K)
    tree = kinetic.simulate_kmc(
        model, counts0, times, capacity=capacity, replicas=replicas, seed=seed, algorithm="tree"
    )
    tree_counts = np.rint(tree.replicas * capacity).astype(np.int64)  # (R, T, S, K)
    xs = model.x
    p_up, p_down = xs / (1 + xs), 1 / (1 + xs)
    cr_counts = np.zeros_like(tree_counts)
    totals0 = counts0.sum(axis=1)
    conserved = True
    worst_drift = 0.0
    cr_events = 0
    for rep, child in enumerate(np.random.SeedSequence(seed + 1).spawn(replicas)):
        rng = np.random.Generator(np.random.PCG64(child))
        counts = np.ascontiguousarray(counts0.T).astype(np.int64)
        occ = counts @ tables.sizes
        work = Workspace(model.n_planes, tables.act, tables.mob, p_up, p_down)
        t = 0.0
        for index, t_obs in enumerate(times):
            while t < t_obs:
                t, moved = run_cr(counts, occ, tables, p_up, p_down, t, t_obs, 1 << 22, rng, work)
                cr_events += moved
            cr_counts[rep, index] = counts.T
            conserved &= bool(
                np.array_equal(counts.sum(axis=0), totals0)
                and np.all(counts >= 0)
                and np.array_equal(occ, counts @ tables.sizes)
                and np.all(occ <= capacity)
            )
        if rep < 50:  # the group structure after the last call matches the integer state
            worst_drift = max(worst_drift, check_workspace(counts, occ, tables, p_up, p_down, work))
    print(
        f"\n{name}: K = {model.n_planes}, L = {capacity}, {replicas} replicas each, "
        f"t = {list(times)}; events/replica tree {tree.stats['events'] / replicas:.0f}, "
        f"CR {cr_events / replicas:.0f}"
    )
    worst = 0.0
    for index, t_obs in enumerate(times):
        for s, sp in enumerate(model.species_names):
            a = tree_counts[:, index, s, :].astype(float)
            b = cr_counts[:, index, s, :].astype(float)
            zm, zv = _z_mean(b, a), _z_var(b, a)
            worst = max(worst, np.max(np.abs(zm)), np.max(np.abs(zv)))
            print(f"  t = {t_obs:<5g} {sp:>6} mean tree {np.array2string(a.mean(0), precision=2)}")
            print(f"  {'':>14} mean CR   {np.array2string(b.mean(0), precision=2)}")
            print(f"  {'':>14} z(mean)   {np.array2string(zm, precision=2, sign=' ')}")
            print(f"  {'':>14} z(var)    {np.array2string(zv, precision=2, sign=' ')}")
    ok = worst < 4 and conserved
    print(
        f"  max |z| = {worst:.2f} over {2 * len(times) * model.n_species * model.n_planes} tests; "
        f"integer conservation {'OK' if conserved else 'FAILED'}; group structure OK, "
        f"group-sum drift <= {worst_drift:.1e} -> {'PASS' if ok else 'FAIL'}"
    )
    return ok


# --------------------------------------------------------------------------------------------
# Throughput
# --------------------------------------------------------------------------------------------


def initial_state(model, density):
    """As benchmarks/bench_kmc.py: grains on the lowest 60% of planes at ``density``.

    ``density="ramp"`` instead fills them with a volume fraction falling linearly from 0.9 to
    0, a graded (sediment-like) profile whose plane rates spread over many groups.
    """
    rho = np.zeros((model.n_species, model.n_planes))
    filled = max(1, int(0.6 * model.n_planes))
    if density == "ramp":
        volume = np.zeros(model.n_planes)
        volume[:filled] = np.linspace(0.9, 0.0, filled, endpoint=False)
    else:
        volume = np.where(np.arange(model.n_planes) < filled, density, 0.0)
    if model.n_species == 1:
        rho[0] = volume
    else:  # equal volume of small and big grains
        rho[0] = volume / 2
        rho[1] = volume / 2 / model.sizes[1]
    return rho


def load():
    return "/".join(f"{x:.2f}" for x in os.getloadavg())


def bench(model, density, repeats, n_events):
    tables = _tables(model, CAPACITY)
    counts0 = np.ascontiguousarray(
        kinetic.counts_from_density(model, initial_state(model, density), CAPACITY).T
    ).astype(np.int64)
    xs = model.x
    p_up, p_down = xs / (1 + xs), 1 / (1 + xs)
    rate = {"tree": [], "cr": []}
    stats = np.zeros(N_STATS, dtype=np.int64)
    cr_events = 0
    n_groups = 0
    for rep in range(repeats):
        order = ("tree", "cr") if rep % 2 == 0 else ("cr", "tree")
        for algo in order:
            counts = counts0.copy()
            occ = counts @ tables.sizes
            rng = np.random.default_rng(rep)
            if algo == "tree":
                tree, members = tree_array(model.n_planes), np.zeros((1, 1, 1), dtype=np.int32)
                start = time.perf_counter()
                _, moved = run_tree(
                    counts, occ, tables, p_up, p_down, 0.0, np.inf, n_events, rng, tree, members
                )
            else:
                work = Workspace(model.n_planes, tables.act, tables.mob, p_up, p_down)
                n_groups = work.gcount.size
                start = time.perf_counter()
                _, moved = run_cr(
                    counts, occ, tables, p_up, p_down, 0.0, np.inf, n_events, rng, work
                )
                stats += work.stats
                cr_events += moved
            wall = time.perf_counter() - start
            assert moved == n_events
            rate[algo].append(moved / wall)
    tree_rate, cr_rate = float(np.median(rate["tree"])), float(np.median(rate["cr"]))
    spread = {k: (max(v) - min(v)) / np.median(v) for k, v in rate.items()}
    pair = float(np.median(np.array(rate["cr"]) / np.array(rate["tree"])))  # same-repeat ratio
    diag = {
        "accept": cr_events / stats[0],
        "steps": stats[1] / cr_events,
        "occupied": stats[3] / max(stats[2], 1),
        "span": stats[4] / max(stats[2], 1),
        "groups": n_groups,
        "drift": stats[5] * 1e-18,
    }
    return tree_rate, cr_rate, pair, spread, diag


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer replicas and repeats")
    parser.add_argument("--no-validate", action="store_true", help="only the throughput table")
    args = parser.parse_args()
    replicas = 500 if args.quick else 2000
    repeats = 3 if args.quick else 5
    print(
        f"# machine: {platform.machine()}, {os.cpu_count()} cores, python "
        f"{platform.python_version()}, numba kernels (cache); load {load()} (1/5/15 min)"
    )
    # compile both kernels outside the timings
    warm = kinetic.Model.monodisperse(4, 0.5)
    tab = _tables(warm, 10)
    c = np.array([[5], [5], [0], [0]], dtype=np.int64)
    pu, pd = np.array([1 / 3]), np.array([2 / 3])
    run_cr(c, c @ tab.sizes, tab, pu, pd, 0.0, 1.0, 100, np.random.default_rng(0),
           Workspace(4, tab.act, tab.mob, pu, pd))  # fmt: skip
    run_tree(c, c @ tab.sizes, tab, pu, pd, 0.0, 1.0, 100, np.random.default_rng(0),
             tree_array(4), np.zeros((1, 1, 1), dtype=np.int32))  # fmt: skip

    ok = True
    if not args.no_validate:
        print("# validation: CR vs simulate_kmc(algorithm='tree'), two-sample z of per-plane")
        print("# count mean and variance (CR - tree), independent seeds")
        mono = kinetic.Model.monodisperse(6, 0.5, alpha=1.0)
        rho = np.zeros((1, 6))
        rho[0, :3] = 0.6
        ok &= validate("monodisperse x=0.5 alpha=1", mono, rho, [2.0, 20.0], replicas)
        bidi = kinetic.Model.bidisperse(6, 0.5, alpha=2.0)
        rho = np.zeros((2, 6))
        rho[0, :3], rho[1, :3] = 0.3, 0.15
        ok &= validate("bidisperse x=0.5 alpha=2", bidi, rho, [2.0, 20.0], replicas)

    print(
        f"\n# throughput: kernel-only events/s, L = {CAPACITY}, {BENCH_EVENTS:.0e} events per "
        f"run from the initial state, median of {repeats} runs, tree and CR interleaved"
    )
    print(
        f"{'K':>6} {'model':>10} {'dens':>4} {'tree ev/s':>10} {'CR ev/s':>10} {'CR/tree':>7} "
        f"{'pair':>5} {'spread t/c':>10} {'accept':>6} {'steps':>5} {'occ.gr':>6} {'span':>5} "
        f"{'groups':>6} {'load':>14}"
    )
    for n_planes in (100, 1_000, 10_000):
        for kind in ("mono", "bidisperse"):
            model = (
                kinetic.Model.monodisperse(n_planes, 0.5, alpha=1.0)
                if kind == "mono"
                else kinetic.Model.bidisperse(n_planes, 0.5, alpha=2.0)
            )
            for density in (0.3, 0.8, "ramp"):
                tree_rate, cr_rate, pair, spread, d = bench(model, density, repeats, BENCH_EVENTS)
                print(
                    f"{n_planes:>6} {kind:>10} {density!s:>4} {tree_rate:>10.3e} "
                    f"{cr_rate:>10.3e} {cr_rate / tree_rate:>7.2f} {pair:>5.2f} "
                    f"{spread['tree']:>4.0%}/{spread['cr']:<4.0%} {d['accept']:>6.3f} "
                    f"{d['steps']:>5.2f} {d['occupied']:>6.1f} {d['span']:>5.1f} "
                    f"{d['groups']:>6} {load():>14}",
                    flush=True,
                )
    print(
        "# accept: CR acceptance rate; steps: groups visited per selection; occ.gr / span: "
        "non-empty groups / width of the non-empty range (means at re-sums); groups: bins the "
        "tables allow; pair: median over runs of the CR/tree ratio of the same repeat; "
        "spread: (max-min)/median over the runs"
    )
    if not ok:
        raise SystemExit("validation FAILED")


if __name__ == "__main__":
    main()
