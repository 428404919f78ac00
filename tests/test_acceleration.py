"""Bond-symmetric rate scaling (``simulate_kmc(acceleration=...)``, kinetic.acceleration).

What is checked, and against what:

* the construction: a bond's factor is unchanged by a hop across that bond, so the scaled
  generator of a tiny column satisfies detailed balance with the product measure (checked on
  the full generator, built from ``reference_chain``; a factor that reads one plane of the bond
  breaks it, which shows the check has power);
* ``acceleration=None`` is the exact chain, bit for bit: the same digest as the code before
  scaling existed, and a scaling that never scales reproduces the exact chain's numbers;
* the bookkeeping: settings validation, statistics, workers, checkpoint and resume, protocol
  switches resetting the factors, the guard;
* statistics (seeded; tolerances from the replicas' standard errors): the exact finite-L
  stationary law is kept (product measure by convolution in ``reference_chain``), the
  transient matches the exact chain, the long run follows the master equation to t = 1e12,
  and the error falls as the margin grows (a fitted slope).
"""

from __future__ import annotations

import hashlib
import itertools
import math
import pickle
import warnings

import numba
import numpy as np
import pytest
import reference_chain as rc
from helpers import general_model, loose
from scipy import stats

import kinetic
from kinetic import BondScaling, Model, Protocol, simulate_kmc, solve_master
from kinetic import kmc as kmc_module
from kinetic._kernels import bond_scaling as scaling_kernels
from kinetic._kernels import kmc as kmc_kernels
from kinetic._kernels import kmc_composition as composition_kernels
from kinetic._kernels.kmc import _plane_rate
from kinetic.acceleration import ScalingPlan
from kinetic.rates import rate_tables

bond_factor = getattr(kmc_kernels.bond_factor, "py_func", kmc_kernels.bond_factor)
after_move = getattr(kmc_kernels._after_scaled_move, "py_func", kmc_kernels._after_scaled_move)
plane_rate = getattr(_plane_rate, "py_func", _plane_rate)
FAMILY_ALPHA = 1e-3
NEVER = BondScaling(margin=1e300)  # scales nothing: the factors stay exactly 1


def z_threshold(n_comparisons: int) -> float:
    """Bonferroni |z| bound for a family-wise level FAMILY_ALPHA (never below 4)."""
    return max(4.0, float(stats.norm.isf(FAMILY_ALPHA / (2 * max(n_comparisons, 1)))))


def two_sample_z(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """z of the difference of two ensemble means over axis 0 (independent replicas)."""
    se = np.sqrt(a.var(axis=0, ddof=1) / a.shape[0] + b.var(axis=0, ddof=1) / b.shape[0])
    return (a.mean(axis=0) - b.mean(axis=0)) / se


def pooled_chi2(observed: np.ndarray, expected_prob: np.ndarray) -> float:
    """Chi-square p-value of counts against a law; bins expected below 5 pooled together."""
    expected = observed.sum() * expected_prob
    assert not np.any((expected_prob < 1e-300) & (observed > 0)), "an impossible occupancy"
    big = expected >= 5
    obs, exp = list(observed[big]), list(expected[big])
    if expected[~big].sum() > 0:
        obs.append(observed[~big].sum())
        exp.append(expected[~big].sum())
    obs, exp = np.array(obs, float), np.array(exp)
    if obs.size < 2:
        return 1.0
    return float(stats.chi2.sf(((obs - exp) ** 2 / exp).sum(), obs.size - 1))


def lowest_planes(replicas: np.ndarray, n: int = 10) -> np.ndarray:
    """1 - mean density of the lowest n planes per replica and time."""
    return 1.0 - replicas[..., 0, :n].mean(axis=-1)


# ============================================================================ settings
@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("margin", 0.0), ("margin", -1.0), ("margin", float("inf")), ("margin", "100"),
        ("reservoir", -0.1), ("stage_ratio", 1.0), ("stage_ratio", 0.5),
        ("guard_imbalance", 0.0), ("guard_imbalance", 1.5), ("guard_firings", 0),
        ("guard_firings", 2.5), ("collective", 1), ("collective", "yes"),
    ],
)  # fmt: skip
def test_bad_settings_name_the_field(field, value):
    with pytest.raises(ValueError, match=f"BondScaling.{field} must be"):
        BondScaling(**{field: value})


def test_bad_acceleration_arguments():
    model = Model.monodisperse(6, 0.3)
    rho = loose(6, 3)
    with pytest.raises(ValueError, match="acceleration must be None, 'bond-scaling'"):
        simulate_kmc(model, rho, [1.0], capacity=10, acceleration="fast")
    with pytest.raises(ValueError, match="not available with algorithm 'rejection'"):
        simulate_kmc(model, rho, [1.0], capacity=10, algorithm="rejection", acceleration=NEVER)


@pytest.mark.slow  # long: runs in CI with -m slow
def test_default_settings_are_recorded():
    model = Model.monodisperse(6, 0.3)
    run = simulate_kmc(model, loose(6, 3), [1.0], capacity=10, seed=1, acceleration="bond-scaling")
    assert run.metadata["acceleration"] == {"method": "bond-scaling", **vars(BondScaling())}
    exact = simulate_kmc(model, loose(6, 3), [1.0], capacity=10, seed=1)
    assert exact.metadata["acceleration"] is None
    assert "bond_factors" not in exact.stats


# ============================================================================ construction
def _kernel_counts(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(counts (K, S), occupied sites (K,)) in the kernels' layout from (S, K) counts."""
    counts = np.ascontiguousarray(np.asarray(n).T).astype(np.int64)
    return counts, counts @ np.ones(counts.shape[1], dtype=np.int64)


@pytest.mark.parametrize("kind", ["monodisperse", "bidisperse"])
def test_a_hop_across_a_bond_leaves_its_factor_unchanged(kind, rng):
    """The factor reads only what the bond's own hops conserve (the property that keeps
    detailed balance); random states, random stage tables, every feasible hop."""
    model = Model.monodisperse(6, 0.4) if kind == "monodisperse" else Model.bidisperse(6, 0.4)
    sizes = model.sizes.astype(np.int64)
    capacity = 12
    for _ in range(200):
        n = rng.integers(0, 4, size=(model.n_species, model.n_planes))
        if np.any(sizes @ n > capacity):
            continue
        sigma = rng.uniform(1e-6, 1.0, size=(model.n_species, 2 * capacity + 1))
        allow = rng.choice([1.0, 3.0, 1e4, np.inf], size=model.n_planes - 1)
        counts = np.ascontiguousarray(n.T)
        occ = counts @ sizes
        for _, i, source, target in rc.transitions(model, n, capacity):
            moved = counts.copy()
            moved[source, i] -= 1
            moved[target, i] += 1
            k = min(source, target)
            after = bond_factor(k, moved, moved @ sizes, sigma, allow)
            assert after == bond_factor(k, counts, occ, sigma, allow)


@pytest.mark.parametrize("algorithm", ["tree", "composition"])
@pytest.mark.parametrize("kind", ["monodisperse", "bidisperse"])
def test_kernels_keep_every_factor_and_plane_rate_current(algorithm, kind, rng):
    """After any number of hops, in pieces of a few events, every factor is the stage table's
    value at the current state and the kernel's stored plane rates include the factors: a
    factor left stale by a hop next to its bond would depend on the path, not the state, and
    break detailed balance by an amount too small for a statistical test to see."""
    n_planes, capacity = 12, 20
    model = (
        Model.monodisperse(n_planes, 0.3)
        if kind == "monodisperse"
        else Model.bidisperse(n_planes, 0.3)
    )
    tables = rate_tables(model, capacity)
    n0 = kmc_module.counts_from_density(
        model, np.full((model.n_species, n_planes), 0.2), capacity=capacity
    )
    counts = np.ascontiguousarray(n0.T).astype(np.int64)
    occ = counts @ tables.sizes
    p_up, p_down = model.x / (1 + model.x), 1 / (1 + model.x)
    sigma = rng.uniform(0.05, 1.0, size=(model.n_species, 2 * capacity + 1))
    allow = rng.choice([1.0, 2.0, np.inf], size=n_planes - 1)
    bond = np.ones(n_planes - 1)
    kmc_kernels.set_bond_factors(bond, counts, occ, sigma, allow)
    fires = np.zeros((2, n_planes - 1), dtype=np.int64)
    guard = np.array([1.0, 1e18, 0.0])  # a guard that never trips
    scaling = kmc_kernels.Scaling(bond, sigma, fires, guard, allow)
    state = kmc_kernels.State(counts, occ)
    rates = kmc_kernels.Rates(tables.act, tables.mob, tables.sizes, p_up, p_down)
    generator = np.random.default_rng(5)
    members = np.zeros((1, 1, 1), dtype=np.int32)
    tree = np.zeros(2 * 16)
    work = composition_kernels.workspace(n_planes)
    t, moved_total = 0.0, 0
    for _ in range(60):
        if algorithm == "tree":
            t, moved, _ = kmc_kernels.advance_tree(
                state, rates, tree, t, math.inf, 7, generator, False, members, scaling
            )
            stored = tree[16 : 16 + n_planes]
        else:
            t, moved, _ = composition_kernels.advance_composition(
                state, rates, t, math.inf, 7, generator, False, members, scaling, work
            )
            stored = work.rate
        moved_total += moved
        expected = [bond_factor(k, counts, occ, sigma, allow) for k in range(n_planes - 1)]
        assert np.array_equal(bond, expected), "a factor is stale"
        exact = [plane_rate(j, state, rates, bond) for j in range(n_planes)]
        np.testing.assert_allclose(stored, exact, rtol=1e-12, err_msg="a plane rate is stale")
    assert moved_total == 60 * 7 and np.all(counts.sum(axis=0) == n0.sum(axis=1))


def _scaled_generator(model, states, capacity, factor):
    """Generator of the chain with every hop across bond k multiplied by factor(k, state)."""
    index = rc.state_index(states)
    q = np.zeros((len(states), len(states)))
    for a, state in enumerate(states):
        for rate, i, source, target in rc.transitions(model, state, capacity):
            new = state.copy()
            new[i, source] -= 1
            new[i, target] += 1
            b = index[new.tobytes()]
            scaled = rate * factor(min(source, target), state)
            q[a, b] += scaled
            q[a, a] -= scaled
    return q


@pytest.mark.parametrize("which", ["monodisperse", "general"])
def test_scaled_generator_keeps_the_product_measure_exactly(which, rng):
    """pi Q = 0 for the product measure pi, with factors from random stage tables; a factor
    that reads plane k alone (not a bond invariant) breaks it by many orders of magnitude."""
    model = Model.monodisperse(4, 0.4) if which == "monodisperse" else general_model(4, 0.4)
    capacity, n_grains = 4, 7
    states, pi = rc.exact_stationary_distribution(model, n_grains, capacity)
    states = states[:, None, :]  # (n_states, S = 1, K)
    sigma = rng.uniform(1e-3, 1.0, size=(1, 2 * capacity + 1))
    allow = rng.uniform(1.0, 3.0, size=model.n_planes - 1)

    def invariant(k, state):
        counts, occ = _kernel_counts(state)
        return bond_factor(k, counts, occ, sigma, allow)

    def broken(k, state):
        return sigma[0, state[0, k]]

    residual = np.abs(pi @ _scaled_generator(model, states, capacity, invariant)).max()
    rate_scale = np.abs(np.diag(_scaled_generator(model, states, capacity, invariant))).max()
    assert residual < 1e-13 * rate_scale
    broken_residual = np.abs(pi @ _scaled_generator(model, states, capacity, broken)).max()
    assert broken_residual > 1e-4 * rate_scale


def test_scaled_plane_rates_are_the_chain_rates_times_the_bond_factors(rng):
    model = Model.bidisperse(5, 0.3)
    capacity = 10
    tables = rate_tables(model, capacity)
    n = np.array([[3, 2, 1, 0, 2], [1, 2, 0, 1, 0]])
    counts, occ = np.ascontiguousarray(n.T), np.ascontiguousarray(n.T) @ tables.sizes
    bond = rng.uniform(0.01, 1.0, size=model.n_planes - 1)
    xs = model.x
    p_up, p_down = xs / (1 + xs), 1 / (1 + xs)
    expected = np.zeros(model.n_planes)
    for rate, _, source, target in rc.transitions(model, n, capacity):
        expected[source] += rate * bond[min(source, target)]
    state = kmc_kernels.State(counts, occ)
    rates = kmc_kernels.Rates(tables.act, tables.mob, tables.sizes, p_up, p_down)
    got = [plane_rate(j, state, rates, bond) for j in range(model.n_planes)]
    np.testing.assert_allclose(got, expected, rtol=1e-12)


def test_bond_rates_are_the_two_plane_gap_bound():
    """c/V of a lone bond against the spectral gap of its two-plane chain (Poincare: c/V >=
    gap, equal for one grain), and the reservoir term only ever lowers the rate."""
    model = Model.monodisperse(4, 0.3, alpha=1.0)
    capacity = 20
    tables = rate_tables(model, capacity)
    x = 0.3
    p_up, p_down = x / (1 + x), 1 / (1 + x)
    bare = np.zeros(2 * capacity + 1)
    scaling_kernels.bond_relaxation_rates(tables.act[0], tables.mob[0], 1, p_up, p_down, 0.0, bare)
    floored = np.zeros_like(bare)
    scaling_kernels.bond_relaxation_rates(
        tables.act[0], tables.mob[0], 1, p_up, p_down, 0.5, floored
    )
    act, mob = tables.act[0], tables.mob[0]
    for m in range(1, 2 * capacity):
        ns = np.arange(max(0, m - capacity), min(m, capacity) + 1)
        q = np.zeros((ns.size, ns.size))
        for a, n in enumerate(ns):
            if a > 0:
                q[a, a - 1] = act[n] * p_up * mob[m - n]  # a grain up: n -> n - 1
            if a < ns.size - 1:
                q[a, a + 1] = act[m - n] * p_down * mob[n]  # a grain down: n -> n + 1
            q[a, a] = -q[a].sum()
        gap = -np.sort(np.linalg.eigvals(q).real)[-2]
        assert gap <= bare[m] * (1 + 1e-9) <= 1.3 * gap, m
    assert bare[1] == pytest.approx(model.species[0].mobility(np.array([0.0]))[0], rel=1e-12)
    assert np.all(floored <= bare) and np.any(floored < bare)
    assert bare[0] == 0.0 and bare[2 * capacity] == 0.0  # nothing to relax


# ============================================================================ exact path
# The digest of the exact chain's numbers for a fixed battery of runs, produced by the code of
# commit cca6e4e - before bond scaling existed - with these versions of NumPy and Numba
# (their random streams and floating point define the bits).
EXACT_DIGEST = "efb66df2031518be185a36a7567e85569f69a0940fe0a01e543552e0f3afebe9"
DIGEST_VERSIONS = ("2.4.6", "0.68.1")


def _exact_battery_digest() -> str:
    digest = hashlib.sha256()
    mono = Model.monodisperse(12, 0.4, alpha=1.0)
    bi = Model.bidisperse(12, 0.4, alpha=2.0)
    rho_b = np.zeros((2, 12))
    rho_b[0, :8], rho_b[1, :8] = 0.3, 0.1
    taps = Protocol.taps(0.4, 1.0, 3.0, 3)
    for model, rho in ((mono, loose(12, 8)), (bi, rho_b)):
        for algorithm, track, protocol in itertools.product(
            ("tree", "composition", "rejection"), (False, True), (None, taps)
        ):
            run = simulate_kmc(
                model, rho, [0.5, 2.0, 7.0, 11.5], capacity=30, replicas=3, seed=2026,
                algorithm=algorithm, track_grains=track, protocol=protocol, workers=1,
            )  # fmt: skip
            digest.update(run.replicas.tobytes())
            if run.tracers is not None:
                digest.update(run.tracers["msd"].tobytes())
                digest.update(run.tracers["mean_height"].tobytes())
            digest.update(str(run.stats["events"]).encode())
    return digest.hexdigest()


@pytest.mark.skipif(
    (np.__version__, numba.__version__) != DIGEST_VERSIONS,
    reason=f"the recorded digest is for NumPy/Numba {DIGEST_VERSIONS}; other versions may "
    "draw other bits (the never-scaling test below still runs)",
)
def test_exact_chain_is_bit_for_bit_what_it_was_before_scaling():
    assert _exact_battery_digest() == EXACT_DIGEST


@pytest.mark.parametrize("algorithm", ["tree", "composition"])
def test_a_scaling_that_never_scales_is_the_exact_chain_bit_for_bit(algorithm):
    model = Model.monodisperse(12, 0.3)
    taps = Protocol.steps([30.0], [0.3, 0.6])
    kwargs = dict(capacity=30, replicas=3, seed=5, algorithm=algorithm, track_grains=True)
    for protocol in (None, taps):
        exact = simulate_kmc(model, loose(12, 8), [1.0, 40.0, 1e3], protocol=protocol, **kwargs)
        never = simulate_kmc(
            model, loose(12, 8), [1.0, 40.0, 1e3], protocol=protocol, acceleration=NEVER,
            **kwargs,
        )  # fmt: skip
        assert np.array_equal(exact.replicas, never.replicas)
        assert np.array_equal(exact.tracers["msd"], never.tracers["msd"])
        assert exact.stats["events"] == never.stats["events"]
        assert np.all(never.stats["bond_factors"] == 1.0) and never.stats["stages"] == 0


# ============================================================================ bookkeeping
def test_statistics_of_an_accelerated_run():
    model = Model.monodisperse(20, 0.2)
    times = [1.0, 10.0, 1e4, 1e6]
    run = simulate_kmc(model, loose(20, 10), times, capacity=50, replicas=3, seed=3,
                       acceleration="bond-scaling")  # fmt: skip
    s = run.stats
    assert s["bond_factors"].shape == (4, 19)
    assert s["scaling_min"].shape == s["scaling_median"].shape == s["scaled_bonds"].shape == (4,)
    assert np.all((s["bond_factors"] > 0) & (s["bond_factors"] <= 1))
    assert s["scaled_bonds"][0] == 0 and s["scaling_min"][0] == 1.0  # before any stage
    assert s["scaled_bonds"][-1] > 0 and s["scaling_min"][-1] < 0.1  # long after
    assert np.all(s["scaling_min"] <= s["scaling_median"])
    assert s["stages"] > 0 and s["events"] > 0 and s["guard_trips"] >= 0
    exact_events = simulate_kmc(model, loose(20, 10), [1e6], capacity=50, seed=3).stats
    assert s["events"] / 3 < exact_events["events"] / 2  # to 1e6 in half the exact events


@pytest.mark.parametrize("algorithm", ["tree", "composition"])
def test_accelerated_runs_do_not_depend_on_workers(algorithm):
    model = Model.monodisperse(15, 0.2)
    kwargs = dict(capacity=40, replicas=5, seed=8, algorithm=algorithm, acceleration="bond-scaling")
    one = simulate_kmc(model, loose(15, 8), [10.0, 1e5], workers=1, **kwargs)
    two = simulate_kmc(model, loose(15, 8), [10.0, 1e5], workers=2, **kwargs)
    other = simulate_kmc(model, loose(15, 8), [10.0, 1e5], workers=2, **{**kwargs, "seed": 9})
    assert np.array_equal(one.replicas, two.replicas)
    assert np.array_equal(one.stats["bond_factors"], two.stats["bond_factors"])
    assert not np.array_equal(one.replicas, other.replicas)


def test_interrupted_accelerated_run_resumes_bit_for_bit(tmp_path, monkeypatch):
    monkeypatch.setattr(kmc_module, "BLOCK_EVENTS", 5_000)  # many pause points
    model = Model.monodisperse(30, 0.1)
    times = np.logspace(-1, 10, 12)
    kwargs = dict(capacity=200, replicas=2, seed=4, workers=2, acceleration="bond-scaling",
                  track_grains=True)  # fmt: skip
    simulate_kmc(model, loose(30, 15), [0.1], **kwargs)  # compiled before the timing
    full = simulate_kmc(model, loose(30, 15), times, **kwargs)
    path = tmp_path / "run.pkl"
    budget = 0.2 * full.stats["wall_time"]
    cut = simulate_kmc(model, loose(30, 15), times, checkpoint=path, max_wall_time=budget,
                       **kwargs)  # fmt: skip
    assert cut.status.startswith("budget") and path.is_file()
    saved = pickle.loads(path.read_bytes())
    assert saved["partial"], "the budget must stop the run mid-way"
    for stop in range(2, 52):  # the budget covers the whole run: raise it to go on
        resumed = simulate_kmc(model, loose(30, 15), times, checkpoint=path,
                               max_wall_time=stop * budget, **kwargs)  # fmt: skip
        if resumed.success:
            break
    assert resumed.success
    assert np.array_equal(resumed.replicas, full.replicas)
    assert np.array_equal(resumed.tracers["msd"], full.tracers["msd"])
    for key in ("events", "stages", "guard_trips"):
        assert resumed.stats[key] == full.stats[key]
    assert np.array_equal(resumed.stats["bond_factors"], full.stats["bond_factors"])
    assert np.array_equal(
        resumed.stats["scaling_error_density"], full.stats["scaling_error_density"]
    )
    with pytest.raises(ValueError, match="belongs to a different run"):
        simulate_kmc(model, loose(30, 15), times, checkpoint=path,
                     **{**kwargs, "acceleration": BondScaling(margin=50.0)})  # fmt: skip


def test_a_protocol_switch_resets_every_factor():
    """Scaled long before a switch, all factors are 1 right after it (a new quench)."""
    model = Model.monodisperse(20, 0.2)
    switch = 1e6
    protocol = Protocol.steps([switch], [0.2, 0.3])
    times = [0.9 * switch, switch * (1 + 1e-9), 1e8]
    run = simulate_kmc(model, loose(20, 10), times, capacity=50, replicas=4, seed=2,
                       protocol=protocol, acceleration="bond-scaling")  # fmt: skip
    assert run.stats["scaled_bonds"][0] > 0
    assert np.all(run.stats["bond_factors"][1] == 1.0)
    assert run.stats["scaled_bonds"][2] > 0


def test_guard_bookkeeping():
    """A hop is counted on its bond; a scaled bond trips once it has guard[1] hops whose net
    transfer exceeds guard[0] of them; an unscaled bond, or too few hops, never trips."""
    n_planes = 4
    counts = np.array([[3], [2], [0], [0]], dtype=np.int64)
    occ = counts[:, 0].copy()
    sigma = np.full((1, 9), 0.5)
    guard = np.array([0.5, 4.0])
    bond = np.array([0.5, 1.0, 0.5])
    fires = np.zeros((2, n_planes - 1), dtype=np.int64)
    state = kmc_kernels.State(counts, occ)
    scaling = kmc_kernels.Scaling(bond, sigma, fires, guard, np.ones(n_planes - 1))
    # three down hops across bond 0 (plane 1 -> 0): counted, below the firing threshold
    for _ in range(3):
        assert after_move(1, 0, state, scaling) == -1
    assert fires[:, 0].tolist() == [0, 3]
    assert after_move(1, 0, state, scaling) == 0  # 4 hops, net 4
    fires[:] = 0
    for _ in range(4):  # bond 1 is unscaled (factor 1): never trips
        after_move(2, 1, state, scaling)
    fires[:] = 0
    bond[1] = 0.5
    for source, target in [(1, 2), (2, 1), (1, 2), (2, 1)]:  # balanced: never trips
        assert after_move(source, target, state, scaling) == -1
    # the neighbouring factors follow the stage table; an empty bond is 1
    assert bond[0] == 0.5 and bond[2] == 1.0


def test_the_guard_restarts_the_clock_of_a_collapsing_column():
    """Too small a margin scales the bonds of a column that is still collapsing; a tight
    guard sees the net flow through them, restarts the clock and recovers the exact chain's
    density, a disabled guard lets the lag through (many standard errors)."""
    model = Model.monodisperse(30, 0.5)
    rho = loose(30, 25, 0.6)
    kwargs = dict(capacity=100, replicas=16)
    exact = simulate_kmc(model, rho, [1e4], seed=2, **kwargs)
    # the per-bond rule alone (collective=False): the collective criterion would not scale
    # this collapsing column at all
    tight = BondScaling(margin=10.0, guard_imbalance=0.05, guard_firings=50, collective=False)
    off = BondScaling(margin=10.0, guard_imbalance=1.0, collective=False)
    with pytest.warns(kinetic.ScalingErrorWarning):  # the scaling-error estimate sees it too
        guarded = simulate_kmc(model, rho, [1e4], seed=1, acceleration=tight, **kwargs)
    with pytest.warns(kinetic.ScalingErrorWarning):
        unguarded = simulate_kmc(model, rho, [1e4], seed=1, acceleration=off, **kwargs)
    assert guarded.stats["guard_trips"] > 0
    assert unguarded.stats["guard_trips"] == 0
    reference = lowest_planes(exact.replicas)
    assert abs(two_sample_z(lowest_planes(guarded.replicas), reference)[0]) < 4
    assert two_sample_z(lowest_planes(unguarded.replicas), reference)[0] > 8


def test_relaxation_rates_are_shared_per_gravity_ratio():
    model = Model.monodisperse(5, 0.3)
    plan = ScalingPlan(BondScaling(), rate_tables(model, 10), 10)
    up, down = np.array([0.3 / 1.3]), np.array([1 / 1.3])
    assert plan.rates(up, down) is plan.rates(up.copy(), down.copy())
    zero = plan.rates(np.array([0.0]), np.array([1.0]))
    assert np.all(zero == 0.0)  # x = 0: no bond is in equilibrium, nothing is scaled


# ============================================================================ statistics
@pytest.mark.parametrize("which", ["monodisperse", pytest.param("general", marks=pytest.mark.slow)])
def test_the_exact_finite_L_stationary_law_is_kept(which):
    """K = 10, L = 10, where the finite-L law differs visibly from mean field: the accelerated
    ensemble (default settings) matches the product law by t = 1500, when the exact chain has
    equilibrated, and later: per-plane means and second moments within standard errors, and
    each plane's whole occupancy law (chi-square)."""
    model = Model.monodisperse(10, 0.5, alpha=1.0) if which == "monodisperse" else general_model(10)
    capacity, replicas = 10, 3000
    counts = kmc_module.counts_from_density(model, loose(10, 10, 0.3), capacity=capacity)
    n_grains = int(counts.sum())
    mean, var, laws = rc.product_law_moments(model, n_grains, capacity, marginals=True)
    times = [1500.0, 1e6]
    run = simulate_kmc(model, counts=counts, times=times, capacity=capacity, replicas=replicas,
                       seed=61, acceleration="bond-scaling")  # fmt: skip
    n = run.replicas[:, :, 0, :] * capacity  # (R, T, K) grain counts
    assert run.stats["scaled_bonds"][-1] > 0  # the law is kept while bonds are scaled
    limit = z_threshold(2 * len(times) * model.n_planes)
    z_mean = (n.mean(axis=0) - mean) / np.sqrt(var / replicas)
    second = n**2
    z_second = (second.mean(axis=0) - (var + mean**2)) / (
        second.std(axis=0, ddof=1) / np.sqrt(replicas)
    )
    assert np.abs(z_mean).max() < limit, np.abs(z_mean).max(axis=1)
    assert np.abs(z_second).max() < limit, np.abs(z_second).max(axis=1)
    counts_int = np.rint(n).astype(int)
    p_values = [
        pooled_chi2(np.bincount(counts_int[:, t, k], minlength=capacity + 1), laws[k])
        for t in range(len(times))
        for k in range(model.n_planes)
    ]
    assert min(p_values) > FAMILY_ALPHA / len(p_values), min(p_values)
    # power: the mean-field stationary profile is more than twice the bound away
    mean_field = kinetic.stationary_profile(model, n_grains / capacity).reshape(-1) * capacity
    assert np.abs((mean_field - mean) / np.sqrt(var / replicas)).max() > 2 * limit


@pytest.mark.slow  # long: runs in CI with -m slow
def test_error_falls_as_the_margin_grows():
    """A collapsing column (x = 0.5) against the exact chain, per-bond rule alone
    (``collective=False``, which scales this column): the largest relative error of
    1 - <rho_0..9> over t <= 1e4 falls steeply with the margin (fitted log-log slope), and at
    the largest margin it is within the standard errors."""
    model = Model.monodisperse(30, 0.5)
    rho = loose(30, 25, 0.6)
    times = np.logspace(1, 4, 7)
    kwargs = dict(capacity=100, replicas=64)
    exact = lowest_planes(simulate_kmc(model, rho, times, seed=71, **kwargs).replicas)
    margins = np.array([10.0, 20.0, 40.0, 80.0])
    errors, worst_z, warned = [], [], []
    for margin in margins:
        settings = BondScaling(margin=margin, collective=False)
        with warnings.catch_warnings(record=True) as caught:  # the run's own error estimate
            warnings.simplefilter("always", kinetic.ScalingErrorWarning)
            run = simulate_kmc(model, rho, times, seed=72, acceleration=settings, **kwargs)
        warned.append(any(w.category is kinetic.ScalingErrorWarning for w in caught))
        fast = lowest_planes(run.replicas)
        errors.append(np.abs(fast.mean(axis=0) / exact.mean(axis=0) - 1.0).max())
        worst_z.append(np.abs(two_sample_z(fast, exact)).max())
    slope = np.polyfit(np.log(margins), np.log(errors), 1)[0]
    assert np.all(np.diff(errors) < 0), errors
    assert slope < -1.0, (slope, errors)
    assert worst_z[0] > 8 and worst_z[-1] < z_threshold(times.size), worst_z
    assert warned[0], "the run that is 8+ standard errors off did not warn"


@pytest.mark.slow
def test_transient_matches_the_exact_chain():
    """K = 40, x = 0.18, L = 200 from the loose uniform start to t = 3e5 (the exact chain's
    reach): two-sample z-tests, at every observation time, of the lowest planes' density, the
    bulk density, the energy and the tracers' mean-square displacement and mean height,
    accelerated (default settings, tree and composition) against exact."""
    model = Model.monodisperse(40, 0.18)
    rho = np.full(40, 0.375)
    times = np.logspace(0, np.log10(3e5), 12)
    kwargs = dict(capacity=200, replicas=48, track_grains=True)
    exact = simulate_kmc(model, rho, times, seed=81, **kwargs)
    observables = {
        "lowest": lambda r: lowest_planes(r.replicas),
        "bulk": lambda r: kinetic.bulk_density(model, r.replicas),
        "energy": lambda r: kinetic.energy(model, r.replicas),
    }
    for algorithm, seed in (("tree", 82), ("composition", 83)):
        fast = simulate_kmc(model, rho, times, seed=seed, algorithm=algorithm,
                            acceleration="bond-scaling", **kwargs)  # fmt: skip
        assert fast.stats["events"] < exact.stats["events"] / 10
        limit = z_threshold(2 * 5 * times.size)
        for name, observable in observables.items():
            z = two_sample_z(observable(fast), observable(exact))
            assert np.abs(z).max() < limit, (algorithm, name, z)
        for name in ("msd", "mean_height"):
            se = np.hypot(fast.tracers[f"{name}_sem"], exact.tracers[f"{name}_sem"])[:, 0]
            z = (fast.tracers[name] - exact.tracers[name])[:, 0] / se
            assert np.abs(z).max() < limit, (algorithm, name, z)


@pytest.mark.slow
@pytest.mark.parametrize("x", [0.1, 0.18])
def test_long_run_follows_the_master_equation_to_1e12(x):
    """K = 40, M = 15, uniform start, L = 1000, through t = 1e12 with default settings.

    The exact chain's own mean sits O(1/L) off the ODE (measured: about -0.65 % of
    1 - <rho_0..9> at L = 1000 for x = 0.1, many standard errors with 32 replicas), so the
    test removes that bias by Richardson extrapolation from L = 500 and 1000:
    2 KMC(1000) - KMC(500) must match the ODE within the combined standard errors, for
    1 - <rho_0..9> and the bulk density at every time in [1e6, 1e12]; and KMC(1000) itself
    stays within 1.5 % of the ODE."""
    model = Model.monodisperse(40, x)
    times = np.logspace(6, 12, 13)
    counts = {
        L: kmc_module.counts_from_density(model, np.full(40, 0.375), capacity=L)
        for L in (500, 1000)
    }
    ode = solve_master(model, counts[1000] / 1000, times, rtol=1e-8, atol=1e-12, top_tolerance=1.0)
    reference = {"lowest": lowest_planes(ode.density), "bulk": kinetic.bulk_density(model, ode)}
    samples = {}
    for L, seed in ((500, 91), (1000, 92)):
        run = simulate_kmc(model, counts=counts[L], times=times, capacity=L, replicas=32, seed=seed,
                           acceleration="bond-scaling")  # fmt: skip
        assert run.success
        samples[L] = {
            "lowest": lowest_planes(run.replicas),
            "bulk": kinetic.bulk_density(model, run.replicas),
        }
    limit = z_threshold(2 * times.size)
    for name, ref in reference.items():
        big, small = samples[1000][name], samples[500][name]
        mean_big, mean_small = big.mean(axis=0), small.mean(axis=0)
        se_big = big.std(axis=0, ddof=1) / np.sqrt(big.shape[0])
        se_small = small.std(axis=0, ddof=1) / np.sqrt(small.shape[0])
        z = (2 * mean_big - mean_small - ref) / np.hypot(2 * se_big, se_small)
        assert np.abs(z).max() < limit, (name, z)
    relative = samples[1000]["lowest"].mean(axis=0) / reference["lowest"] - 1.0
    assert np.abs(relative).max() < 0.015, relative


@pytest.mark.slow
def test_bidisperse_transient_matches_the_exact_chain():
    """Big and small grains (reversible only to O(1/L), so nothing is exact by construction):
    segregation index, bulk density and both centres of mass against the exact chain."""
    model = Model.bidisperse(20, 0.1, alpha=2.0)
    rho = np.zeros((2, 20))
    rho[0, :12], rho[1, :12] = 0.3, 0.1
    times = np.logspace(0, 6, 9)
    kwargs = dict(capacity=100, replicas=200)
    exact = simulate_kmc(model, rho, times, seed=101, **kwargs)
    fast = simulate_kmc(model, rho, times, seed=102, acceleration="bond-scaling", **kwargs)
    assert fast.stats["events"] < exact.stats["events"] / 2
    limit = z_threshold(4 * times.size)
    for observable in (
        lambda d: kinetic.segregation_index(model, d),
        lambda d: kinetic.bulk_density(model, d),
        lambda d: kinetic.centre_of_mass(model, d)[..., 0],
        lambda d: kinetic.centre_of_mass(model, d)[..., 1],
    ):
        z = two_sample_z(observable(fast.replicas), observable(exact.replicas))
        assert np.abs(z).max() < limit, z


# ============================================================================ collective rule
def _scaled_mean_field_slowest_time(model, rho, factors):
    """1 / (smallest nonzero relaxation rate) of the mean-field master equation linearised
    at ``rho`` with every flux across bond k multiplied by ``factors[k]``: the column's own
    slowest mode under scaling, independent of the RC-ladder bound the rule uses."""
    species = model.species[0]
    p_up, p_down = model.x / (1 + model.x), 1 / (1 + model.x)

    def drift(r):
        f, g = species.activity(r), species.mobility(r)
        flux = factors * (f[:-1] * p_up * g[1:] - f[1:] * p_down * g[:-1])
        out = np.zeros_like(r)
        out[:-1] -= flux
        out[1:] += flux
        return out

    n, h = rho.size, 1e-7
    jac = np.empty((n, n))
    for j in range(n):
        step = np.zeros(n)
        step[j] = h
        jac[:, j] = (drift(rho + step) - drift(rho - step)) / (2 * h)
    rates = np.sort(-np.linalg.eigvals(jac).real)
    return 1.0 / rates[1]  # rates[0] ~ 0: mass conservation


@pytest.mark.parametrize("x", [0.8, 0.95])
def test_a_run_of_scaled_bonds_is_not_slowed_below_its_collective_relaxation(x):
    """A loose column at its stationary profile, at an age where the per-bond rule scales
    every bond: with the collective criterion the scaled column's slowest mode (mean field,
    linearised, computed directly from the master equation's Jacobian) stays
    ``collective_margin`` times faster than the age; the per-bond rule alone slows it far
    beyond (the issue's
    failure: bonds in series relax together, ~n^2 times more slowly than one)."""
    n_planes, capacity, margin = 30, 1000, 100.0
    model = Model.monodisperse(n_planes, x)
    rho = kinetic.stationary_profile(model, 12.0).reshape(-1)
    tables = rate_tables(model, capacity)
    p_up, p_down = np.array([x / (1 + x)]), np.array([1 / (1 + x)])
    unscaled = _scaled_mean_field_slowest_time(model, rho, np.ones(n_planes - 1))
    reference = (np.array([0.0, 1e30]), np.stack([rho, rho]))
    for collective in (True, False):
        settings = BondScaling(margin=margin, collective=collective)
        plan = ScalingPlan(settings, tables, capacity, reference)
        lam = plan.rates(p_up, p_down)[0]
        bonds = np.rint(capacity * (rho[:-1] + rho[1:])).astype(int)
        age = 1e3 * margin / lam[bonds].min()  # every bond a candidate of the per-bond rule
        assert age > 10 * margin * unscaled  # the unscaled column is long equilibrated
        sigma = np.minimum(1.0, margin / (age * lam[bonds]))
        allow = plan.allowances(p_up, p_down, 1.0, age, n_planes)
        factors = np.minimum(1.0, allow * sigma)
        slowest = _scaled_mean_field_slowest_time(model, rho, factors)
        bound = age / settings.collective_margin
        if collective:
            assert np.count_nonzero(factors < 1.0) > n_planes // 2  # it still scales
            assert slowest <= bound, (slowest, bound)
        else:
            assert slowest > 3 * bound, (slowest, bound)


def test_collective_allowances_are_a_function_of_time_only():
    """The allowance of a bond reads the reference column (a deterministic function of time)
    and the stage, never the replica's state; the factor is then a bond invariant (see the
    hop tests above), so the stationary law is kept exactly.  Two replicas in different
    states get the same allowances at the same stage."""
    model = Model.monodisperse(20, 0.3)
    capacity = 50
    counts = kmc_module.counts_from_density(model, loose(20, 10), capacity=capacity)
    from kinetic.acceleration import ScalingClock, reference_column

    reference = reference_column(model, counts / capacity, Protocol.constant(0.3), 1e6)
    plan = ScalingPlan(BondScaling(), rate_tables(model, capacity), capacity, reference)
    clocks = [ScalingClock(plan, 20) for _ in range(2)]
    p_up, p_down = np.array([0.3 / 1.3]), np.array([1 / 1.3])
    generator = np.random.default_rng(3)
    for clock in clocks:
        clock.start_segment(0, 0.0, p_up, p_down)
    for _ in range(40):
        for clock in clocks:
            state = np.ascontiguousarray(counts.T).copy()
            generator.shuffle(state)  # any state at all
            clock.next_stage(state, state[:, 0].copy())
        assert np.array_equal(clocks[0].allow, clocks[1].allow)
    assert np.isfinite(clocks[0].allow).any()  # something is scaled by then


def _accuracy_observables(model, density):
    """The issue's observables on replica densities (R, T, S, K): name -> (R, T)."""
    out = {
        "lowest": 1.0 - kinetic.lowest_planes_density(model, density, 10),
        "bulk": kinetic.bulk_density(model, density),
        "energy": kinetic.energy(model, density),
    }
    com = kinetic.centre_of_mass(model, density)
    for i in range(model.n_species):
        out[f"com{i}"] = com[..., i]
    return out


def _worst_z(model, fast, exact):
    """Largest two-sample |z| over the observables and times, and how many were compared."""
    a = _accuracy_observables(model, fast.replicas)
    b = _accuracy_observables(model, exact.replicas)
    worst, n = 0.0, 0
    for name in a:
        with np.errstate(invalid="ignore", divide="ignore"):
            z = two_sample_z(a[name], b[name])
        z = z[np.isfinite(z)]
        n += z.size
        worst = max(worst, float(np.abs(z).max(initial=0.0)))
    return worst, n


# name: (model, start densities (S, K) or (K,), capacity, t_end, protocol)
_REGIMES = {
    "loose x=0.8": (lambda: Model.monodisperse(40, 0.8), lambda: np.full(40, 0.4), 10, 1e3, None),
    "dense x=0.1": (lambda: Model.monodisperse(16, 0.1), lambda: np.full(16, 0.5), 20, 1e4, None),
    "general x=0.8": (lambda: general_model(16, 0.8), lambda: np.full(16, 0.4), 20, 1e3, None),
    "bidisperse x=0.5": (
        lambda: Model.bidisperse(16, 0.5, alpha=2.0), lambda: np.stack([np.full(16, 0.2),
        np.full(16, 0.1)]), 20, 1e3, None,
    ),
    "quench 0.8 -> 0.1": (
        lambda: Model.monodisperse(16, 0.8), lambda: np.full(16, 0.4), 20, 1e3,
        Protocol.steps([30.0], [0.8, 0.1]),
    ),
}  # fmt: skip


@pytest.mark.parametrize("regime", sorted(_REGIMES))
def test_default_scaling_matches_the_exact_chain(regime):
    """At the default settings the accelerated ensemble agrees with the exact chain at every
    observation time (1 - <rho_0..9>, bulk density, energy, centre of mass), 64 replicas
    each, independent seeds; Bonferroni bound over all comparisons (at least 4)."""
    make_model, start, capacity, t_end, protocol = _REGIMES[regime]
    model = make_model()
    counts = kmc_module.counts_from_density(model, start(), capacity=capacity)
    times = np.logspace(0, np.log10(t_end), 8)
    kwargs = dict(capacity=capacity, replicas=64, protocol=protocol)
    exact = simulate_kmc(model, counts=counts, times=times, seed=111, **kwargs)
    fast = simulate_kmc(
        model, counts=counts, times=times, seed=112, acceleration="bond-scaling", **kwargs
    )
    worst, n = _worst_z(model, fast, exact)
    assert worst < z_threshold(n), (regime, worst)
    assert fast.stats["events"] <= 1.05 * exact.stats["events"]  # never more than exact


def test_the_per_bond_rule_alone_lags_in_a_loose_column():
    """Power of the regime tests: the loose column of the fast test, accelerated with the
    per-bond rule alone (``collective=False``, the rule before the collective criterion),
    is many standard errors off the exact chain."""
    make_model, start, capacity, t_end, protocol = _REGIMES["loose x=0.8"]
    model = make_model()
    counts = kmc_module.counts_from_density(model, start(), capacity=capacity)
    times = np.logspace(0, np.log10(t_end), 8)
    kwargs = dict(capacity=capacity, replicas=64, protocol=protocol)
    exact = simulate_kmc(model, counts=counts, times=times, seed=111, **kwargs)
    with pytest.warns(kinetic.ScalingErrorWarning, match="exceeds the tolerance"):
        old = simulate_kmc(model, counts=counts, times=times, seed=112,
                           acceleration=BondScaling(collective=False), **kwargs)  # fmt: skip
    worst, n = _worst_z(model, old, exact)
    assert worst > 2 * z_threshold(n), worst


def _block(n_planes, mass, level):
    rho = np.zeros(n_planes)
    rho[: round(mass / level)] = level
    return rho


_GRID = {
    **{f"x={x}": (x, 1.0, "uniform", None) for x in (0.05, 0.1, 0.3, 0.5, 0.7, 0.9, 0.95)},
    **{f"alpha={a}": (0.5, a, "uniform", None) for a in (0.5, 2.0, 3.0)},
    "fill x=0.3": (0.3, 1.0, "fill", None),
    "dense x=0.5": (0.5, 1.0, "dense", None),
    "ramp": (0.1, 1.0, "uniform", Protocol.ramp([0.1, 0.5, 0.9], 100.0)),
}


@pytest.mark.slow
@pytest.mark.parametrize("case", sorted(_GRID))
def test_default_scaling_matches_the_exact_chain_on_the_grid(case):
    """The part-1 grid at small size (K = 40, L = 10, t = 1 .. 1e3, 64 replicas each): the
    accelerated ensemble at the defaults against the exact chain, every observable and time
    (``benchmarks/bench_scaling_accuracy.py --all`` runs the larger version)."""
    x, alpha, start, protocol = _GRID[case]
    model = Model.monodisperse(40, x, alpha=alpha)
    rho = {
        "uniform": np.full(40, 0.4),
        "fill": _block(40, 16.0, 0.6),
        "dense": _block(40, 16.0, 0.9),
    }[start]
    counts = kmc_module.counts_from_density(model, rho, capacity=10)
    times = np.logspace(0, 3, 8)
    kwargs = dict(capacity=10, replicas=64, protocol=protocol)
    exact = simulate_kmc(model, counts=counts, times=times, seed=121, **kwargs)
    fast = simulate_kmc(
        model, counts=counts, times=times, seed=122, acceleration="bond-scaling", **kwargs
    )
    worst, n = _worst_z(model, fast, exact)
    assert worst < z_threshold(n), (case, worst)


def test_without_a_reference_column_nothing_is_scaled_and_it_says_so(monkeypatch):
    """If the master equation of the reference column fails, the run warns and is the exact
    chain (every factor 1), never scaled without the collective bound."""
    monkeypatch.setattr(kmc_module, "reference_column", lambda *args: None)
    model = Model.monodisperse(20, 0.2)
    kwargs = dict(capacity=50, replicas=2, seed=3)
    with pytest.warns(RuntimeWarning, match="no bond is scaled"):
        run = simulate_kmc(model, loose(20, 10), [1.0, 1e4], acceleration="bond-scaling", **kwargs)
    assert np.all(run.stats["bond_factors"] == 1.0) and np.all(run.stats["scaled_bonds"] == 0)
    # the stages still cut the kernel calls (a new waiting time is drawn there, exact by
    # memorylessness), so the numbers are the exact chain's law, not its bits
