"""Composition-rejection kernel for the particle chain (Slepoy, Thompson & Plimpton 2008).

Simulates exactly the chain of :func:`kinetic._kernels.kmc.advance_tree` - the same per-plane
exit rates (:func:`~kinetic._kernels.kmc._plane_rate`, recomputed from the integer state),
the same channel order inside a plane (:func:`~kinetic._kernels.kmc._pick_channel`), the same
grain tracking (:func:`~kinetic._kernels.kmc._move_grain`) - with the composition-rejection
SSA of A. Slepoy, A. P. Thompson and S. J. Plimpton, J. Chem. Phys. 128, 205101 (2008).
Selecting the moving plane costs O(1) on average instead of the tree's O(log K), which pays
for tall columns (K >~ 1e3 planes); at K ~ 100 the tree is as fast or faster.

Groups.  Every plane rate is at most ``R = sum_i max_n act[i, n] (p_up_i + p_down_i)
max_u mob[i, u]`` (summed in the rounding order of the plane rates, so the bound holds in
floating point too); let ``2^E`` be the power of two above R.  A plane of rate r > 0 with
``r in [2^(E-g-1), 2^(E-g))`` belongs to window group ``g = E - frexp(r).exponent`` if
``g < WINDOW``; every smaller positive rate (``r < 2^(E-WINDOW)``) belongs to one tail group.
Selection of an event:

* composition: a linear search over the group sums, heaviest first (groups sorted by their
  sums at every re-summation), so the search usually stops at the first or second group;
* rejection inside a window group: a uniform member j, accepted with probability
  ``r_j / 2^(E-g) >= 1/2``; one uniform gives both the member (integer part of u n) and the
  test (fractional part), and, given acceptance, ``frac 2^(E-g)`` is uniform on [0, r_j) and
  picks the channel;
* the tail, whose rates may span hundreds of binades (jammed planes with mobilities
  ``exp(-alpha/(1-u))`` far below the window), is searched linearly with the members' exact
  rates.  Every tail rate is below ``2^-WINDOW R``, so the tail is chosen only when nearly the
  whole column is jammed; then every event costs O(tail size), still exact.

Memory is O(K) whatever range of rates the tables allow: one permutation ``slots`` of the K
planes, cut into contiguous blocks - block 0 the planes of zero rate, block 1 + g group g
(the tail last) - delimited by ``start`` (WINDOW + 3 entries).  A plane moves from block a to
block b by one swap and one boundary shift per block boundary crossed: O(1) for the usual
change of a rate by less than a factor of two (same or next group), at most WINDOW + 1 steps
otherwise (a plane emptying: zero-rate block first, next to the highest groups).  After a
move the (up to 4) planes within one bond of source and target get their rates recomputed
from the integer state and change blocks if needed.

Drift.  Group sums and the total are updated incrementally; ``err`` accumulates the
magnitude of every operand, so the rounding error of every sum stays below ``2^-53 err``,
and all sums are recomputed from the member rates (an exact function of the state) as soon
as that could exceed ``2^-36`` of the total: about every 3e4 events at steady rates, at once
after a cancellation (a large rate leaving).  An empty group sums to exactly zero.  A window
group's members lie within a factor 2, so its sum is also accurate relative to itself; the
tail's members may differ by hundreds of binades, and its sum is accurate relative to the
total, which is what its selection probability needs.

Calls.  Every call rebuilds the blocks from the integer state (the rates depend on p_up and
p_down, which change at protocol switches) in plane order and re-sums, so the continuation
depends only on the integer state, the time, the generator and the tracked grains - never on
what the work arrays held: a replica pickled between calls resumes bit for bit, and the work
arrays need not be saved.  The random stream does depend on where calls start (observation
times, switches, every ``max_events`` events), points fixed by the chain alone.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np
from numba import njit

from .kmc import _after_scaled_move, _hop_rate, _move_grain, _pick_channel, _plane_rate

WINDOW = 64  # exponent groups below the bound; rates below 2^-WINDOW of it go to the tail
TAIL = WINDOW  # group index of the tail
N_GROUPS = WINDOW + 1
N_BLOCKS = N_GROUPS + 1  # block 0: zero-rate planes; block 1 + g: group g
# Re-sum once the accumulated operand magnitude reaches 2^(53-36) totals (rel. error 2^-36).
ERROR_RATIO = float(1 << 17)

# counters in ``stats`` (accumulated over calls; diagnostics only, never read by the chain)
STAT_CALLS = 0  # kernel calls (= full rebuilds)
STAT_TRIALS = 1  # rejection trials in window groups
STAT_TAIL = 2  # events selected in the tail group
STAT_EMPTIED = 3  # window groups emptied by a move
STAT_REFILLED = 4  # empty window groups refilled by a move
STAT_RESUMS = 5  # exact re-summations within calls (drift control)
STAT_STEPS = 6  # groups visited by the composition search
STAT_SHIFTS = 7  # block boundaries crossed by planes changing group
N_STATS = 8


Workspace = namedtuple(
    "Workspace", ["rate", "block_of", "pos", "slots", "start", "gsum", "upper", "order", "stats"]
)
Workspace.__doc__ = (
    """The work arrays of :func:`advance_composition` (made by :func:`workspace`)."""
)


def workspace(n_planes: int) -> Workspace:
    """The kernel's work arrays for a column of ``n_planes`` planes (O(n_planes) memory):
    the ``work`` argument of :func:`advance_composition`."""
    return Workspace(
        np.zeros(n_planes),  # rate: r_j, an exact function of the integer state
        np.zeros(n_planes, dtype=np.int64),  # block_of: block of plane j (0: zero rate)
        np.zeros(n_planes, dtype=np.int64),  # pos: index of plane j in slots
        np.zeros(n_planes, dtype=np.int64),  # slots: the planes, block by block
        np.zeros(N_BLOCKS + 1, dtype=np.int64),  # start: block b is slots[start[b]:start[b+1]]
        np.zeros(N_GROUPS),  # gsum: rate sum of group g
        np.zeros(WINDOW),  # upper: acceptance bound 2^(E-g) of window group g
        np.arange(N_GROUPS, dtype=np.int64),  # order: groups by decreasing sum (last re-sum)
        np.zeros(N_STATS, dtype=np.int64),  # stats
    )


@njit(cache=True, nogil=True)
def rate_bound(rates):
    """An upper bound of every plane rate, summed in :func:`_plane_rate`'s rounding order
    (``rates`` a :class:`~kinetic._kernels.kmc.Rates`)."""
    act, mob, p_up, p_down = rates.act, rates.mob, rates.p_up, rates.p_down
    bound = 0.0
    for i in range(act.shape[0]):
        a = act[i].max()
        m = mob[i].max()
        bound += _hop_rate(a, p_up[i], m)
        bound += _hop_rate(a, p_down[i], m)
    return bound


@njit(cache=True, nogil=True, inline="always")
def _block(r, e_top):
    """Block of a rate r >= 0: 0 for r = 0, else 1 + its group (window or tail)."""
    if r == 0.0:
        return 0
    g = e_top - math.frexp(r)[1]  # r in [2^(e-1), 2^e) = [2^(E-g-1), 2^(E-g))
    if g < 0:
        raise ValueError("plane rate above the bound of the tables")
    if g > TAIL:
        g = TAIL
    return 1 + g


@njit(cache=True, nogil=True, inline="always")
def _move(j, a, b, slots, pos, start):
    """Move plane j from block a to block b, one boundary at a time; returns the steps."""
    p = pos[j]
    if a < b:
        for c in range(a + 1, b + 1):  # j goes to the end of block c - 1, then joins c
            last = start[c] - 1
            if last != p:
                other = slots[last]
                slots[p] = other
                pos[other] = p
                p = last
            start[c] = last
    else:
        for c in range(a, b, -1):  # j goes to the front of block c, then joins c - 1
            first = start[c]
            if first != p:
                other = slots[first]
                slots[p] = other
                pos[other] = p
                p = first
            start[c] = first + 1
    slots[p] = j
    pos[j] = p
    return abs(b - a)


@njit(cache=True, nogil=True)
def resum(work):
    """Every group sum afresh from its members' rates, and the search order by decreasing
    sum (ties by group index); returns the total."""
    rate, slots, start, gsum, order = work.rate, work.slots, work.start, work.gsum, work.order
    total = 0.0
    for g in range(N_GROUPS):
        s = 0.0
        for k in range(start[g + 1], start[g + 2]):
            s += rate[slots[k]]
        gsum[g] = s
        total += s
    for g in range(N_GROUPS):  # insertion sort: stable, and the order is nearly sorted
        order[g] = g
    for a in range(1, N_GROUPS):
        g = order[a]
        b = a - 1
        while b >= 0 and gsum[order[b]] < gsum[g]:
            order[b + 1] = order[b]
            b -= 1
        order[b + 1] = g
    return total


@njit(cache=True, nogil=True)
def build_blocks(state, rates, bond, e_top, work):
    """Fill the blocks from scratch, each in plane order (a stable counting sort)."""
    rate, block_of, pos, slots, start = work.rate, work.block_of, work.pos, work.slots, work.start
    n_planes = state.counts.shape[0]
    start[:] = 0
    for j in range(n_planes):
        r = _plane_rate(j, state, rates, bond)
        b = _block(r, e_top)
        rate[j] = r
        block_of[j] = b
        start[b + 1] += 1
    for b in range(N_BLOCKS):
        start[b + 1] += start[b]
    fill = start[:N_BLOCKS].copy()
    for j in range(n_planes):
        b = block_of[j]
        slots[fill[b]] = j
        pos[j] = fill[b]
        fill[b] += 1


@njit(cache=True, nogil=True)
def advance_composition(state, rates, t, t_stop, max_events, rng, track, members, scaling, work):
    """Run the chain from t towards t_stop by composition-rejection; returns
    (t, events, tripped).

    Same contract and arguments as :func:`kinetic._kernels.kmc.advance_tree`: t = t_stop
    when the next waiting time crosses it (or no move is possible), else the time of the last
    of ``max_events`` events, or of the hop that tripped the bond-scaling guard (``scaling``:
    None for the exact chain, else a :class:`~kinetic._kernels.kmc.Scaling`).  With
    ``track`` the moving grain is a uniformly random member of the source plane and
    ``members`` follows every grain.  ``work`` is a :class:`Workspace` from
    :func:`workspace`; its content on entry is irrelevant (rebuilt here).
    """
    if scaling is None:
        bond = None
    else:
        bond = scaling.bond
    counts, occ, sizes = state.counts, state.occ, rates.sizes
    rate, block_of, pos, slots, start = work.rate, work.block_of, work.pos, work.slots, work.start
    gsum, upper, order, stats = work.gsum, work.upper, work.order, work.stats
    n_planes = counts.shape[0]
    stats[STAT_CALLS] += 1
    tripped = -1
    bound = rate_bound(rates)  # factors are <= 1: still a bound
    if bound <= 0.0:
        return t_stop, 0, tripped
    e_top = math.frexp(bound)[1]  # every plane rate is < 2^e_top
    for g in range(WINDOW):
        upper[g] = math.ldexp(1.0, e_top - g)
    build_blocks(state, rates, bond, e_top, work)
    total = resum(work)
    err = 0.0
    trials = 0
    steps = 0
    shifts = 0
    events = 0
    while events < max_events:
        if start[1] == n_planes:  # every plane has rate zero
            t = t_stop
            break
        if total <= 0.0 or err > total * ERROR_RATIO:
            total = resum(work)
            err = 0.0
            stats[STAT_RESUMS] += 1
        dt = rng.standard_exponential() / total
        if t + dt >= t_stop:
            t = t_stop
            break
        t += dt
        # Composition: linear search over the group sums, heaviest (at the last re-sum) first.
        r = rng.random() * total
        chosen = -1
        for a in range(N_GROUPS):
            g = order[a]
            if start[g + 2] > start[g + 1]:
                steps += 1
                chosen = g  # past the last group (round-off): the last non-empty one
                s = gsum[g]
                if r < s:
                    break
                r -= s
        g = chosen
        base = start[g + 1]
        n = start[g + 2] - base
        if g == TAIL:
            # Linear search with the exact rates (rarely reached: see the module docstring).
            stats[STAT_TAIL] += 1
            j = slots[base + n - 1]
            for k in range(base, base + n):
                c = rate[slots[k]]
                if r < c:
                    j = slots[k]
                    break
                r -= c
            if r >= rate[j]:  # round-off: the last member, r inside its rate
                r = rate[j] * 0.9999999999999999
        else:
            # Rejection: a uniform member, accepted with probability rate / upper[g] >= 1/2.
            bound_g = upper[g]
            while True:
                trials += 1
                v = rng.random() * n
                k = int(v)
                if k >= n:
                    k = n - 1
                j = slots[base + k]
                r = (v - k) * bound_g  # given acceptance, uniform on [0, rate[j])
                if r < rate[j]:
                    break
        species, target = _pick_channel(j, r, state, rates, bond)
        if track:
            _move_grain(j, target, species, counts, members, rng)
        counts[j, species] -= 1
        counts[target, species] += 1
        occ[j] -= sizes[species]
        occ[target] += sizes[species]
        events += 1
        if scaling is not None:
            tripped = _after_scaled_move(j, target, state, scaling)
        # Update the planes within one bond of source and target.
        low = max(min(j, target) - 1, 0)
        high = min(max(j, target) + 1, n_planes - 1)
        for plane in range(low, high + 1):
            new = _plane_rate(plane, state, rates, bond)
            old = rate[plane]
            if new == old:
                continue
            ob = block_of[plane]
            nb = _block(new, e_top)
            if ob == nb:
                gsum[ob - 1] += new - old
            else:
                if 0 < nb < N_GROUPS and start[nb + 1] == start[nb]:
                    stats[STAT_REFILLED] += 1
                shifts += _move(plane, ob, nb, slots, pos, start)
                block_of[plane] = nb
                if ob > 0:
                    if start[ob + 1] == start[ob]:
                        gsum[ob - 1] = 0.0  # an empty group sums to exactly zero
                        if ob < N_GROUPS:
                            stats[STAT_EMPTIED] += 1
                    else:
                        gsum[ob - 1] -= old
                if nb > 0:
                    gsum[nb - 1] += new
            rate[plane] = new
            total += new - old
            err += old + new + abs(total)
        if tripped >= 0:
            break
    stats[STAT_TRIALS] += trials
    stats[STAT_STEPS] += steps
    stats[STAT_SHIFTS] += shifts
    return t, events, tripped
