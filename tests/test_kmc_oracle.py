"""The KMC engine against an independent oracle of the particle chain.

``reference_chain`` implements the chain of docs/physics.md ("The particle model behind the
equations") from the description alone: a slow direct-method Gillespie, the chain's generator on
tiny systems (exact transient law by matrix exponentials) and the product-form stationary law of
one-species models.  The first group of tests checks the oracle against itself and against
hand-computed rates; the second compares ``kinetic.simulate_kmc`` with it, distribution against
distribution, with tolerances from the sampling errors.

Statistical thresholds: every test draws with fixed seeds; chi-square tests pass above
``P_MIN``; z-scores pass below a Bonferroni threshold for a family-wise level ``FAMILY_ALPHA``
over the comparisons made by that test (never below 4).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import pytest
import reference_chain as rc
from helpers import start_kwargs
from scipy import stats

import kinetic
from kinetic import Model, Protocol, Species, UserFunction

P_MIN = 1e-4
FAMILY_ALPHA = 1e-3
N_REF = 2000  # reference replicas (pure Python, ~10 us per event)
N_ENGINE = 4000  # engine replicas
ALGORITHMS = ("tree", "rejection")


# ============================================================================ statistics
def z_threshold(n_comparisons: int) -> float:
    return max(4.0, float(stats.norm.isf(FAMILY_ALPHA / (2 * max(n_comparisons, 1)))))


def pooled_chi2(observed: np.ndarray, expected_prob: np.ndarray) -> tuple[float, int]:
    """One-sample chi-square p-value; bins with expected count < 5 are pooled.

    Fails outright if a sample falls in a bin of probability zero (an impossible state).
    """
    observed = np.asarray(observed, dtype=float)
    n = observed.sum()
    expected = n * np.asarray(expected_prob, dtype=float)
    impossible = (expected_prob <= 1e-300) & (observed > 0)
    assert not np.any(impossible), f"{int(observed[impossible].sum())} samples in impossible bins"
    big = expected >= 5
    obs = list(observed[big])
    exp = list(expected[big])
    rest_obs, rest_exp = observed[~big].sum(), expected[~big].sum()
    if rest_exp > 0:
        if rest_exp >= 5 or not exp:
            obs.append(rest_obs)
            exp.append(rest_exp)
        else:  # merge the small remainder into the smallest kept bin
            k = int(np.argmin(exp))
            obs[k] += rest_obs
            exp[k] += rest_exp
    obs, exp = np.array(obs), np.array(exp)
    if obs.size < 2:
        return 1.0, int(obs.size)
    stat = float(((obs - exp) ** 2 / exp).sum())
    return float(stats.chi2.sf(stat, obs.size - 1)), int(obs.size)


def two_sample_chi2(a: np.ndarray, b: np.ndarray) -> float:
    """Homogeneity chi-square of two integer samples; categories with < 10 pooled counts merged."""
    values = np.union1d(a, b)
    table = np.array([[np.sum(a == v) for v in values], [np.sum(b == v) for v in values]], float)
    keep = table.sum(axis=0) >= 10
    cols = [table[:, keep]]
    if np.any(~keep):
        cols.append(table[:, ~keep].sum(axis=1, keepdims=True))
    table = np.hstack(cols)
    table = table[:, table.sum(axis=0) > 0]
    if table.shape[1] < 2:
        return 1.0
    return float(stats.chi2_contingency(table, correction=False).pvalue)


def joint_codes(samples: np.ndarray, states: np.ndarray) -> np.ndarray:
    """Index in ``states`` of each sample state (shape (R, S, K)); fails on an unknown state."""
    index = rc.state_index(states)
    codes = np.empty(len(samples), dtype=np.int64)
    for r, s in enumerate(np.ascontiguousarray(samples, dtype=np.int64)):
        code = index.get(s.tobytes())
        assert code is not None, f"sample state {s.tolist()} is not a feasible state"
        codes[r] = code
    return codes


def check_against_law(samples, states, probs, label: str) -> None:
    """Samples (R, T, S, K) vs exact laws ``probs`` (T, n_states): means, n_0 and the joint law."""
    n_rep, n_times = samples.shape[:2]
    exact_mean = np.einsum("tn,nsk->tsk", probs, states)
    exact_var = np.einsum("tn,nsk->tsk", probs, states.astype(float) ** 2) - exact_mean**2
    sample_mean = samples.mean(axis=0)
    se = np.sqrt(np.maximum(exact_var, 0.0) / n_rep)
    fixed = exact_var < 1e-12
    assert np.allclose(sample_mean[fixed], exact_mean[fixed], atol=1e-9), f"{label}: fixed plane"
    # the normal approximation needs enough spread; rarely-visited planes (a handful of samples
    # off the modal count) are left to the chi-square tests below
    normal = exact_var * n_rep >= 5
    z = np.abs(sample_mean - exact_mean)[normal] / se[normal]
    limit = z_threshold(z.size)
    assert z.max() < limit, (
        f"{label}: max |z| of per-plane means {z.max():.2f} >= {limit:.2f}\n"
        f"sample means\n{sample_mean}\nexact means\n{exact_mean}"
    )
    for t in range(n_times):
        codes = joint_codes(samples[:, t], states)
        p, _ = pooled_chi2(np.bincount(codes, minlength=len(states)), probs[t])
        assert p > P_MIN, f"{label}: joint law at time index {t}, chi-square p = {p:.2e}"
        for i in range(states.shape[1]):
            top = int(states[:, i, 0].max())
            law0 = np.bincount(states[:, i, 0], weights=probs[t], minlength=top + 1)
            obs0 = np.bincount(samples[:, t, i, 0], minlength=top + 1)
            assert obs0.size == law0.size, f"{label}: n_0 beyond the feasible range"
            p, _ = pooled_chi2(obs0, law0)
            assert p > P_MIN, f"{label}: law of n_0 (species {i}, time index {t}), p = {p:.2e}"


def check_two_samples(a: np.ndarray, b: np.ndarray, label: str) -> None:
    """Two samples (R, T, S, K): per-plane means (z) and the law of n_0 (chi-square)."""
    mean_a, mean_b = a.mean(axis=0), b.mean(axis=0)
    var_a, var_b = a.var(axis=0, ddof=1), b.var(axis=0, ddof=1)
    se = np.sqrt(var_a / len(a) + var_b / len(b))
    fixed = se < 1e-12
    assert np.array_equal(mean_a[fixed], mean_b[fixed]), f"{label}: frozen planes differ"
    normal = var_a * len(a) + var_b * len(b) >= 10  # rare planes: left to the chi-square
    z = np.abs(mean_a - mean_b)[normal] / se[normal]
    # The reference samples are fixed, so an unlucky one (say 3.5 sigma off on one plane) would
    # fail many engine seeds at a per-test Bonferroni level; the family is therefore every
    # two-sample comparison in this file.  The exact-law tests keep the per-test level.
    limit = z_threshold(z.size * len(CASES) * len(ALGORITHMS))
    assert z.max() < limit, (
        f"{label}: max two-sample |z| {z.max():.2f} >= {limit:.2f}\nA\n{mean_a}\nB\n{mean_b}"
    )
    for t in range(a.shape[1]):
        for i in range(a.shape[2]):
            p = two_sample_chi2(a[:, t, i, 0], b[:, t, i, 0])
            assert p > P_MIN, f"{label}: two-sample chi-square of n_0 (t {t}, species {i}) {p:.2e}"


# ============================================================================ test systems
def _f_square(r):
    return r**2


def _g_linear(r):
    return 1.0 - r


@dataclass(frozen=True)
class Case:
    model: Model
    counts: tuple
    capacity: int
    times: tuple
    protocol: Protocol | None = None

    @property
    def initial(self) -> np.ndarray:
        return np.array(self.counts, dtype=np.int64)


def _overfill_prone_model(n_planes: int) -> Model:
    """Two species of sizes 1 and 2 with mobilities that do not vanish at u = (L-1)/L."""
    small = Species("small", 1.0, 0.7, kinetic.Identity(), UserFunction(_g_linear))
    big = Species("big", 2.0, 0.9, kinetic.Identity(), UserFunction(lambda u: (1 - u) ** 2))
    return Model(n_planes, (small, big), "custom")


BIDISPERSE = Model.bidisperse(4, 0.5, alpha=2)
CASES = {
    # monodisperse, frustrated mobility, top-heavy start
    "mono_alpha1": Case(
        Model.monodisperse(5, 0.5, alpha=1.0), ((0, 0, 2, 6, 6),), 8, (0.5, 2.0, 8.0)
    ),
    # monodisperse, simple exclusion ("naive" mobility)
    "mono_alpha0": Case(
        Model.monodisperse(5, 0.5, alpha=0.0), ((0, 0, 2, 6, 6),), 8, (0.3, 1.0, 4.0)
    ),
    # general activity: L f(n/L) = n^2/L differs from n
    "general": Case(Model.general(4, 0.5, _f_square, _g_linear), ((0, 2, 6, 8),), 10, (0.5, 2, 8)),
    # bidisperse (small, big of size 2), big grains at the bottom
    "bidisperse": Case(BIDISPERSE, ((0, 2, 2, 2), (2, 1, 0, 0)), 6, (2.0, 10.0, 40.0)),
    # taps: x = 0.9 for 1, then x = 0 for 1.5, twice; observed inside taps, at a switch, at
    # the end of a rest
    "taps": Case(
        Model.monodisperse(5, 0.5, alpha=0.0),
        ((6, 4, 3, 1, 0),),
        8,
        (0.5, 1.0, 2.5, 3.0, 5.0),
        Protocol.taps(0.9, 1.0, 1.5, 2),
    ),
    # per-species steps on the bidisperse model (x_small, x_big) per segment
    "bidisperse_steps": Case(
        BIDISPERSE,
        ((2, 2, 1, 1), (2, 1, 0, 0)),
        6,
        (1.0, 2.0, 6.0),
        Protocol.steps([1.0, 3.0], [[0.9, 0.2], [0.0, 0.0], [0.6, 1.0]]),
    ),
    # sizes 1 and 2 with mobilities 1-u and (1-u)^2: overfilling moves have g > 0, only the
    # overfill rule forbids them (in the bidisperse model g_big((L-1)/L) ~ 1e-7 hides it)
    "custom_overfill": Case(_overfill_prone_model(4), ((0, 1, 2, 2), (2, 2, 0, 0)), 5, (0.5, 2, 6)),
}
CASE_SEEDS = {name: 1000 + k for k, name in enumerate(CASES)}


@functools.cache
def reference_sample(name: str) -> np.ndarray:
    case = CASES[name]
    return rc.reference_replicas(
        case.model,
        case.initial,
        case.capacity,
        case.times,
        N_REF,
        CASE_SEEDS[name],
        case.protocol,
    )


@functools.cache
def exact_law(name: str):
    case = CASES[name]
    return rc.exact_transient(case.model, case.initial, case.capacity, case.times, case.protocol)


# one-species systems with a product-form stationary law, and the time T at which the chain
# started from the most probable state is within total variation 1e-3 of it
STATIONARY = {
    "mono_alpha0": (Model.monodisperse(4, 0.5, alpha=0.0), 8, 6, 20.0),
    "mono_alpha1": (Model.monodisperse(4, 0.5, alpha=1.0), 8, 6, 60.0),
    "general": (Model.general(4, 0.5, _f_square, _g_linear), 12, 8, 40.0),
}


@functools.cache
def stationary_setup(name: str):
    model, n_grains, capacity, t_late = STATIONARY[name]
    states, pi = rc.exact_stationary_distribution(model, n_grains, capacity)
    start = states[np.argmax(pi)][None, :]
    _, p_late = rc.exact_transient(model, start, capacity, [t_late])
    tv = 0.5 * np.abs(p_late[0] - pi).sum()
    return model, capacity, states, pi, start, t_late, tv


# ============================================================================ oracle self-checks
def test_hand_computed_rates_bidisperse():
    """Every channel of one bidisperse state, by hand: BEFORE-move occupancy, overfill, walls."""
    x_small, x_big, L = 0.5, 0.25, 4
    model = Model.bidisperse(3, x_small, alpha=2, x_big=x_big)
    counts = np.array([[1, 0, 2], [1, 1, 0]])  # occupied sites u = (3, 2, 2)

    def d_small(u):
        return (1 - u) * math.exp(-1 / (1 - u))

    def d_big(u):
        return (1 - u) ** 2 * math.exp(-2 / (1 - u))

    pu_s, pd_s = x_small / (1 + x_small), 1 / (1 + x_small)
    pu_b, pd_b = x_big / (1 + x_big), 1 / (1 + x_big)
    up, down = rc.chain_rates(model, counts, L)
    expected_up = np.array(
        [
            [1 * pu_s * d_small(2 / 4), 0.0, 0.0],  # small: 0 -> 1 (u_1 = 2); plane 2: the lid
            [1 * pu_b * d_big(2 / 4), 1 * pu_b * d_big(2 / 4), 0.0],  # big: 0 -> 1, 1 -> 2
        ]
    )
    expected_down = np.array(
        [
            [0.0, 0.0, 2 * pd_s * d_small(2 / 4)],  # small: floor; two grains 2 -> 1
            [0.0, 0.0, 0.0],  # big 1 -> 0 would overfill plane 0 (3 + 2 > 4) although g > 0
        ]
    )
    assert d_big(3 / 4) > 0  # the overfill rule, not the mobility, forbids big 1 -> 0
    np.testing.assert_allclose(up, expected_up, rtol=1e-13, atol=0)
    np.testing.assert_allclose(down, expected_down, rtol=1e-13, atol=0)
    # with room below (u = (2, 2, 2)) the big grain on plane 1 may go down, with its own p_down
    _, down = rc.chain_rates(model, np.array([[0, 0, 2], [1, 1, 0]]), L)
    assert math.isclose(down[1, 1], 1 * pd_b * d_big(2 / 4), rel_tol=1e-13)
    assert down[1, 0] == 0.0


def test_hand_computed_rates_general_activity():
    """``L f(n/L)`` for a non-identity activity, and the plain ``n`` for the identity."""
    L, x = 4, 0.6
    model = Model.general(3, x, _f_square, _g_linear)
    up, down = rc.chain_rates(model, np.array([[2, 1, 0]]), L)
    pu, pd = x / (1 + x), 1 / (1 + x)
    # plane 0: L f(2/4) = 4 * 1/4 = 1; plane 1: L f(1/4) = 1/4
    np.testing.assert_allclose(up[0], [1.0 * pu * (1 - 1 / 4), 0.25 * pu * (1 - 0), 0.0])
    np.testing.assert_allclose(down[0], [0.0, 0.25 * pd * (1 - 2 / 4), 0.0])
    mono = Model.monodisperse(3, x, alpha=0.0)
    up, down = rc.chain_rates(mono, np.array([[3, 2, 0]]), L)
    np.testing.assert_allclose(up[0], [3 * pu * (1 - 2 / 4), 2 * pu * 1.0, 0.0], rtol=1e-14)
    np.testing.assert_allclose(down[0], [0.0, 2 * pd * (1 - 3 / 4), 0.0], rtol=1e-14)


@pytest.mark.parametrize(
    ("model", "n_grains", "capacity"),
    [
        (Model.monodisperse(4, 0.5, alpha=1.0), 8, 6),
        (Model.monodisperse(4, 0.3, alpha=0.0), 9, 5),
        (Model.monodisperse(3, 0.8, alpha=2.0, d0=0.7), 7, 4),
        (Model.general(4, 0.6, _f_square, _g_linear), 10, 6),
        (Model.general(3, 0.9, np.sqrt, lambda r: (1 - r) ** 2), 6, 4),
    ],
    ids=["alpha1", "alpha0", "alpha2_d0", "general_sq_lin", "general_sqrt_sq"],
)
def test_product_form_detailed_balance(model, n_grains, capacity):
    """pi(a) q(a->b) = pi(b) q(b->a) on every transition; pi is the generator's null vector."""
    states, pi = rc.exact_stationary_distribution(model, n_grains, capacity)
    assert np.all(states.sum(axis=1) == n_grains)
    assert np.all((states >= 0) & (states <= capacity))
    assert len({s.tobytes() for s in states}) == len(states)
    n_all = sum(
        1
        for s in np.ndindex(*([capacity + 1] * model.n_planes))
        if sum(s) == n_grains  # brute-force count of the state space
    )
    assert len(states) == n_all
    assert np.all(pi > 0) and math.isclose(pi.sum(), 1.0)
    index = rc.state_index(states[:, None, :])
    checked = 0
    for a, state in enumerate(states):
        for rate, _, source, target in rc.transitions(model, state[None, :], capacity):
            new = state.copy()
            new[source] -= 1
            new[target] += 1
            b = index[new[None, :].tobytes()]
            back = {(s, t): r for r, _, s, t in rc.transitions(model, new[None, :], capacity)}.get(
                (target, source)
            )
            assert back is not None, f"no reverse move of {state} -> {new}"
            np.testing.assert_allclose(pi[a] * rate, pi[b] * back, rtol=1e-9)
            checked += 1
    assert checked > len(states)
    q = rc.generator(model, states[:, None, :], capacity)
    assert np.abs(q.T @ pi).max() < 1e-12 * np.abs(q).max()


def test_generator_stationary_law_bidisperse_is_a_law():
    """The bidisperse null vector is a positive law annihilated by Q^T (used by engine tests)."""
    states, pi = rc.stationary_from_generator(Model.bidisperse(4, 0.8), [4, 2], 6)
    q = rc.generator(Model.bidisperse(4, 0.8), states, 6)
    assert np.all(pi > 0) and math.isclose(pi.sum(), 1.0)
    assert np.abs(q.T @ pi).max() < 1e-12
    # big grains (alpha = 2) end on top relative to small ones: plane-by-plane big fraction rises
    mean = np.einsum("n,nsk->sk", pi, states)
    ratio = mean[1] / mean[0]
    assert np.all(np.diff(ratio) > 0)


@pytest.mark.parametrize("name", list(CASES))
def test_reference_matches_exact_transient_law(name):
    """The Gillespie (incl. protocol switches) samples the chain's exact law exp(Q^T t) p0."""
    states, probs = exact_law(name)
    check_against_law(reference_sample(name), states, probs, f"reference {name}")


@pytest.mark.parametrize("name", list(STATIONARY))
def test_reference_long_time_law_matches_product_form(name):
    """Replicas at a late time (TV distance to pi < 1e-3, computed exactly) follow pi."""
    model, capacity, states, pi, start, t_late, tv = stationary_setup(name)
    assert tv < 1e-3
    sample = rc.reference_replicas(model, start, capacity, [t_late], N_REF, 77)[:, 0, 0]
    p, _ = pooled_chi2(np.bincount(joint_codes(sample[:, None, :], states[:, None, :]),
                                   minlength=len(states)), pi)  # fmt: skip
    assert p > P_MIN, f"joint law: chi-square p = {p:.2e}"
    law0 = np.bincount(states[:, 0], weights=pi, minlength=capacity + 1)
    p, _ = pooled_chi2(np.bincount(sample[:, 0], minlength=capacity + 1), law0)
    assert p > P_MIN, f"law of n_0: chi-square p = {p:.2e}"


def test_reference_time_average_matches_product_form():
    """One long run, sampled every 5 relaxation times: histogram of n_0 against pi."""
    model, capacity, states, pi, start, _, _ = stationary_setup("mono_alpha0")
    spacing = 15.0  # relaxation time 1/gap = 3.1 for this system
    times = spacing * np.arange(1, 1501)
    run = rc.reference_run(model, start, capacity, times, np.random.default_rng(5))[:, 0]
    law0 = np.bincount(states[:, 0], weights=pi, minlength=capacity + 1)
    p, _ = pooled_chi2(np.bincount(run[:, 0], minlength=capacity + 1), law0)
    assert p > P_MIN, f"time-averaged law of n_0: chi-square p = {p:.2e}"
    mean_energy = float(pi @ (states * np.arange(model.n_planes)).sum(axis=1))
    energy = (run * np.arange(model.n_planes)).sum(axis=1)
    se = energy.std(ddof=1) / math.sqrt(len(energy))
    assert abs(energy.mean() - mean_energy) < 4 * se


def test_reference_conserves_grains_and_never_overfills():
    """Integer counts, conserved per species, >= 0, and u_j <= L at every sampled time."""
    model, L = _overfill_prone_model(4), 5
    initial = np.array([[2, 2, 1, 2], [1, 1, 2, 1]])  # u = (4, 4, 5, 4): crowded
    times = np.linspace(0.0, 30.0, 301)
    runs = rc.reference_replicas(model, initial, L, times, 20, 3)
    assert runs.dtype.kind == "i"
    assert np.array_equal(runs[:, 0], np.broadcast_to(initial, runs[:, 0].shape))
    assert np.all(runs.sum(axis=-1) == initial.sum(axis=-1))
    assert np.all(runs >= 0)
    occupied = np.einsum("s,rtsk->rtk", [1, 2], runs)
    assert occupied.max() <= L
    assert len({r.tobytes() for r in runs.reshape(-1, 2, 4)}) > 20  # it does move
    # the exact generator stays inside the feasible space too
    rc.generator(model, rc.enumerate_states(model, initial.sum(axis=1), L), L)


def test_reference_x_zero_only_moves_down():
    """With x = 0 (a rest) the potential energy sum_j j n_j never increases."""
    model = Model.monodisperse(5, 0.0, alpha=0.0)
    times = np.linspace(0.0, 20.0, 401)
    runs = rc.reference_replicas(model, np.array([[1, 2, 3, 4, 4]]), 5, times, 10, 8)
    energy = (runs[:, :, 0] * np.arange(5)).sum(axis=-1)
    assert np.all(np.diff(energy, axis=1) <= 0)
    assert np.all(energy[:, -1] < energy[:, 0])


# ============================================================================ engine vs oracle
def engine_counts(model, initial, capacity, times, replicas, seed, algorithm, **kw):
    """Run the engine and return its per-replica integer counts, shape (R, T, S, K)."""
    traj = kinetic.simulate_kmc(
        model,
        times=np.asarray(times, dtype=float),
        capacity=capacity,
        replicas=replicas,
        seed=seed,
        algorithm=algorithm,
        **start_kwargs(initial),
        **kw,
    )
    shape = (replicas, len(times), model.n_species, model.n_planes)
    assert traj.replicas is not None and traj.replicas.shape == shape
    scaled = np.asarray(traj.replicas) * capacity
    counts = np.rint(scaled)
    assert np.abs(scaled - counts).max() < 1e-9, "replicas * capacity is not integer-valued"
    return counts.astype(np.int64), traj


def refuses(model: Model, algorithm: str) -> bool:
    """The rejection algorithm (acceptance probability g per attempt) is documented to need the
    identity activity; for other f the engine must refuse cleanly instead of running."""
    return algorithm == "rejection" and not all(
        isinstance(s.activity, kinetic.Identity) for s in model.species
    )


@pytest.mark.parametrize("algorithm", ALGORITHMS)
@pytest.mark.parametrize("name", list(CASES))
def test_engine_matches_exact_law_and_reference(name, algorithm):
    """Per-plane means and laws of the engine vs the exact law and vs the reference sample."""
    case = CASES[name]
    seed = 50_000 + 10 * CASE_SEEDS[name] + ALGORITHMS.index(algorithm)
    if refuses(case.model, algorithm):
        with pytest.raises(ValueError, match="rejection"):
            engine_counts(case.model, case.initial, case.capacity, case.times, 10, seed, algorithm)
        return
    counts, _ = engine_counts(
        case.model,
        case.initial,
        case.capacity,
        case.times,
        N_ENGINE,
        seed,
        algorithm,
        protocol=case.protocol,
    )
    states, probs = exact_law(name)
    check_against_law(counts, states, probs, f"engine {algorithm} {name} vs exact law")
    check_two_samples(counts, reference_sample(name), f"engine {algorithm} {name} vs reference")


@pytest.mark.parametrize("algorithm", ALGORITHMS)
@pytest.mark.parametrize("name", list(STATIONARY))
def test_engine_long_time_law_matches_product_form(name, algorithm):
    """Engine replicas at a late time against the exact product-form stationary law."""
    model, capacity, states, pi, start, t_late, tv = stationary_setup(name)
    assert tv < 1e-3
    if refuses(model, algorithm):
        with pytest.raises(ValueError, match="rejection"):
            engine_counts(model, start, capacity, [t_late], 10, 1, algorithm)
        return
    counts, _ = engine_counts(
        model, start, capacity, [t_late], N_ENGINE, 4242 + ALGORITHMS.index(algorithm), algorithm
    )
    sample = counts[:, 0, 0]
    codes = joint_codes(sample[:, None, :], states[:, None, :])
    p, _ = pooled_chi2(np.bincount(codes, minlength=len(states)), pi)
    assert p > P_MIN, f"joint law: chi-square p = {p:.2e}"
    law0 = np.bincount(states[:, 0], weights=pi, minlength=capacity + 1)
    p, _ = pooled_chi2(np.bincount(sample[:, 0], minlength=capacity + 1), law0)
    assert p > P_MIN, f"law of n_0: chi-square p = {p:.2e}"
    check_against_law(counts, states[:, None, :], pi[None, :], f"{name} stationary means")


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_engine_bidisperse_long_time_law(algorithm):
    """Bidisperse: no product form; the engine at T = 800 vs the generator's null vector."""
    model, L = Model.bidisperse(4, 0.8), 6
    states, pi = rc.stationary_from_generator(model, [4, 2], L)
    start = states[np.argmax(pi)]
    _, p_late = rc.exact_transient(model, start, L, [800.0])
    assert 0.5 * np.abs(p_late[0] - pi).sum() < 1e-3
    counts, _ = engine_counts(
        model, start, L, [800.0], N_ENGINE, 999 + ALGORITHMS.index(algorithm), algorithm
    )
    check_against_law(counts, states, pi[None, :], f"bidisperse stationary {algorithm}")


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_engine_conserves_integers_per_replica(algorithm):
    """Every replica, every time: integer counts, species totals conserved, 0 <= u <= L."""
    case = CASES["bidisperse_steps"]
    times = np.linspace(0.0, 8.0, 17)
    counts, traj = engine_counts(
        case.model,
        case.initial,
        case.capacity,
        times,
        200,
        31,
        algorithm,
        protocol=case.protocol,
    )
    assert np.all(counts >= 0)
    assert np.all(counts.sum(axis=-1) == case.initial.sum(axis=-1))
    assert np.all(np.einsum("s,rtsk->rtk", rc.integer_sizes(case.model), counts) <= case.capacity)
    assert np.array_equal(counts[:, 0], np.broadcast_to(case.initial, counts[:, 0].shape))
    np.testing.assert_allclose(traj.times, times)
    np.testing.assert_allclose(traj.density, traj.replicas.mean(axis=0), rtol=0, atol=1e-12)
    assert traj.sem is not None and traj.sem.shape == traj.density.shape
    sd = traj.replicas.std(axis=0, ddof=1) / math.sqrt(200)
    assert np.all(traj.sem >= 0.99 * sd * math.sqrt(199 / 200) - 1e-12)
    assert np.all(traj.sem <= 1.01 * sd + 1e-12)
    events = traj.stats["events"]
    assert np.all(np.asarray(events) >= 0) and np.sum(events) > 0


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_engine_seed_reproducible_and_float_initial(algorithm):
    """Same seed: same replicas; SeedSequence seeds; a 1-D density initial state is accepted."""
    case = CASES["mono_alpha0"]
    times = (0.0, *case.times)
    run = functools.partial(
        engine_counts, case.model, capacity=case.capacity, times=times, replicas=50,
        algorithm=algorithm,
    )  # fmt: skip
    a, _ = run(case.initial, seed=123)
    b, _ = run(case.initial, seed=123)
    assert np.array_equal(a, b)
    for initial, seed in [
        (case.initial[0] / case.capacity, 123),  # float densities, 1-D for one species
        (case.initial[0], np.random.SeedSequence(123)),  # 1-D integer counts
    ]:
        c, _ = run(initial, seed=seed)
        assert np.array_equal(c[:, 0], np.broadcast_to(case.initial, c[:, 0].shape))
        assert np.all(c.sum(axis=-1) == case.initial.sum())
        assert len({r.tobytes() for r in c[:, -1]}) > 1  # replicas are independent


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_engine_x_zero_only_moves_down(algorithm):
    """During the x = 0 rests of a tap protocol the energy sum_j j n_j never increases."""
    model = Model.monodisperse(5, 0.5, alpha=0.0)
    protocol = Protocol.taps(0.9, 1.0, 2.0, 2)
    times = np.linspace(0.0, 6.0, 121)
    counts, _ = engine_counts(
        model, np.array([[3, 3, 3, 2, 1]]), 6, times, 100, 17, algorithm, protocol=protocol
    )
    energy = (counts[:, :, 0] * np.arange(5)).sum(axis=-1)
    resting = np.array([protocol.x_at(t) == 0 for t in times[:-1]]) & np.array(
        [protocol.x_at(t) == 0 for t in times[1:]]
    )
    assert np.all(np.diff(energy, axis=1)[:, resting] <= 0)
    assert np.any(np.diff(energy, axis=1)[:, ~resting] > 0)  # the taps do lift grains


@pytest.mark.slow
@pytest.mark.parametrize("algorithm", ALGORITHMS)
@pytest.mark.parametrize("name", list(CASES))
def test_engine_matches_exact_law_high_statistics(name, algorithm):
    """Ten times the replicas of the default test, against the exact law only (power ~ 3x)."""
    case = CASES[name]
    if refuses(case.model, algorithm):
        with pytest.raises(ValueError, match="rejection"):
            engine_counts(case.model, case.initial, case.capacity, case.times, 10, 1, algorithm)
        return
    counts, _ = engine_counts(
        case.model,
        case.initial,
        case.capacity,
        case.times,
        10 * N_ENGINE,
        90_000 + 10 * CASE_SEEDS[name] + ALGORITHMS.index(algorithm),
        algorithm,
        protocol=case.protocol,
    )
    states, probs = exact_law(name)
    check_against_law(counts, states, probs, f"engine {algorithm} {name}, high statistics")
