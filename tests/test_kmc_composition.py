"""The composition-rejection KMC (``algorithm="composition"``) against the exact law of the
chain, against the tree algorithm, and its contracts (conservation, reproducibility, resume).

White-box runs build ``kinetic.kmc._Replica`` objects exactly as ``simulate_kmc`` does (checked
bit for bit below) so that the kernel's counters can show which paths a test went through:
tail-group selections, window groups emptied and refilled, drift re-summations.

Statistics: seeds are fixed; z-scores pass below a Bonferroni threshold for a family-wise
level ``FAMILY_ALPHA`` over the comparisons of a test (never below 4); chi-square tests of
joint laws pass above ``P_MIN``.
"""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest
import reference_chain as rc
from helpers import start_kwargs
from scipy import stats

import kinetic
from kinetic import Model, Protocol, counts_from_density, simulate_kmc
from kinetic import kmc as kmc_module
from kinetic._kernels import kmc as kmc_kernels
from kinetic._kernels import kmc_composition as cr
from kinetic._kernels.kmc import _plane_rate
from kinetic.rates import rate_tables

# the pure-Python versions of the kernels' helpers (plain functions under NUMBA_DISABLE_JIT)
plane_rate = getattr(_plane_rate, "py_func", _plane_rate)
rate_bound = getattr(cr.rate_bound, "py_func", cr.rate_bound)

P_MIN = 1e-4
FAMILY_ALPHA = 1e-3
N_EXACT = 10_000  # replicas per exact-law test


# ============================================================================ statistics
def z_threshold(n_comparisons: int) -> float:
    return max(4.0, float(stats.norm.isf(FAMILY_ALPHA / (2 * max(n_comparisons, 1)))))


def pooled_chi2(observed, expected_prob) -> float:
    """One-sample chi-square p-value, bins with expected count < 5 pooled; a sample in a bin
    of probability zero (an impossible state) fails outright."""
    observed = np.asarray(observed, dtype=float)
    expected = observed.sum() * np.asarray(expected_prob, dtype=float)
    assert not np.any((expected_prob <= 1e-300) & (observed > 0)), "sample in an impossible state"
    big = expected >= 5
    obs, exp = list(observed[big]), list(expected[big])
    if expected[~big].sum() > 0:
        obs.append(observed[~big].sum())
        exp.append(expected[~big].sum())
    if len(obs) < 2:
        return 1.0
    obs, exp = np.array(obs), np.array(exp)
    return float(stats.chi2.sf(((obs - exp) ** 2 / exp).sum(), obs.size - 1))


def check_against_exact_law(samples, states, probs, label):
    """Integer samples (R, T, S, K) vs the exact laws ``probs`` (T, n_states): per-plane means
    (z with the exact variance) and the joint law at every time (chi-square)."""
    n_rep = samples.shape[0]
    mean = np.einsum("tn,nsk->tsk", probs, states)
    var = np.einsum("tn,nsk->tsk", probs, states.astype(float) ** 2) - mean**2
    fixed = var < 1e-12
    assert np.allclose(samples.mean(axis=0)[fixed], mean[fixed]), f"{label}: frozen plane moved"
    normal = var * n_rep >= 5
    z = np.abs(samples.mean(axis=0) - mean)[normal] / np.sqrt(var[normal] / n_rep)
    assert z.max() < z_threshold(z.size), f"{label}: max |z| of the means {z.max():.2f}"
    index = rc.state_index(states)
    for t in range(samples.shape[1]):
        codes = [index.get(np.ascontiguousarray(s).tobytes()) for s in samples[:, t]]
        assert None not in codes, f"{label}: infeasible state"
        p = pooled_chi2(np.bincount(codes, minlength=len(states)), probs[t])
        assert p > P_MIN, f"{label}: joint law at time index {t}, chi-square p = {p:.2e}"


def two_sample_z(a, b):
    """z of the difference of means and of variances of two samples (R, ...) along axis 0."""
    na, nb = a.shape[0], b.shape[0]
    se_mean = np.sqrt(a.var(axis=0, ddof=1) / na + b.var(axis=0, ddof=1) / nb)

    def var_and_se2(x):
        n = x.shape[0]
        v = x.var(axis=0, ddof=1)
        m4 = ((x - x.mean(axis=0)) ** 4).mean(axis=0)
        return v, np.maximum(m4 - v**2 * (n - 3) / (n - 1), 0.0) / n

    va, sa = var_and_se2(a)
    vb, sb = var_and_se2(b)
    se_var = np.sqrt(sa + sb)
    with np.errstate(divide="ignore", invalid="ignore"):
        z_mean = np.where(se_mean > 0, (a.mean(axis=0) - b.mean(axis=0)) / se_mean, 0.0)
        z_var = np.where(se_var > 0, (va - vb) / se_var, 0.0)
    frozen = (se_mean == 0) & (a.mean(axis=0) != b.mean(axis=0))
    return np.where(frozen, np.inf, z_mean), z_var


def assert_same_law_as_tree(model, initial, times, capacity, replicas, seed, protocol=None):
    kwargs = {"capacity": capacity, "replicas": replicas, "protocol": protocol}
    kwargs.update(start_kwargs(initial))
    tree = simulate_kmc(model, times=times, seed=seed, algorithm="tree", **kwargs)
    comp = simulate_kmc(model, times=times, seed=seed + 1, algorithm="composition", **kwargs)
    a, b = comp.replicas * capacity, tree.replicas * capacity
    z_mean, z_var = two_sample_z(a, b)
    spread = (a.var(axis=0) + b.var(axis=0)) * replicas >= 10  # skip near-frozen planes
    z = np.concatenate([np.abs(z_mean).ravel(), np.abs(z_var[spread])])
    limit = z_threshold(z.size)
    assert np.all(np.isfinite(z_mean)), "a plane frozen in one algorithm moved in the other"
    assert z.max() < limit, (z.max(), limit, np.abs(z_mean).max(), np.abs(z_var[spread]).max())
    return comp, tree


# ============================================================================ white-box runs
def replicas_of(model, initial, capacity, times, replicas, seed, protocol=None, track=False):
    """``_Replica`` objects built exactly as ``simulate_kmc`` builds them (not yet run)."""
    start = start_kwargs(initial)
    counts0 = kmc_module.initial_counts(model, start.get("initial"), capacity, start.get("counts"))
    tables = rate_tables(model, capacity)
    protocol = Protocol.resolve(protocol, model.x, model.n_species)
    obs = np.asarray(times, dtype=float)
    chunks = kmc_module._chunks(protocol, obs, model.n_species)
    return [
        kmc_module._Replica(
            counts0, tables, capacity, chunks, obs.size, child, "composition", track
        )
        for child in np.random.SeedSequence(seed).spawn(replicas)
    ]


def run_white_box(model, initial, capacity, times, replicas, seed, protocol=None):
    """Integer counts (R, T, S, K) and the kernel counters summed over the replicas."""
    out = []
    counters = np.zeros(cr.N_STATS, dtype=np.int64)
    events = 0
    for replica in replicas_of(model, initial, capacity, times, replicas, seed, protocol):
        replica.advance()
        out.append(np.swapaxes(replica.out, 1, 2))
        counters += replica.work[-1]
        events += replica.events
    return np.stack(out), counters, events


def check_workspace(replica):
    """The work arrays after a call: blocks, groups and sums consistent with the state."""
    rate, block_of, pos, slots, start, gsum, upper, _, _ = replica.work
    tables = replica.tables
    _, p_up, p_down, *_ = replica.chunks[replica.chunk - 1]
    state = kmc_kernels.State(replica.counts, replica.occ)
    rates = kmc_kernels.Rates(tables.act, tables.mob, tables.sizes, p_up, p_down)
    n_planes = replica.counts.shape[0]
    exact = np.array([plane_rate(j, state, rates, None) for j in range(n_planes)])
    assert np.array_equal(rate, exact), "stored rates differ from the state's"
    assert start[0] == 0 and start[-1] == n_planes and np.all(np.diff(start) >= 0)
    assert np.array_equal(np.sort(slots), np.arange(n_planes)), "slots is not a permutation"
    assert np.array_equal(pos[slots], np.arange(n_planes))
    block_at = np.searchsorted(start, np.arange(n_planes), side="right") - 1
    assert np.array_equal(block_of[slots], block_at), "plane outside its block"
    e_top = math.frexp(rate_bound(rates))[1]
    for j in range(n_planes):
        want = 0 if exact[j] == 0 else 1 + min(e_top - math.frexp(exact[j])[1], cr.TAIL)
        assert block_of[j] == want, f"plane {j} of rate {exact[j]:g} in block {block_of[j]}"
        g = block_of[j] - 1
        if 0 <= g < cr.WINDOW:
            assert upper[g] / 2 <= exact[j] < upper[g]
    # Drift control bounds every sum's error by ~2^-36 of the total; a window group's members
    # are within a factor 2 of each other, so its sum is also accurate relative to itself.
    for g in range(cr.N_GROUPS):
        members = slots[start[g + 1] : start[g + 2]]
        if members.size == 0:
            assert gsum[g] == 0.0, "an empty group must sum to exactly zero"
        else:
            relative = 1e-9 if g < cr.WINDOW else 0.0
            assert math.isclose(
                gsum[g], exact[members].sum(), rel_tol=relative, abs_tol=1e-9 * exact.sum()
            ), (g, gsum[g], exact[members].sum())
    return block_of


# ============================================================================ systems
def _f_square(r):
    return r**2


def _g_linear(r):
    return 1.0 - r


# Mobility steps straddling the tail threshold (see test_tail_group_competes_with_window):
# g(k/6) for k = 0..6; bound R = L g(0) = 6, so E = 3 and the tail holds rates < 2^-61.
TAIL_STEPS = np.array([1.0, 2.0**-55, 2.0**-59, 2.0**-61, 2.0**-63, 2.0**-65, 0.0])


def _g_steps(u):
    return TAIL_STEPS[np.minimum(np.floor(np.asarray(u) * 6 + 1e-9).astype(int), 6)]


EXACT_CASES = {
    # monodisperse, frustrated mobility, top-heavy start: groups empty and refill constantly
    "mono": (Model.monodisperse(5, 0.5, alpha=1.0), [[0, 0, 2, 6, 6]], 8, (0.5, 2.0, 8.0), None),
    # general activity L f(n/L) = n^2 / L
    "general": (Model.general(4, 0.5, _f_square, _g_linear), [[0, 2, 6, 8]], 10, (0.5, 2, 8), None),
    # bidisperse, big grains (size 2) at the bottom
    "bidisperse": (
        Model.bidisperse(4, 0.5, alpha=2),
        [[0, 2, 2, 2], [2, 1, 0, 0]],
        6,
        (2.0, 10.0, 40.0),
        None,
    ),
    # taps: x = 0.9 for 1, then x = 0 for 1.5, twice; observed inside taps, at a switch, in rests
    "taps": (
        Model.monodisperse(5, 0.5, alpha=0.0),
        [[6, 4, 3, 1, 0]],
        8,
        (0.5, 1.0, 2.5, 3.0, 5.0),
        Protocol.taps(0.9, 1.0, 1.5, 2),
    ),
}


# ============================================================================ tests
def test_white_box_runs_are_simulate_kmc():
    model, counts, capacity, times, protocol = EXACT_CASES["taps"]
    run = simulate_kmc(
        model, counts=np.array(counts), times=times, capacity=capacity, replicas=5, seed=3,
        algorithm="composition", protocol=protocol,
    )  # fmt: skip
    mine, _, events = run_white_box(model, np.array(counts), capacity, times, 5, 3, protocol)
    assert np.array_equal(np.rint(run.replicas * capacity).astype(np.int64), mine)
    assert run.stats["events"] == events > 0
    assert run.metadata["algorithm"] == "composition"
    assert "composition" in kmc_module.ALGORITHMS


@pytest.mark.parametrize("name", list(EXACT_CASES))
def test_matches_exact_law_of_the_chain(name):
    model, counts, capacity, times, protocol = EXACT_CASES[name]
    counts = np.array(counts, dtype=np.int64)
    seed = 700 + list(EXACT_CASES).index(name)
    sample, counters, events = run_white_box(
        model, counts, capacity, times, N_EXACT, seed, protocol
    )
    states, probs = rc.exact_transient(model, counts, capacity, times, protocol)
    check_against_exact_law(sample, states, probs, name)
    assert counters[cr.STAT_TRIALS] >= events - counters[cr.STAT_TAIL]
    if name == "mono":  # window groups really do empty and refill in this system
        assert counters[cr.STAT_EMPTIED] > 1000 and counters[cr.STAT_REFILLED] > 1000


def test_tail_group_competes_with_window():
    """Rates on both sides of the tail threshold 2^-64 R in the same states: the tail (linear
    search with exact rates) and the lowest window groups (rejection) are both chosen often,
    and the law is the chain's.  13 grains in 3 planes of 6 sites: no plane is ever empty, so
    the one large mobility g(0) = 1 only sets the bound; every other move is slower than
    2^-55 and ones into planes of 4-5 grains fall in the tail."""
    model = Model.general(3, 0.5, lambda r: r, _g_steps)
    counts = np.array([[6, 5, 2]])
    times = (2.0**58, 2.0**60, 2.0**62)
    sample, counters, events = run_white_box(model, counts, 6, times, N_EXACT, 4321)
    tail = counters[cr.STAT_TAIL]
    assert 0.1 * events < tail < 0.9 * events, (tail, events)
    states, probs = rc.exact_transient(model, counts, 6, times)
    check_against_exact_law(sample, states, probs, "tail")


def test_jammed_planes_in_the_tail_same_law_as_tree():
    """alpha = 8 at density 0.95: the bulk planes' rates (~1e-70 of the largest) sit in the
    tail, planes join and leave it as the interface moves; same law as the tree."""
    model = Model.monodisperse(8, 0.5, alpha=8.0)
    rho = np.zeros(8)
    rho[:5] = 0.95
    times = [2e4, 2e5]  # ~10 and ~100 events: the jammed bulk barely moves
    (replica,) = replicas_of(model, rho, 20, times, 1, 17)
    replica.advance()
    blocks = check_workspace(replica)
    assert np.sum(blocks == 1 + cr.TAIL) >= 3  # jammed planes in the tail at the end
    assert np.sum((blocks > 0) & (blocks < 1 + cr.TAIL)) >= 3  # the interface in the window
    assert_same_law_as_tree(model, rho, times, capacity=20, replicas=3000, seed=31)


@pytest.mark.parametrize("kind", ["mono", "bidisperse", "taps"])
def test_same_law_as_tree(kind):
    if kind == "bidisperse":
        model = Model.bidisperse(8, 0.5, alpha=2.0)
        rho = np.zeros((2, 8))
        rho[0, :4], rho[1, :4] = 0.3, 0.15
        rho = counts_from_density(model, rho, capacity=30)  # 4.5 big grains per plane: whole grains
        times, protocol = [1.0, 10.0], None
    else:
        model = Model.monodisperse(8, 0.5, alpha=1.0)
        rho = np.zeros(8)
        rho[:4] = 0.6
        times, protocol = [2.0, 20.0], None
        if kind == "taps":
            protocol = Protocol.taps(x0=0.8, tau0=1.0, rest=2.0, n_taps=3)
            times = protocol.rest_ends()
    assert_same_law_as_tree(model, rho, times, capacity=30, replicas=4000, seed=11,
                            protocol=protocol)  # fmt: skip


def test_tracked_grains_same_law_as_tree():
    model = Model.monodisperse(10, 0.5)
    rho = np.zeros(10)
    rho[:5] = 0.5
    kwargs = {"capacity": 30, "replicas": 600, "track_grains": True}
    tree = simulate_kmc(model, rho, [1.0, 4.0], seed=5, algorithm="tree", **kwargs)
    comp = simulate_kmc(model, rho, [1.0, 4.0], seed=6, algorithm="composition", **kwargs)
    com = kinetic.centre_of_mass(model, comp.replicas).mean(axis=0)
    np.testing.assert_allclose(comp.tracers["mean_height"], com, rtol=1e-12)
    diff = comp.tracers["msd"] - tree.tracers["msd"]
    se = np.hypot(comp.tracers["msd_sem"], tree.tracers["msd_sem"])
    assert np.all(np.abs(diff) < 4 * se), (comp.tracers["msd"], tree.tracers["msd"], se)


def test_integer_conservation_and_workspace_invariants():
    model = Model.bidisperse(6, 0.7, alpha=2.0)
    counts = np.array([[5, 4, 3, 0, 0, 0], [2, 2, 1, 1, 0, 0]])
    protocol = Protocol.steps([3.0, 9.0], [[0.9, 0.3], [0.0, 0.0], [0.6, 1.0]])
    times = np.linspace(0.1, 30, 13)
    for replica in replicas_of(model, counts, 12, times, 8, 1, protocol):
        replica.advance()
        grains = replica.out  # (T, K, S)
        assert np.all(grains >= 0)
        assert np.all(grains.sum(axis=1) == counts.sum(axis=1))
        assert np.all(grains @ np.array([1, 2]) <= 12)
        check_workspace(replica)


def test_drift_control_resums_long_runs():
    """A run long enough for many re-summations: sums stay exact to ~1e-9 of each group."""
    model = Model.monodisperse(300, 0.5, alpha=1.0)
    rho = np.zeros(300)
    rho[:200] = np.linspace(0.9, 0.0, 200)
    (replica,) = replicas_of(model, rho, 100, [400.0], 1, 9)
    replica.advance()
    check_workspace(replica)
    assert replica.work[-1][cr.STAT_RESUMS] >= 3, replica.work[-1]
    assert replica.events > 150_000


def test_same_numbers_any_worker_count_and_seed():
    model = Model.monodisperse(10, 0.5)
    rho = np.zeros(10)
    rho[:5] = 0.5
    args = (model, rho, [0.5, 3.0])
    kw = {"capacity": 50, "replicas": 6, "algorithm": "composition"}
    one = simulate_kmc(*args, seed=42, workers=1, **kw)
    two = simulate_kmc(*args, seed=42, workers=2, **kw)
    other = simulate_kmc(*args, seed=43, workers=2, **kw)
    tree = simulate_kmc(*args, seed=42, workers=2, **{**kw, "algorithm": "tree"})
    assert np.array_equal(one.replicas, two.replicas)
    assert one.stats["events"] == two.stats["events"]
    assert not np.array_equal(one.replicas, other.replicas)
    assert not np.array_equal(one.replicas, tree.replicas)  # same chain, another stream


@pytest.mark.parametrize("track", [False, True])
def test_pickled_replica_resumes_bit_for_bit(monkeypatch, track):
    """Kernel calls return every 200 events: pausing after every call, pickling the replica
    and scrambling its work arrays changes nothing."""
    monkeypatch.setattr(kmc_module, "BLOCK_EVENTS", 200)
    model = Model.bidisperse(40, 0.5, alpha=2.0)
    rho = np.zeros((2, 40))
    rho[0, :25], rho[1, :25] = 0.2, 0.1
    times = [20.0, 60.0]
    protocol = Protocol.steps([30.0], [0.8, 0.3])
    (straight,) = replicas_of(model, rho, 200, times, 1, 8, protocol, track)
    straight.advance()
    assert straight.events > 20 * 200  # many returns inside chunks
    (replica,) = replicas_of(model, rho, 200, times, 1, 8, protocol, track)
    rng = np.random.default_rng(0)
    pauses = 0
    while not replica.done:
        calls = {"n": 0}

        def pause(calls=calls):
            calls["n"] += 1
            return calls["n"] > 1  # one kernel call, then pause

        replica.advance(pause)
        replica = pickle.loads(pickle.dumps(replica))
        for array in replica.work[:-1]:  # nothing carries over between calls
            array[...] = rng.integers(0, 3, array.shape)
        pauses += 1
    assert pauses > 20
    assert np.array_equal(replica.out, straight.out)
    assert replica.events == straight.events
    assert replica.rng.bit_generator.state == straight.rng.bit_generator.state
    if track:
        assert np.array_equal(replica.msd, straight.msd)
        assert np.array_equal(replica.members, straight.members)


def test_budget_interrupted_run_resumes_from_checkpoint(tmp_path, monkeypatch):
    """simulate_kmc stopped by max_wall_time and resumed from its checkpoint: same numbers."""
    monkeypatch.setattr(kmc_module, "BLOCK_EVENTS", 20_000)
    model = Model.monodisperse(2000, 0.5, alpha=1.0)
    rho = np.zeros(2000)
    rho[:1200] = 0.5
    times = np.linspace(5.0, 100.0, 20)
    kw = {"capacity": 1000, "replicas": 2, "workers": 2, "seed": 77, "algorithm": "composition"}
    simulate_kmc(model, rho, [0.01], **kw)  # compiled or loaded before the timing
    full = simulate_kmc(model, rho, times, **kw)
    assert full.stats["wall_time"] > 0.2, full.stats  # long enough for the budget to cut
    path = tmp_path / "cr.pkl"
    cut = simulate_kmc(model, rho, times, checkpoint=path, max_wall_time=0.1 * full.stats[
        "wall_time"], **kw)  # fmt: skip
    assert cut.status.startswith("budget") and cut.observed < times.size and path.is_file()
    resumed = simulate_kmc(model, rho, times, checkpoint=path, **kw)
    assert resumed.status == "success"
    assert np.array_equal(resumed.replicas, full.replicas)
    assert resumed.stats["events"] == full.stats["events"]


def test_a_replica_pickled_with_plain_tuple_work_arrays_resumes_bit_for_bit():
    """A checkpoint written before the work arrays were a ``Workspace`` holds a plain tuple;
    a replica paused, given such a tuple and resumed draws the same numbers as one never
    paused (the arrays' content is rebuilt by every call)."""
    model = Model.bidisperse(12, 0.4)
    initial = np.full((2, 12), 0.1)
    times = [0.5, 2.0, 8.0, 30.0]
    (whole,) = replicas_of(model, initial, 20, times, 1, seed=3)
    whole.advance()
    (paused,) = replicas_of(model, initial, 20, times, 1, seed=3)
    calls = iter(range(10**6))
    paused.advance(pause=lambda: next(calls) == 2)  # stop before the third kernel call
    assert 0 < paused.chunk < len(paused.chunks)
    paused.work = tuple(paused.work)  # the pre-Workspace layout, as an old checkpoint has it
    old = pickle.loads(pickle.dumps(paused))
    assert isinstance(old.work, cr.Workspace)
    old.advance()
    assert np.array_equal(old.out, whole.out) and old.events == whole.events
