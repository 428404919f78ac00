"""Kinetic Monte Carlo kernels for the particle chain of the physics notes.

Plane j holds ``counts[j, i]`` grains of species i and ``occ[j] = sum_i size_i counts[j, i]``
occupied sites out of L.  Species i hops from plane j to a neighbour j' at rate

    act[i, counts[j, i]] * p_i * mob[i, occ[j']]

with ``act[i, n] = L f_i(n/L)`` (= n for grains carrying a rate-1 clock), ``p_i`` = p_up or
p_down and ``mob[i, u] = g_i(u/L)``, already zero where a move would overfill the target
(``u + size_i > L``).  Both tables are built once outside the kernel, for any f, g.

Three algorithms simulate the same chain:

* :func:`advance_tree` - rejection-free direct method (Bortz-Kalos-Lebowitz 1975; Gillespie
  1977).  A binary sum tree over planes holds each plane's total exit rate; selection descends
  the tree (O(log K)), then scans the plane's 2S channels, whose rates are cached per call
  (:func:`_channel_rates`).  After a move only the planes within one bond of source and
  target change; their channels and leaves are recomputed from the integer state and their
  root paths re-summed from the children.  The tree therefore never
  accumulates floating-point drift: every node is always the float sum of its children, every
  leaf an exact function of the integer state; a full rebuild at the start of every call
  (every observation chunk) also recomputes every node from scratch.
* :func:`kinetic._kernels.kmc_composition.advance_composition` - composition-rejection
  (Slepoy, Thompson & Plimpton 2008), O(1) per event; it shares :func:`_plane_rate`,
  :func:`_pick_channel` and :func:`_move_grain` with the tree, so both run the same chain.
* :func:`advance_rejection` - the Metropolis-style chain itself: every grain attempts at rate 1
  (identity activity only), picks up or down, and is accepted with probability
  ``mob[i, occ[target]]``.  Simple, slower where acceptance is low; used for validation.

All kernels are pure functions on arrays plus a ``numpy.random.Generator``; they return at
``t_stop`` (the waiting time that crosses it is discarded, exact by memorylessness).  Their
arrays travel in named tuples: :class:`State` (the integer state, changed in place),
:class:`Rates` (the rate tables and the hop probabilities of the current protocol segment)
and :class:`Scaling` (the bond-scaling state).  Inside the compiled code a field is read like
a local variable, so the events per second are those of flat arguments; only the call itself
costs a few microseconds more (Numba types a named tuple in Python, field by field), once per
observation time (measured on the Performance page).

The tree and composition kernels take an optional bond-scaling state (``scaling``, None for
the exact chain): a factor per bond multiplying both directions of every hop across it
(:mod:`kinetic._kernels.bond_scaling`).  ``scaling is None`` and ``bond is None`` are
resolved when Numba compiles, so the exact chain runs its own specialisation with no
factor in it.
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit

State = namedtuple("State", ["counts", "occ"])
State.__doc__ = """The chain's integer state, changed in place by the kernels.

``counts`` (K, S) int64: grains of species i on plane j; ``occ`` (K,) int64: occupied sites
``sum_i size_i counts[j, i]`` of plane j."""

Rates = namedtuple("Rates", ["act", "mob", "sizes", "p_up", "p_down"])
Rates.__doc__ = """Everything a hop rate depends on besides the state.

``act`` and ``mob`` (S, L+1) and ``sizes`` (S,) int64 are the model's rate tables
(:class:`kinetic.rates.RateTables`); ``p_up`` and ``p_down`` (S,) the hop probabilities of the
current protocol segment."""

Scaling = namedtuple("Scaling", ["bond", "sigma", "fires", "guard", "allow"])
Scaling.__doc__ = """The bond-scaling state a kernel call reads and updates (None: exact chain).

``bond`` (K-1): the current factor of every bond; ``sigma`` (S, 2L+1) and ``allow`` (K-1):
the stage tables of :func:`bond_factor`; ``fires`` (2, K-1) int64: up and down hops per bond
since the stage began; ``guard`` (2,): net-transfer fraction and hop count that trip a scaled
bond.  See :func:`_after_scaled_move`."""


@njit(cache=True, nogil=True, inline="always")
def _hop_rate(a, p, m):
    """Rate of one channel: activity ``a = act[i, n]`` times hop probability ``p`` times
    mobility ``m = mob[i, u]`` of the target, rounded as ``(a p) m``; every kernel computes
    its rates here (a bond factor multiplies the result)."""
    return a * p * m


@njit(cache=True, nogil=True, inline="always")
def _plane_rate(j, state, rates, bond):
    """Total exit rate of plane j; ``bond`` (None: the exact chain) scales both directions
    of every hop across bond (k, k+1) by ``bond[k]``.  ``bond is None`` is resolved when
    Numba compiles, so the exact chain runs the unscaled code, unchanged."""
    counts, occ = state.counts, state.occ
    act, mob, p_up, p_down = rates.act, rates.mob, rates.p_up, rates.p_down
    n_planes, n_species = counts.shape
    total = 0.0
    for i in range(n_species):
        a = act[i, counts[j, i]]
        if a == 0.0:
            continue
        if j + 1 < n_planes:
            if bond is None:
                total += _hop_rate(a, p_up[i], mob[i, occ[j + 1]])
            else:
                total += _hop_rate(a, p_up[i], mob[i, occ[j + 1]]) * bond[j]
        if j > 0:
            if bond is None:
                total += _hop_rate(a, p_down[i], mob[i, occ[j - 1]])
            else:
                total += _hop_rate(a, p_down[i], mob[i, occ[j - 1]]) * bond[j - 1]
    return total


@njit(cache=True, nogil=True, inline="always")
def _pick_channel(j, r, state, rates, bond):
    """The channel (species, target plane) of plane j that ``r``, uniform on [0, rate of j),
    falls in: species-major, up before down, the order :func:`_plane_rate` sums them in."""
    counts, occ = state.counts, state.occ
    act, mob, p_up, p_down = rates.act, rates.mob, rates.p_up, rates.p_down
    n_planes, n_species = counts.shape
    last_i = -1
    last_target = -1
    for i in range(n_species):
        a = act[i, counts[j, i]]
        if a == 0.0:
            continue
        if j + 1 < n_planes:
            if bond is None:
                rate = _hop_rate(a, p_up[i], mob[i, occ[j + 1]])
            else:
                rate = _hop_rate(a, p_up[i], mob[i, occ[j + 1]]) * bond[j]
            if rate > 0.0:
                last_i, last_target = i, j + 1
                if r < rate:
                    return i, j + 1
                r -= rate
        if j > 0:
            if bond is None:
                rate = _hop_rate(a, p_down[i], mob[i, occ[j - 1]])
            else:
                rate = _hop_rate(a, p_down[i], mob[i, occ[j - 1]]) * bond[j - 1]
            if rate > 0.0:
                last_i, last_target = i, j - 1
                if r < rate:
                    return i, j - 1
                r -= rate
    return last_i, last_target  # round-off in the scan: the last open channel of the plane


@njit(cache=True, nogil=True, inline="always")
def _channel_rates(j, counts, occ, act, mob, p_up, p_down, bond, up, down):
    """:func:`_plane_rate` of plane j that also stores its channels' rates in the cache
    ``up[j, i]`` / ``down[j, i]`` (0 for a closed channel): the same sum, rounded alike.

    It takes the arrays themselves, not the named tuples: the kernels unpack those once per
    call, outside the event loop (a field read inside the loop costs reference counting)."""
    n_planes, n_species = counts.shape
    total = 0.0
    for i in range(n_species):
        a = act[i, counts[j, i]]
        rate_up = 0.0
        rate_down = 0.0
        if a != 0.0:
            if j + 1 < n_planes:
                rate_up = _hop_rate(a, p_up[i], mob[i, occ[j + 1]])
                if bond is not None:
                    rate_up *= bond[j]
            if j > 0:
                rate_down = _hop_rate(a, p_down[i], mob[i, occ[j - 1]])
                if bond is not None:
                    rate_down *= bond[j - 1]
        up[j, i] = rate_up
        down[j, i] = rate_down
        total += rate_up  # adding an exact 0 changes nothing: _plane_rate's sum
        total += rate_down
    return total


@njit(cache=True, nogil=True, inline="always")
def _pick_cached(j, r, up, down):
    """:func:`_pick_channel` from the channel cache of :func:`_channel_rates`."""
    last_i = -1
    last_target = -1
    for i in range(up.shape[1]):
        rate = up[j, i]
        if rate > 0.0:
            last_i, last_target = i, j + 1
            if r < rate:
                return i, j + 1
            r -= rate
        rate = down[j, i]
        if rate > 0.0:
            last_i, last_target = i, j - 1
            if r < rate:
                return i, j - 1
            r -= rate
    return last_i, last_target


@njit(cache=True, nogil=True, inline="always")
def bond_factor(k, counts, occ, sigma, allow):
    """Scaling factor of bond (k, k+1) for the stage tables ``sigma[i, U]`` (S, 2L+1) and
    ``allow[k]`` (K-1, >= 1; inf: never scaled): ``min(1, allow[k] max_i sigma[i, U])``.

    A function of the bond's invariants only - its occupied sites ``U = occ[k] + occ[k+1]``
    and which species it holds - and of the stage (``allow`` is fixed for the stage, the same
    for every state), none of which a hop across the bond changes: the factor multiplies a
    hop and its reverse alike, so detailed balance, and with it the stationary law of a
    reversible chain, is exactly kept.  The least scaled species sets it.
    """
    scale = allow[k]
    if scale == np.inf:  # never scaled: the factor below is 1 for every state
        return 1.0
    u = occ[k] + occ[k + 1]
    if counts.shape[1] == 1:  # one species: it is on the bond if any site is occupied
        best = sigma[0, u] if u > 0 else 0.0
    else:
        best = 0.0
        for i in range(counts.shape[1]):
            if counts[k, i] + counts[k + 1, i] > 0 and sigma[i, u] > best:
                best = sigma[i, u]
    if best <= 0.0:
        return 1.0
    best *= scale
    return best if best < 1.0 else 1.0


@njit(cache=True, nogil=True)
def set_bond_factors(bond, counts, occ, sigma, allow):
    """Every bond's factor from the stage tables (at the start of a stage)."""
    for k in range(bond.size):
        bond[k] = bond_factor(k, counts, occ, sigma, allow)


@njit(cache=True, nogil=True, inline="always")
def _after_scaled_move(j, target, state, scaling):
    """Book-keeping of a hop j -> target under bond scaling (a :class:`Scaling`); returns the
    bond whose guard tripped, or -1 (:func:`_scaled_bookkeeping` on the tuples' arrays)."""
    return _scaled_bookkeeping(
        j, target, state.counts, state.occ, scaling.bond, scaling.sigma, scaling.fires,
        scaling.guard, scaling.allow,
    )  # fmt: skip


@njit(cache=True, nogil=True, inline="always")
def _scaled_bookkeeping(j, target, counts, occ, bond, sigma, fires, guard, allow):
    """Book-keeping of a hop j -> target under bond scaling; returns the bond whose guard
    tripped, or -1.

    The hop changes the invariants of the two neighbouring bonds only, whose factors are
    recomputed from ``sigma``.
    ``fires[0, k]`` / ``fires[1, k]`` count the up / down hops across bond k since the stage
    began; a scaled bond (factor < 1) with at least ``guard[1]`` hops whose net transfer
    exceeds ``guard[0]`` of them is no longer quasi-equilibrated: it trips the guard
    (``guard[0] >= 1`` never trips).

    A bond the stage never scales (``allow[k] = inf``) keeps the factor 1 that
    :func:`set_bond_factors` gave it and is never judged, so neither its factor nor its
    counters are touched: the stage's unscaled bonds cost no bookkeeping.
    """
    # advance_tree runs these lines written out in its event loop (see there): keep the two
    # in step (tests/test_acceleration.py checks both kernels against bond_factor)
    b = min(j, target)
    n_species = counts.shape[1]
    for k in (b - 1, b + 1):
        if 0 <= k < bond.size:
            scale = allow[k]
            if scale != np.inf:  # bond_factor(k, counts, occ, sigma, allow)
                u = occ[k] + occ[k + 1]
                best = 0.0
                for i in range(n_species):
                    if counts[k, i] + counts[k + 1, i] > 0:
                        s = sigma[i, u]
                        if s > best:
                            best = s
                f = best * scale
                bond[k] = f if (best > 0.0 and f < 1.0) else 1.0
    tripped = -1
    if allow[b] != np.inf:
        fires[0 if target > j else 1, b] += 1
        if bond[b] < 1.0:
            n = fires[0, b] + fires[1, b]
            if n >= guard[1] and abs(fires[0, b] - fires[1, b]) > guard[0] * n:
                tripped = b
    return tripped


@njit(cache=True, nogil=True, inline="always")
def _refresh(tree, leaf_offset, low, high, counts, occ, act, mob, p_up, p_down, bond, up, down):
    """Recompute the leaves (and channel caches) of planes low..high, then their ancestors
    level by level."""
    for plane in range(low, high + 1):
        tree[leaf_offset + plane] = _channel_rates(
            plane, counts, occ, act, mob, p_up, p_down, bond, up, down
        )
    first = (leaf_offset + low) >> 1
    last = (leaf_offset + high) >> 1
    while first >= 1:
        for node in range(first, last + 1):
            tree[node] = tree[2 * node] + tree[2 * node + 1]
        first >>= 1
        last >>= 1


@njit(cache=True, nogil=True)
def build_tree(tree, state, rates, bond, up, down):
    """Fill the sum tree (size 2P, leaves P..P+K-1) and the channel caches ``up``, ``down``
    (K, S) from scratch."""
    counts, occ = state.counts, state.occ
    act, mob, p_up, p_down = rates.act, rates.mob, rates.p_up, rates.p_down
    n_planes = counts.shape[0]
    leaf_offset = tree.shape[0] // 2
    tree[:] = 0.0
    for j in range(n_planes):
        tree[leaf_offset + j] = _channel_rates(
            j, counts, occ, act, mob, p_up, p_down, bond, up, down
        )
    for node in range(leaf_offset - 1, 0, -1):
        tree[node] = tree[2 * node] + tree[2 * node + 1]


@njit(cache=True, nogil=True, inline="always")
def _move_grain(j, target, i, counts, members, rng):
    """Move a uniformly random grain of species i from plane j to target (O(1) swap-remove).

    ``members[j, i, :counts[j, i]]`` lists the ids of plane j's grains of species i; the
    grains' planes are read back from it only when observed (:func:`planes_from_members`),
    which keeps the hot loop to two rows of one array.
    """
    n = counts[j, i]
    pick = int(rng.random() * n)
    if pick >= n:
        pick = n - 1
    grain = members[j, i, pick]
    members[j, i, pick] = members[j, i, n - 1]
    members[target, i, counts[target, i]] = grain


@njit(cache=True, nogil=True)
def planes_from_members(counts, members, grain_plane):
    """grain_plane[g] = the plane whose member list holds grain g."""
    n_planes, n_species = counts.shape
    for j in range(n_planes):
        for i in range(n_species):
            for slot in range(counts[j, i]):
                grain_plane[members[j, i, slot]] = j


@njit(cache=True, nogil=True)
def advance_tree(state, rates, tree, t, t_stop, max_events, rng, track, members, scaling):
    """Run the rejection-free chain from t towards t_stop; returns (t, events, tripped).

    ``state`` (a :class:`State`) is changed in place; ``rates`` is a :class:`Rates`;
    ``tree`` (2P floats, P the power of two >= K) is the sum tree's work array.

    Returns t = t_stop when the next waiting time crosses it, or the time of the last event
    after ``max_events`` events (the caller continues from there: the next waiting time is
    drawn afresh, exact by memorylessness).  With ``track`` the moving grain is a uniformly
    random member of the source plane and ``members`` follows every grain.

    ``scaling`` is None (the exact chain; ``tripped`` is then -1) or the bond-scaling state, a
    :class:`Scaling`: ``scaling.bond`` (K-1) holds the factors of the current stage (set by
    :func:`set_bond_factors`), kept up to date after every hop.  The call returns early,
    right after the hop, when a scaled bond trips the guard; ``tripped`` is then that bond.
    """
    # every array unpacked once: a named tuple's field read inside the event loop costs
    # reference counting; ``scaling is None`` is resolved when Numba compiles
    if scaling is None:
        bond = sigma = fires = guard = allow = None
        imbalance = firings = 0.0
    else:
        bond, sigma, fires = scaling.bond, scaling.sigma, scaling.fires
        guard, allow = scaling.guard, scaling.allow
        imbalance, firings = guard[0], guard[1]
    counts, occ = state.counts, state.occ
    act, mob, sizes, p_up, p_down = rates.act, rates.mob, rates.sizes, rates.p_up, rates.p_down
    n_planes, n_species = counts.shape
    leaf_offset = tree.shape[0] // 2
    # every channel's rate, cached: the scan of a plane's channels reads them
    up = np.empty((n_planes, n_species))
    down = np.empty((n_planes, n_species))
    build_tree(tree, state, rates, bond, up, down)
    events = 0
    tripped = -1
    while events < max_events and tripped < 0:  # a tripped guard ends the call after its hop
        total = tree[1]
        if total <= 0.0:
            return t_stop, events, tripped
        dt = rng.standard_exponential() / total
        if t + dt >= t_stop:
            return t_stop, events, tripped
        t += dt
        # Select a plane by descending the tree; a round-off miss onto an empty leaf redraws.
        while True:
            r = rng.random() * total
            node = 1
            while node < leaf_offset:  # branch-free: the comparison picks the child
                left = tree[2 * node]
                right = r >= left
                r -= left * right
                node = 2 * node + right
            if tree[node] > 0.0:
                break
        j = node - leaf_offset
        if r >= tree[node]:
            r = tree[node] * 0.9999999999999999
        chosen, target = _pick_cached(j, r, up, down)
        if track:
            _move_grain(j, target, chosen, counts, members, rng)
        counts[j, chosen] -= 1
        counts[target, chosen] += 1
        occ[j] -= sizes[chosen]
        occ[target] += sizes[chosen]
        events += 1
        if scaling is not None:
            # _scaled_bookkeeping, written out: as an inlined call (arrays passed in) the
            # same lines cost every event of this loop 10-15 % more
            b = min(j, target)
            for k in (b - 1, b + 1):
                if 0 <= k < bond.size:
                    scale = allow[k]
                    if scale != np.inf:  # bond_factor(k, counts, occ, sigma, allow)
                        u = occ[k] + occ[k + 1]
                        best = 0.0
                        if n_species == 1:  # one species: on the bond if a site is occupied
                            if u > 0:
                                best = sigma[0, u]
                        else:
                            for i in range(n_species):
                                if counts[k, i] + counts[k + 1, i] > 0:
                                    s = sigma[i, u]
                                    if s > best:
                                        best = s
                        f = best * scale
                        bond[k] = f if (best > 0.0 and f < 1.0) else 1.0
            if allow[b] != np.inf:
                fires[0 if target > j else 1, b] += 1
                if bond[b] < 1.0:
                    n = fires[0, b] + fires[1, b]
                    if n >= firings and abs(fires[0, b] - fires[1, b]) > imbalance * n:
                        tripped = b
        low = min(j, target) - 1
        high = max(j, target) + 1
        if low < 0:
            low = 0
        if high > n_planes - 1:
            high = n_planes - 1
        _refresh(tree, leaf_offset, low, high, counts, occ, act, mob, p_up, p_down, bond, up, down)
    return t, events, tripped


@njit(cache=True, nogil=True)
def advance_rejection(state, rates, grain_species, grain_plane, t, t_stop, max_events, rng):
    """Run the attempt-and-accept chain from t towards t_stop.

    Every grain attempts at rate 1: the next attempt comes after Exp(N) and is made by a
    uniformly random grain (``grain_species[g]``, ``grain_plane[g]``: grain g's species and
    plane, kept up to date).  Returns (t, accepted moves, attempts); t < t_stop after
    ``max_events`` attempts, as in :func:`advance_tree`.  ``rates.act`` is not read (every
    grain carries a rate-1 clock).
    """
    counts, occ = state.counts, state.occ
    mob, sizes, p_up = rates.mob, rates.sizes, rates.p_up
    n_planes = counts.shape[0]
    n_grains = grain_plane.size
    events = 0
    attempts = 0
    if n_grains == 0:
        return t_stop, events, attempts
    rate = float(n_grains)
    while attempts < max_events:
        dt = rng.standard_exponential() / rate
        if t + dt >= t_stop:
            return t_stop, events, attempts
        t += dt
        attempts += 1
        grain = int(rng.random() * n_grains)
        if grain >= n_grains:
            grain = n_grains - 1
        i = grain_species[grain]
        j = grain_plane[grain]
        if rng.random() < p_up[i]:
            target = j + 1
            if target >= n_planes:
                continue
        else:
            target = j - 1
            if target < 0:
                continue
        if rng.random() < mob[i, occ[target]]:
            counts[j, i] -= 1
            counts[target, i] += 1
            occ[j] -= sizes[i]
            occ[target] += sizes[i]
            grain_plane[grain] = target
            events += 1
    return t, events, attempts


@njit(cache=True, nogil=True)
def tracer_moments(grain_plane, grain_start, grain_species, n_species, out_msd, out_height):
    """Per species: mean squared displacement and mean plane of the grains."""
    sums = np.zeros(n_species)
    sq = np.zeros(n_species)
    heights = np.zeros(n_species)
    for g in range(grain_plane.size):
        i = grain_species[g]
        d = grain_plane[g] - grain_start[g]
        sums[i] += 1.0
        sq[i] += d * d
        heights[i] += grain_plane[g]
    for i in range(n_species):
        if sums[i] > 0:
            out_msd[i] = sq[i] / sums[i]
            out_height[i] = heights[i] / sums[i]
        else:
            out_msd[i] = np.nan
            out_height[i] = np.nan
