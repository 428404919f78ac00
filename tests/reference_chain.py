"""An independent, slow, obviously-correct reference for the particle chain behind the KMC.

Written from the physics description alone (``docs/physics.md``, section "The particle model behind
the equations"), without looking at the fast engine.  Nothing here is fast: rates are rebuilt
from scratch before every event, with plain loops.

The chain
---------
Plane ``j = 0 .. K-1`` (0 at the bottom) has ``L`` sites.  ``n[i, j]`` grains of species ``i``
sit on plane ``j``; they occupy ``u[j] = sum_i size_i n[i, j]`` sites.  Species ``i`` on plane
``j`` jumps

    up   (j -> j+1, needs j < K-1):  L f_i(n[i, j]/L) * p_up_i   * g_i(u[j+1]/L)
    down (j -> j-1, needs j > 0):    L f_i(n[i, j]/L) * p_down_i * g_i(u[j-1]/L)

with the target occupancy taken BEFORE the move, and rate 0 when the move would overfill the
target (``u_target + size_i > L``).  ``p_up = x/(1+x)``, ``p_down = 1/(1+x)``.  For the identity
activity ``L f(n/L) = n`` exactly (every grain carries a rate-1 clock).

Besides the direct-method Gillespie simulation (:func:`reference_run`) the module builds the full
generator of the chain on tiny systems (:func:`enumerate_states`, :func:`generator`), its exact
transient law (:func:`exact_transient`) and, for one species, the product-form stationary law
that detailed balance gives (:func:`exact_stationary_distribution`).

Product form (one species of size 1).  A move up from plane j takes ``n -> n' = n - e_j +
e_{j+1}``; its reverse is the move down from plane j+1 in ``n'``.  Detailed balance

    pi(n) L f(n_j/L) p_up g(n_{j+1}/L) = pi(n') L f((n_{j+1}+1)/L) p_down g((n_j-1)/L)

is solved by ``pi(n) ∝ prod_j x^(j n_j) w(n_j)`` with
``w(n) = prod_{m=0}^{n-1} g(m/L) / (L f((m+1)/L))``: indeed
``w(n_j-1)/w(n_j) = L f(n_j/L) / g((n_j-1)/L)`` and
``w(n_{j+1}+1)/w(n_{j+1}) = g(n_{j+1}/L) / (L f((n_{j+1}+1)/L))``, and the ratio of the two
sides is ``x = p_up/p_down``.  For the identity activity ``w(n) = prod_{m<n} g(m/L) / (m+1)``.
States with ``n_j = L`` are reachable (``w(L)`` uses ``g((L-1)/L) > 0``) while ``n_j > L`` is
excluded by ``g(1) = 0`` (and by the overfill rule).  With several species no such product form
exists in general (e.g. the bidisperse ``D^b = (D^s)^alpha``), so the tests use the generator's
null vector there.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import scipy.sparse
import scipy.sparse.linalg

from kinetic import Identity, Model, Protocol

__all__ = [
    "chain_rates",
    "enumerate_states",
    "exact_stationary_distribution",
    "exact_transient",
    "generator",
    "product_law_moments",
    "reference_replicas",
    "reference_run",
    "stationary_from_generator",
    "transitions",
]


# ---------------------------------------------------------------------------- rates
def integer_sizes(model: Model) -> np.ndarray:
    """Species sizes as ints (the KMC needs integer sizes)."""
    sizes = np.asarray(model.sizes, dtype=float)
    rounded = np.rint(sizes)
    if np.any(rounded != sizes) or np.any(rounded < 1):
        raise ValueError(f"KMC needs integer sizes >= 1, got {sizes}")
    return rounded.astype(np.int64)


class _Tables:
    """``L f_i(n/L)`` for n = 0..L and ``g_i(u/L)`` for u = 0..L (plain Python floats).

    Tabulating pure functions of integers changes nothing in the chain; it only spares calling
    user-supplied NumPy functions on scalars at every event.
    """

    def __init__(self, model: Model, capacity: int):
        grid = np.arange(capacity + 1)
        self.activity = []
        self.mobility = []
        for sp in model.species:
            if isinstance(sp.activity, Identity):
                act = grid.astype(float)  # L f(n/L) = n exactly, no roundoff
            else:
                act = capacity * np.asarray(sp.activity(grid / capacity), dtype=float)
            with np.errstate(under="ignore"):
                mob = np.asarray(sp.mobility(grid / capacity), dtype=float)
            if np.any(act < 0) or np.any(mob < 0) or not np.all(np.isfinite(act + mob)):
                raise ValueError("activity and mobility must be finite and >= 0")
            self.activity.append([float(a) for a in act])
            self.mobility.append([float(m) for m in mob])


class _Chain:
    """The chain's fixed data: integer sizes, tabulated f and g, capacity, plane count."""

    def __init__(self, model: Model, capacity: int):
        self.n_species = model.n_species
        self.n_planes = model.n_planes
        self.capacity = int(capacity)
        self.sizes = [int(s) for s in integer_sizes(model)]
        tables = _Tables(model, capacity)
        self.activity = tables.activity
        self.mobility = tables.mobility
        self.default_x = model.x

    def species_x(self, x) -> list[float]:
        """``x`` (None: the model's, a scalar: every species) as one float per species."""
        x = self.default_x if x is None else x
        return [float(v) for v in np.broadcast_to(np.asarray(x, float), (self.n_species,))]

    def moves(self, n: list[list[int]], xs: list[float]) -> list[tuple[float, int, int, int]]:
        """All moves with a positive rate from state ``n`` (nested lists): (rate, i, src, dst).

        ``xs`` holds one gravity ratio per species.  The whole rate computation of the chain is
        here, recomputed from scratch on each call.
        """
        sizes, capacity, n_planes = self.sizes, self.capacity, self.n_planes
        # occupied sites of each plane, BEFORE any move
        occupied = [sum(sizes[i] * n[i][j] for i in range(self.n_species)) for j in range(n_planes)]
        out = []
        for i in range(self.n_species):
            p_up = xs[i] / (1.0 + xs[i])
            p_down = 1.0 / (1.0 + xs[i])
            for j in range(n_planes):
                if n[i][j] == 0:
                    continue
                activity = self.activity[i][n[i][j]]  # L f_i(n/L)
                if j + 1 < n_planes:  # no move through the lid
                    target = occupied[j + 1]
                    if target + sizes[i] <= capacity:  # never overfill the target
                        rate = activity * p_up * self.mobility[i][target]
                        if rate > 0:
                            out.append((rate, i, j, j + 1))
                if j - 1 >= 0:  # no move through the floor
                    target = occupied[j - 1]
                    if target + sizes[i] <= capacity:
                        rate = activity * p_down * self.mobility[i][target]
                        if rate > 0:
                            out.append((rate, i, j, j - 1))
        return out


def transitions(model: Model, counts, capacity: int, x=None, *, chain=None):
    """All moves with a positive rate: list of ``(rate, species, source, target)``.

    ``x`` (scalar or per species) overrides the model's gravity ratio(s).
    """
    counts = np.asarray(counts)
    if counts.shape != (model.n_species, model.n_planes):
        raise ValueError(f"counts must have shape {(model.n_species, model.n_planes)}")
    chain = _Chain(model, capacity) if chain is None else chain
    return chain.moves(counts.tolist(), chain.species_x(x))


def chain_rates(model: Model, counts, capacity: int, x=None):
    """Channel rates in state ``counts`` (shape (n_species, n_planes)).

    Returns ``(up, down)``, both shape (n_species, n_planes): ``up[i, j]`` is the rate at which
    a grain of species i moves from plane j to j+1, ``down[i, j]`` from j to j-1.
    """
    up = np.zeros((model.n_species, model.n_planes))
    down = np.zeros((model.n_species, model.n_planes))
    for rate, i, source, target in transitions(model, counts, capacity, x):
        (up if target > source else down)[i, source] = rate
    return up, down


def _check_counts(model: Model, counts, capacity: int) -> np.ndarray:
    counts = np.asarray(counts)
    if counts.ndim == 1 and model.n_species == 1:
        counts = counts[None, :]
    if not np.issubdtype(counts.dtype, np.integer):
        raise ValueError("counts must be an integer array")
    if counts.shape != (model.n_species, model.n_planes):
        raise ValueError(f"counts must have shape {(model.n_species, model.n_planes)}")
    if np.any(counts < 0):
        raise ValueError("counts must be >= 0")
    occupied = integer_sizes(model) @ counts
    if np.any(occupied > capacity):
        raise ValueError(f"a plane holds more than capacity={capacity} occupied sites")
    return counts.astype(np.int64)


def _segments(model: Model, t_end: float, protocol: Protocol | None):
    if protocol is None:
        return [(0.0, t_end, model.x)]
    return list(protocol.segments(t_end))


# ---------------------------------------------------------------------------- Gillespie
def reference_run(
    model: Model, counts, capacity: int, times, rng: np.random.Generator, protocol=None
) -> np.ndarray:
    """Direct-method Gillespie of the chain; integer counts at ``times``.

    Starts at t = 0 from ``counts`` (shape (n_species, n_planes), or 1-D for one species).
    Returns shape (len(times), n_species, n_planes).  With a ``protocol`` the gravity ratio x is
    piecewise constant; a waiting time that crosses a switch is discarded at the switch and
    redrawn with the new rates (exact by memorylessness).
    """
    state = _check_counts(model, counts, capacity).tolist()
    times = np.asarray(times, dtype=float).reshape(-1)
    if times.size == 0 or np.any(times < 0) or np.any(np.diff(times) <= 0):
        raise ValueError("times must be a non-empty increasing sequence of times >= 0")
    chain = _Chain(model, capacity)
    out = np.empty((times.size, model.n_species, model.n_planes), dtype=np.int64)
    n_obs = 0
    t_end = float(times[-1])
    for t_start, t_stop, x in _segments(model, t_end, protocol):
        xs = chain.species_x(x)
        t = t_start
        while True:
            moves = chain.moves(state, xs)
            total = sum(rate for rate, *_ in moves)
            t_next = t + rng.exponential(1.0 / total) if total > 0 else math.inf
            # observations strictly before the next event (or the switch) see the current state
            horizon = min(t_next, t_stop)
            while n_obs < times.size and times[n_obs] < horizon:
                out[n_obs] = state
                n_obs += 1
            if t_next >= t_stop:
                break  # truncate at the switch (or at t_end); redraw in the next segment
            # choose a move with probability rate/total
            _, i, source, target = _pick(moves, rng.random() * total)
            state[i][source] -= 1
            state[i][target] += 1
            t = t_next
    out[n_obs:] = state  # times equal to t_end: no event since the last one
    return out


def _pick(moves, threshold: float):
    """The first move whose cumulative rate exceeds ``threshold`` (uniform on [0, total))."""
    acc = 0.0
    for move in moves:
        acc += move[0]
        if threshold < acc:
            return move
    return moves[-1]  # threshold within roundoff of the total


def reference_replicas(
    model: Model, counts, capacity: int, times, replicas: int, seed, protocol=None
) -> np.ndarray:
    """``replicas`` independent runs; integer counts, shape (replicas, n_times, S, K)."""
    rng = np.random.default_rng(seed)
    return np.stack(
        [reference_run(model, counts, capacity, times, rng, protocol) for _ in range(replicas)]
    )


# ---------------------------------------------------------------------------- exact laws
def _compositions(total: int, parts: int, cap: int):
    """All tuples of ``parts`` integers in [0, cap] summing to ``total``."""
    if parts == 1:
        if total <= cap:
            yield (total,)
        return
    for first in range(min(total, cap) + 1):
        for rest in _compositions(total - first, parts - 1, cap):
            yield (first, *rest)


def enumerate_states(model: Model, totals, capacity: int) -> np.ndarray:
    """Every feasible state with ``totals[i]`` grains of species i: shape (n_states, S, K)."""
    sizes = integer_sizes(model)
    totals = [int(t) for t in np.atleast_1d(totals)]
    per_species = [
        list(_compositions(total, model.n_planes, capacity // int(size)))
        for total, size in zip(totals, sizes, strict=True)
    ]
    states = []
    for combo in itertools.product(*per_species):
        arr = np.array(combo, dtype=np.int64)
        if np.all(sizes @ arr <= capacity):
            states.append(arr)
    return np.array(states, dtype=np.int64)


def generator(model: Model, states: np.ndarray, capacity: int, x=None) -> scipy.sparse.csr_array:
    """Generator Q of the chain on ``states`` (rows sum to zero; Q[a, b] = rate a -> b).

    Raises if a move with positive rate leaves the enumerated (feasible) state space.
    """
    index = {s.tobytes(): a for a, s in enumerate(states)}
    chain = _Chain(model, capacity)
    xs = chain.species_x(x)
    rows, cols, vals = [], [], []
    for a, state in enumerate(states):
        for rate, i, source, target in chain.moves(state.tolist(), xs):
            new = state.copy()
            new[i, source] -= 1
            new[i, target] += 1
            b = index.get(new.tobytes())
            if b is None:
                raise AssertionError(f"move {i}:{source}->{target} from {state.tolist()} leaves S")
            rows += [a, a]
            cols += [b, a]
            vals += [rate, -rate]
    n = len(states)
    return scipy.sparse.coo_array((vals, (rows, cols)), shape=(n, n)).tocsr()


def state_index(states: np.ndarray) -> dict:
    return {s.tobytes(): a for a, s in enumerate(states)}


def exact_transient(model: Model, counts, capacity: int, times, protocol=None):
    """Exact law of the chain at ``times`` from ``counts``: ``(states, probs)``.

    ``probs`` has shape (len(times), n_states).  Enumerates the state space: tiny systems only.
    """
    counts = _check_counts(model, counts, capacity)
    states = enumerate_states(model, counts.sum(axis=1), capacity)
    times = np.asarray(times, dtype=float).reshape(-1)
    p = np.zeros(len(states))
    p[state_index(states)[counts.tobytes()]] = 1.0
    out = np.empty((times.size, len(states)))
    n_obs = 0
    for t_start, t_stop, x in _segments(model, float(times[-1]), protocol):
        qt = generator(model, states, capacity, x).T.tocsr()  # dp/dt = Q^T p
        t = t_start
        while n_obs < times.size and times[n_obs] <= t_stop:
            if times[n_obs] > t:
                p = scipy.sparse.linalg.expm_multiply(qt * (times[n_obs] - t), p)
            t = times[n_obs]
            out[n_obs] = p
            n_obs += 1
        if t < t_stop:
            p = scipy.sparse.linalg.expm_multiply(qt * (t_stop - t), p)
    out = np.clip(out, 0.0, None)
    return states, out / out.sum(axis=1, keepdims=True)


def stationary_from_generator(model: Model, totals, capacity: int, x=None):
    """Stationary law as the null vector of Q^T (any model): ``(states, probs)``."""
    states = enumerate_states(model, totals, capacity)
    qt = generator(model, states, capacity, x).toarray().T
    # replace one balance equation by the normalisation
    a = np.vstack([qt[:-1], np.ones(len(states))])
    b = np.zeros(len(states))
    b[-1] = 1.0
    pi = np.linalg.solve(a, b)
    return states, pi


def exact_stationary_distribution(model: Model, n_grains: int, capacity: int):
    """Product-form stationary law of a ONE-species (size 1) model; see the module docstring.

    Returns ``(states, probs)``: ``states`` shape (n_states, n_planes) (occupation vectors with
    ``sum n_j = n_grains`` and ``0 <= n_j <= capacity``), ``probs`` shape (n_states,).
    """
    if model.n_species != 1 or integer_sizes(model)[0] != 1:
        raise ValueError("the product form is for one species of size 1")
    sp = model.species[0]
    x = float(sp.x)
    if x <= 0:
        raise ValueError("x > 0 needed (x = 0 is absorbing at the bottom)")
    L = capacity
    tables = _Tables(model, L)
    with np.errstate(divide="ignore"):
        log_g = np.log(np.array(tables.mobility[0]))  # g(m/L), m = 0..L
        log_act = np.log(np.array(tables.activity[0]))  # L f(m/L), m = 0..L
    # log w(n) = sum_{m=0}^{n-1} [log g(m/L) - log L f((m+1)/L)]
    log_w = np.concatenate([[0.0], np.cumsum(log_g[:L] - log_act[1 : L + 1])])
    states = np.array(list(_compositions(n_grains, model.n_planes, L)), dtype=np.int64)
    planes = np.arange(model.n_planes)
    log_pi = (states * planes).sum(axis=1) * math.log(x) + log_w[states].sum(axis=1)
    finite = np.isfinite(log_pi)
    probs = np.zeros(len(states))
    probs[finite] = np.exp(log_pi[finite] - log_pi[finite].max())
    return states, probs / probs.sum()


def product_law_moments(model: Model, n_grains: int, capacity: int, *, marginals=False):
    """Per-plane mean and variance of the grain counts under the product-form stationary law
    of a ONE-species (size 1) model with ``n_grains`` grains, for columns far too large to
    enumerate: ``(mean, var)``, each shape (n_planes,), and with ``marginals`` the law of
    each plane's count, shape (n_planes, capacity + 1).

    The canonical law ``pi(n) ∝ prod_j x^(j n_j) w(n_j)`` restricted to ``sum n_j = N`` is a
    convolution over planes: with ``F_j`` the (log) weights of the planes below j and ``B_j``
    those above, ``P(n_j = n) ∝ x^(j n) w(n) sum_m F_j(m) B_{j+1}(N - n - m)``.  Computed in
    log space with plain loops (slow, obvious).
    """
    if model.n_species != 1 or integer_sizes(model)[0] != 1:
        raise ValueError("the product form is for one species of size 1")
    x = float(model.species[0].x)
    if x <= 0:
        raise ValueError("x > 0 needed (x = 0 is absorbing at the bottom)")
    L, K, N = int(capacity), model.n_planes, int(n_grains)
    tables = _Tables(model, L)
    with np.errstate(divide="ignore"):
        log_g = np.log(np.array(tables.mobility[0]))
        log_act = np.log(np.array(tables.activity[0]))
    log_w = np.concatenate([[0.0], np.cumsum(log_g[:L] - log_act[1 : L + 1])])
    counts = np.arange(L + 1)

    def plane(j):
        return j * counts * math.log(x) + log_w

    def convolve(a, b):
        out = np.full(min(a.size + b.size - 1, N + 1), -np.inf)
        for i, v in enumerate(a[: N + 1]):
            if v == -np.inf:
                continue
            n = min(b.size, out.size - i)
            out[i : i + n] = np.logaddexp(out[i : i + n], v + b[:n])
        return out

    below = [np.array([0.0])]  # below[j]: log weights of planes 0..j-1 holding m grains
    for j in range(K):
        below.append(convolve(below[-1], plane(j)))
    above = [np.array([0.0])] * (K + 1)  # above[j]: planes j..K-1
    for j in range(K - 1, -1, -1):
        above[j] = convolve(above[j + 1], plane(j))
    mean, var = np.zeros(K), np.zeros(K)
    laws = np.zeros((K, L + 1))
    for j in range(K):
        rest = convolve(below[j], above[j + 1])  # log weight of the other planes holding m
        log_p = np.full(L + 1, -np.inf)
        for n in range(min(L, N) + 1):
            if N - n < rest.size:
                log_p[n] = plane(j)[n] + rest[N - n]
        p = np.exp(log_p - log_p.max())
        p /= p.sum()
        laws[j] = p
        mean[j] = (p * counts).sum()
        var[j] = (p * (counts - mean[j]) ** 2).sum()
    return (mean, var, laws) if marginals else (mean, var)
