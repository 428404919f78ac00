"""The Lyapunov functional F and its exact rate dF/dt (paper Eqs. (3), (17)).

F is checked against docs/physics.md's closed forms (the paper's typos corrected), dF/dt against
a finite-difference derivative of F along solutions, and "F never increases" by property tests
over random models and initial states.
"""

from datetime import timedelta

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from scipy.integrate import quad
from scipy.special import xlogy

import kinetic
from kinetic import (
    Model,
    entropy_slope,
    free_energy,
    free_energy_rate,
    solve_master,
    stationary_profile,
)


# --------------------------------------------------------------------------- helpers
def _physics_entropy_mono(rho, alpha, d0):
    """S(rho) = rho log((1-rho)/rho) + (alpha-1) log(1-rho) + rho log D0 (docs/physics.md)."""
    return xlogy(rho, 1 - rho) - xlogy(rho, rho) + (alpha - 1) * np.log1p(-rho) + rho * np.log(d0)


def _physics_entropy_bi(small, big, alpha):
    """docs/physics.md's bidisperse S, including its additive constant (1 per plane)."""
    u = small + alpha * big
    return (
        -small * (np.log(small) - 1)
        - big * (np.log(big) - 1)
        - (1 - u) * (np.log1p(-u) - 1)
        + np.log1p(-u)
    )


def _general_model(n_planes, x=0.5, a=2.0, b=1.5, c=1.0, d0=1.0, df=None):
    return Model.general(
        n_planes,
        x,
        lambda r: r**a,
        lambda r: d0 * (1 - r) ** b * np.exp(-c * r),
        df=df,
    )


def _loose(n_planes, filled, density=0.5):
    rho = np.zeros(n_planes)
    rho[:filled] = density
    return rho


# --------------------------------------------------------------------------- F itself
@pytest.mark.parametrize(("alpha", "d0"), [(1.0, 1.0), (0.0, 1.0), (2.5, 0.3), (0.4, 4.0)])
def test_free_energy_matches_physics_formula_mono(alpha, d0, rng):
    x = 0.4
    model = Model.monodisperse(12, x, alpha, d0)
    rho = rng.uniform(0.01, 0.97, 12)
    k = np.arange(12)
    expected = np.log(1 / x) * (k * rho).sum() - _physics_entropy_mono(rho, alpha, d0).sum()
    assert free_energy(model, rho) == pytest.approx(expected, rel=1e-13, abs=1e-13)
    if alpha == 1.0 and d0 == 1.0:  # the paper's own S = rho log((1-rho)/rho)
        paper = np.log(1 / x) * (k * rho).sum() - (rho * np.log((1 - rho) / rho)).sum()
        assert free_energy(model, rho) == pytest.approx(paper, rel=1e-13)


@pytest.mark.parametrize("x_big", [None, 0.25])
def test_free_energy_matches_physics_formula_bidisperse(x_big, rng):
    """Energy counts grains with their own gamma_i; S as in docs/physics.md up to a constant."""
    alpha, n_planes = 2.0, 10
    model = Model.bidisperse(n_planes, 0.5, alpha, x_big=x_big)
    gammas = np.log(1 / model.x)
    k = np.arange(n_planes)

    def physics_f(rho):
        energy = gammas[0] * (k * rho[0]).sum() + gammas[1] * (k * rho[1]).sum()
        return energy - _physics_entropy_bi(rho[0], rho[1], alpha).sum()

    states = []
    for _ in range(3):
        volume = rng.uniform(0.05, 0.95, n_planes)
        share = rng.uniform(0.1, 0.9, n_planes)
        states.append(np.stack([(1 - share) * volume, share * volume / alpha]))
    values = np.array([free_energy(model, s) for s in states])
    expected = np.array([physics_f(s) for s in states])
    # the additive constant (n_planes: one per plane) is irrelevant; differences are not
    np.testing.assert_allclose(values - expected, values[0] - expected[0], atol=1e-12)
    np.testing.assert_allclose(values[0] - expected[0], n_planes, atol=1e-12)


def test_energy_counts_grains_not_volume():
    """Moving one big grain's worth of density up one plane raises F's energy by gamma_b,
    not alpha * gamma_b (the paper's gamma n rho_k with rho = rho_s + alpha rho_b is a typo)."""
    alpha = 3.0
    model = Model.bidisperse(4, 0.5, alpha, x_big=0.2)
    rho = np.array([[0.2, 0.2, 0.1, 0.0], [0.1, 0.1, 0.05, 0.0]])
    moved = rho.copy()
    delta = 0.01
    moved[1, 1] -= delta
    moved[1, 2] += delta
    entropy_change = model.entropy(moved).sum() - model.entropy(rho).sum()
    change = free_energy(model, moved) - free_energy(model, rho)
    assert change + entropy_change == pytest.approx(np.log(1 / 0.2) * delta, rel=1e-10)


def test_quadrature_entropy_of_a_general_model(rng):
    """f = r^a, g = (1-r)^b e^{-c r}: S = int_0^rho log(g/f) has the closed form
    b(-(1-rho) log(1-rho) - rho) - c rho^2/2 - a(rho log rho - rho)."""
    a, b, c = 2.0, 1.5, 1.0
    model = _general_model(6, 0.5, a, b, c)
    rho = np.concatenate([rng.uniform(0.0, 1.0, 5), [0.0, 1e-20, 1e-9, 0.5, 1 - 1e-9, 1.0]])
    got = model.entropy(rho[None, :])
    with np.errstate(divide="ignore", invalid="ignore"):
        hole_log_hole = np.where(rho < 1, (1 - rho) * np.log1p(-rho), 0.0)
    expected = b * (-hole_log_hole - rho) - c * rho**2 / 2 - a * (xlogy(rho, rho) - rho)
    np.testing.assert_allclose(got[:-1], expected[:-1], rtol=1e-11, atol=1e-15)
    assert got[-1] == pytest.approx(expected[-1], abs=1e-13)  # S(1) = 0 here
    # spot check of one value by adaptive quadrature
    value = quad(lambda s: b * np.log1p(-s) - c * s - a * np.log(s), 0, 0.3, epsabs=1e-13)[0]
    assert model.entropy(np.array([[0.3]]))[0] == pytest.approx(value, rel=1e-10)


def test_stationary_profile_minimises_f_at_fixed_mass(rng):
    """F strictly convex: mass-preserving perturbations of the stationary state raise F."""
    for model, mass in (
        (Model.monodisperse(20, 0.5, 1.5), 6.0),
        (Model.bidisperse(15, 0.6, 2.0), (2.0, 1.0)),
        (_general_model(20), 5.0),
    ):
        rho = stationary_profile(model, mass)
        f0 = free_energy(model, rho)
        for _ in range(10):
            bump = rng.normal(size=rho.shape) * 1e-3 * rho
            bump -= bump.sum(axis=-1, keepdims=True) * rho / rho.sum(axis=-1, keepdims=True)
            assert free_energy(model, rho + bump) > f0
        up, _ = model.currents(rho)
        assert abs(free_energy_rate(model, rho)) < 1e-14 * up.sum()


# --------------------------------------------------------------------------- dF/dt
def test_free_energy_rate_matches_hand_formula(rng):
    model = Model.monodisperse(10, 0.3, 1.2, 0.8)
    rho = rng.uniform(0.01, 0.95, 10)
    p_up, p_down = 0.3 / 1.3, 1 / 1.3
    g = 0.8 * (1 - rho) * np.exp(-1.2 / (1 - rho))
    a, b = p_up * rho[:-1] * g[1:], p_down * rho[1:] * g[:-1]
    expected = -np.sum((a - b) * np.log(a / b))
    assert free_energy_rate(model, rho) == pytest.approx(expected, rel=1e-12)
    assert expected < 0


_RATE_BUG = (
    "BUG: lyapunov.free_energy_rate expands (A-B) log(A/B) as xlogy(A,A) - xlogy(A,B) - "
    "xlogy(B,A) + xlogy(B,B); the four O(A log A) terms cancel, so near equilibrium the result "
    "is round-off noise of size eps*A*|log A| and can be > 0 (e.g. +2.8e-17 at the stationary "
    "profile of Model.monodisperse(5, 0.3, 0.0), mass 1). (A-B)*(log A - log B) keeps the sign."
)


def test_free_energy_rate_is_never_positive():
    for x in (0.1, 0.3, 0.7, 0.9):
        for mass in (0.3, 1.0, 2.5):
            for alpha in (0.0, 1.0, 2.0):
                model = Model.monodisperse(5, x, alpha)
                assert free_energy_rate(model, stationary_profile(model, mass)) <= 0.0


def test_free_energy_rate_is_accurate_near_equilibrium(rng):
    model = Model.monodisperse(12, 0.5, 1.0)
    rho = stationary_profile(model, 4.0)[0]
    bump = rng.normal(size=12) * 1e-6 * rho
    rho = rho + bump - bump.sum() * rho / rho.sum()
    up, down = model.currents(rho[None, :])
    stable = -np.sum((up - down) * (np.log(up) - np.log(down)))
    assert stable < 0
    assert free_energy_rate(model, rho) == pytest.approx(stable, rel=1e-6)


def _fd_models():
    return {
        "mono": (Model.monodisperse(12, 0.4, 2.0, 0.7), lambda r: r.uniform(0.05, 0.95, 12)),
        "naive": (Model.monodisperse(12, 0.6, 0.0, 1.0), lambda r: r.uniform(0.05, 0.95, 12)),
        "bi": (
            Model.bidisperse(12, 0.5, 2.0),
            lambda r: np.stack([r.uniform(0.05, 0.4, 12), r.uniform(0.05, 0.25, 12)]),
        ),
        "bi_x_big": (
            Model.bidisperse(12, 0.5, 2.0, x_big=0.3),
            lambda r: np.stack([r.uniform(0.05, 0.4, 12), r.uniform(0.05, 0.25, 12)]),
        ),
        "general": (_general_model(12), lambda r: r.uniform(0.05, 0.95, 12)),
    }


@pytest.mark.parametrize("name", ["mono", "naive", "bi", "bi_x_big", "general"])
def test_free_energy_rate_is_the_derivative_of_f_along_solutions(name, rng):
    model, draw = _fd_models()[name]
    rho0 = draw(rng)
    for t in (0.1, 1.0, 10.0, 100.0):
        h = 2e-3 * t
        stencil = t + h * np.array([-2.0, -1.0, 0.0, 1.0, 2.0])
        traj = solve_master(model, rho0, stencil, rtol=1e-12, atol=1e-15, top_tolerance=1.0)
        f = free_energy(model, traj.density)
        derivative = (f[0] - 8 * f[1] + 8 * f[3] - f[4]) / (12 * h)
        rate = free_energy_rate(model, traj.density[2])
        assert rate < 0
        assert derivative == pytest.approx(rate, rel=2e-6), (t, derivative, rate)


def test_paper_typo_energy_is_not_a_lyapunov_functional():
    """Weighting big grains by alpha in the energy makes 'F' increase along a trajectory
    (docs/physics.md); the package's F decreases on the very same trajectory."""
    alpha = 2.0
    model = Model.bidisperse(30, 0.5, alpha)
    rho0 = np.zeros((2, 30))
    rho0[1, :3] = 0.3  # big grains at the bottom, small ones above: the Brazil-nut start
    rho0[0, 3:8] = 0.6
    times = np.logspace(-2, 8, 60)
    traj = solve_master(model, rho0, times)
    k = np.arange(30)
    f = free_energy(model, traj.density)
    typo = f + np.log(2) * (alpha - 1) * (traj.density[:, 1] @ k)
    assert np.all(np.diff(f) <= 1e-10)
    assert np.diff(typo).max() > 1e-3


# --------------------------------------------------------------------------- property tests
# a plane is empty or holds at least 1e-6: denormal-sized densities hit the bugs pinned by
# test_general_entropy_is_finite_for_tiny_densities and test_scipy_failure_returns_a_status
_DENSITY = st.one_of(st.just(0.0), st.floats(1e-6, 0.98))


@st.composite
def _builtin_cases(draw):
    n_planes = draw(st.integers(2, 10))
    x = draw(st.floats(0.005, 0.995))
    if draw(st.booleans()):
        alpha = draw(st.floats(0.0, 4.0))
        d0 = draw(st.floats(0.1, 10.0))
        model = Model.monodisperse(n_planes, x, alpha, d0)
        rho = np.array(draw(st.lists(_DENSITY, min_size=n_planes, max_size=n_planes)))
        return model, rho[None, :]
    alpha = draw(st.floats(1.0, 3.0))
    x_big = draw(st.one_of(st.none(), st.floats(0.005, 0.995)))
    model = Model.bidisperse(n_planes, x, alpha, x_big=x_big)
    planes = st.lists(_DENSITY, min_size=n_planes, max_size=n_planes)
    shares = st.lists(st.floats(0.0, 1.0), min_size=n_planes, max_size=n_planes)
    volume, share = np.array(draw(planes)), np.array(draw(shares))
    return model, np.stack([(1 - share) * volume, share * volume / alpha])


@st.composite
def _general_cases(draw, a_range=(1.0, 3.0), x_min=0.01):
    n_planes = draw(st.integers(2, 8))
    x = draw(st.floats(x_min, 0.99))
    # f = r^a; the exponent range is split at a = 1, see test_f_never_increases_general_models
    a = draw(st.floats(*a_range))
    b = draw(st.floats(0.5, 3.0))
    c, d0 = draw(st.floats(0.0, 3.0)), draw(st.floats(0.2, 5.0))
    model = _general_model(n_planes, x, a, b, c, d0)
    rho = np.array(draw(st.lists(_DENSITY, min_size=n_planes, max_size=n_planes)))
    return model, rho[None, :]


PROPERTY_TIMES = np.concatenate([[0.0], np.logspace(-3, 5, 14)])


def _assert_f_non_increasing(model, rho0, method):
    traj = solve_master(
        model, rho0, PROPERTY_TIMES, method=method, rtol=1e-10, atol=1e-13, top_tolerance=1.0
    )
    assert traj.success, traj.status
    f = free_energy(model, traj.density)
    assert np.all(np.isfinite(f))
    assert np.diff(f).max() <= 1e-8 * (1.0 + np.abs(f).max())
    rates = free_energy_rate(model, traj.density[1:])
    up, down = model.currents(traj.density[1:])
    # <= 0 up to the round-off of the expanded A log A - A log B - ... form (see
    # test_free_energy_rate_is_never_positive for the exact sign)
    with np.errstate(divide="ignore", invalid="ignore"):
        noise = (
            64
            * np.finfo(float).eps
            * np.nansum(
                (up + down) * (1 + np.abs(np.log(up)) + np.abs(np.log(down))), axis=(-2, -1)
            )
        )
    assert np.all(rates <= noise)
    # the term-by-term sum: every bond dissipates, (A - B)(log A - log B) >= 0
    with np.errstate(divide="ignore", invalid="ignore"):
        terms = np.where((up > 0) & (down > 0), (up - down) * (np.log(up) - np.log(down)), 0.0)
    assert np.all(terms >= 0.0)
    assert np.all(rates <= -terms.sum(axis=(-2, -1)) + noise)
    return traj


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_builtin_cases())
def test_f_never_increases_builtin_models(case):
    model, rho0 = case
    _assert_f_non_increasing(model, rho0, "rodas4")


# No shrink phase: a failing draw is reported as drawn (small enough to read), because each
# shrink step re-integrates and a grinding integration once made shrinking last tens of minutes.
# The deadline flags a slow example, but hypothesis checks it only after the example returns: it
# cannot cut an integration short, so it bounds nothing by itself.
_GENERAL_SETTINGS = {
    "phases": [Phase.explicit, Phase.reuse, Phase.generate],
    "suppress_health_check": [HealthCheck.too_slow],
}


@pytest.mark.slow  # long: runs in CI with -m slow (no deadline: load slows it, never wrong)
@settings(max_examples=20, deadline=None, **_GENERAL_SETTINGS)
@given(_general_cases())
def test_f_never_increases_general_models(case):
    """f = r^a, a in [1, 3]: ~0.2 s per draw.  a < 1 (f'(0) = inf, a non-Lipschitz right-hand
    side) is covered by the slow run that follows and the a = 0.5 tests further below."""
    model, rho0 = case
    _assert_f_non_increasing(model, rho0, "BDF")


@pytest.mark.slow
@settings(max_examples=100, deadline=timedelta(seconds=30), **_GENERAL_SETTINGS)
@given(_general_cases(a_range=(0.5, 0.99), x_min=0.05))
def test_f_never_increases_general_models_with_sublinear_activity(case):
    """a in [0.5, 0.99], x >= 0.05.  KNOWN ISSUE (open) below x = 0.05: the stationary tail
    falls like x^(k/a) (1e-4 per plane at x = 0.01, a = 0.5), below atol within two planes,
    where f' ~ rho^(a-1) exceeds 1e6.  In 1000 draws over x in [0.01, 0.99] BDF still took
    > 20 s on 3 and 2-20 s on 3, and on one let the top plane drift to -4e-7 (clipped from the
    output, stats["clipped"]; F then rose by 3e-8 (1 + |F|)), all at x = 0.01."""
    model, rho0 = case
    _assert_f_non_increasing(model, rho0, "BDF")


def test_general_entropy_is_finite_for_tiny_densities():
    """f = r^2 is 0 in float64 below r ~ 1e-162: UserFunction.log re-evaluates it in extended
    precision, so the quadrature entropy stays finite and right there."""
    model = _general_model(3, 0.5, a=2.0, b=1.5, c=1.0)
    rho = np.array([[0.3, 1e-150, 1e-170]])
    entropy = model.entropy(rho)  # one species: shape (n_planes,)
    assert entropy.shape == (3,)
    expected = -2.0 * (xlogy(rho[0], rho[0]) - rho[0])  # the -a (rho log rho - rho) term
    assert np.all(np.isfinite(entropy))
    np.testing.assert_allclose(entropy[1:], expected[1:], rtol=1e-6)
    assert np.isfinite(free_energy(model, rho))


def test_scipy_failure_returns_a_status():
    model = _general_model(2, 0.01, a=0.5, b=0.5, c=0.0, d0=1.0)
    traj = solve_master(
        model, np.array([0.0, 1.46609344e-258]), PROPERTY_TIMES, method="BDF",
        rtol=1e-10, atol=1e-13, top_tolerance=1.0,
    )  # fmt: skip
    assert isinstance(traj, kinetic.Trajectory)
    if not traj.success:
        assert np.isnan(traj.density[-1]).all()


# --------------------------------------------------------------------------- sublinear activity
# f = r^a with a < 1 has f'(0) = inf: the outflow of a nearly empty plane, hence the stiffness of
# the master equation, grows like a rho^(a-1) as the plane empties (a non-Lipschitz right-hand
# side).  This draw (rounded; found by the property run above when it drew a in [0.5, 3]) made
# BDF, Radau and LSODA grind for > 1 min (BDF: stuck near t = 1e-4 with steps of 1e-9, 2/3 of
# its Newton iterations failing): the Jacobian's finite-difference f' used a fixed step 1e-7,
# i.e. (rho + 1e-7)^(a-1), 23, 2300 and 3e4 times too small on the top planes (5e-11, 5e-15, ~0),
# and the simplified Newton iteration diverges in a stiff mode whose slope it underestimates more
# than twofold (it converges only for 0 < true/used < 2 once h |slope| >> 1).
_SUBLINEAR = {"n_planes": 6, "x": 0.01, "a": 0.5, "b": 1.6, "c": 1.5, "d0": 3.6}
_SUBLINEAR_START = np.array([0.831, 0.312, 0.0, 0.0, 0.0, 0.0])


def test_jacobian_of_a_sublinear_activity_is_accurate_on_nearly_empty_planes():
    from kinetic.master import _MasterSystem

    a = _SUBLINEAR["a"]
    params = dict(_SUBLINEAR, n_planes=5)
    by_fd = _MasterSystem(fd := _general_model(**params), fd.x)
    exact = _general_model(**params, df=lambda r: a * r ** (a - 1))
    by_df = _MasterSystem(exact, exact.x)
    y = np.array([0.6, 0.2, 1e-6, 1e-9, 1e-11])
    # |d rho'_k / d rho_k| >= p_down f'(rho_k) g(rho_{k-1}): ~1e5 on the plane holding 1e-11
    assert by_df.jacobian(0.0, y)[4, 4] < -1e4
    np.testing.assert_allclose(
        by_fd.jacobian(0.0, y).toarray(), by_df.jacobian(0.0, y).toarray(), rtol=1e-6, atol=1e-9
    )


@pytest.mark.parametrize(
    ("method", "max_nfev"),
    [
        ("BDF", 20_000),
        # slow and host-dependent: 2.7e5 evaluations (260 s) on a 2-core AMD EPYC host with
        # AVX-512, its top plane chattering across 0 at ~1e-14, below atol, from t ~ 0.018 to
        # 0.021; under 2e4 on an earlier host (the bound catches a hang, not that spread)
        pytest.param("LSODA", 1_000_000, marks=pytest.mark.slow),
    ],
)
def test_f_never_increases_for_a_sublinear_activity(method, max_nfev):
    """F non-increasing (to 1e-8 (1 + |F|), 100 rtol, as in the property runs), a success status
    and a bounded cost for an a = 0.5 activity filling empty planes.  Not Radau: with the correct
    Jacobian it still grinds here (> 50 s, stuck near t = 7e-5 with the top plane at -2e-18,
    astride the kink of f, flat below 0 and of infinite slope above)."""
    model = _general_model(**_SUBLINEAR)
    traj = _assert_f_non_increasing(model, _SUBLINEAR_START, method)
    assert traj.stats["nfev"] < max_nfev, traj.stats
    # excursions below 0, clipped from the output, stay negligible (0 with BDF, 3e-11 with LSODA)
    assert traj.stats["clipped"] < 1e-9


# --------------------------------------------------------------------------- entropy slope
def test_entropy_slope_away_from_equilibrium(rng):
    model = Model.monodisperse(8, 0.5, 1.3, 2.0)
    rho = rng.uniform(0.05, 0.9, 8)
    s_prime = np.log(2.0 * (1 - rho) * np.exp(-1.3 / (1 - rho)) / rho)
    np.testing.assert_allclose(entropy_slope(model, rho)[0], np.diff(s_prime), rtol=1e-12)
    # at equilibrium it is gamma on every bond; out of it, not
    assert np.abs(entropy_slope(model, rho) - np.log(2)).max() > 0.1


def test_entropy_slope_with_empty_planes_is_infinite_not_an_error():
    model = Model.monodisperse(4, 0.5)
    slope = entropy_slope(model, np.array([0.5, 0.3, 0.0, 0.0]))
    assert np.isfinite(slope[0, 0]) and slope[0, 1] == np.inf


def test_lyapunov_functions_broadcast_over_time(rng):
    model = Model.bidisperse(10, 0.5)
    traj = solve_master(model, np.stack([_loose(10, 4, 0.3), _loose(10, 4, 0.1)]), [1.0, 2.0])
    assert free_energy(model, traj.density).shape == (2,)
    assert free_energy_rate(model, traj.density).shape == (2,)
    assert entropy_slope(model, traj.density).shape == (2, 2, 9)
    assert np.ndim(free_energy(model, traj.final)) == 0
    mono = Model.monodisperse(10, 0.5)
    profiles = rng.uniform(0.1, 0.5, (3, 1, 10))  # a stack keeps its species axis
    assert free_energy(mono, profiles).shape == (3,)
    with pytest.raises(ValueError, match=r"needs its species axis"):
        free_energy(mono, profiles[:, 0])  # (3, 10) is also a three-species profile


@pytest.mark.parametrize("function", [free_energy, free_energy_rate, entropy_slope])
def test_lyapunov_functions_refuse_bad_input(function):
    if function is not entropy_slope:
        with pytest.raises(ValueError, match=r"^x must be > 0"):
            function(Model.monodisperse(5, 0.0), np.full(5, 0.2))
    with pytest.raises(ValueError, match=r"^density must"):
        function(Model.monodisperse(5, 0.5), np.full(6, 0.2))
    with pytest.raises(ValueError, match=r"^density must"):
        function(Model.bidisperse(5, 0.5), np.full((3, 5), 0.2))


def test_free_energy_decreases_to_its_stationary_value():
    model = Model.monodisperse(40, 0.5, 1.0)
    rho0 = _loose(40, 16)
    traj = solve_master(model, rho0, np.logspace(-3, 14, 40))
    f = free_energy(model, traj.density)
    assert np.all(np.diff(f) <= 1e-12)
    f_min = free_energy(model, stationary_profile(model, rho0.sum()))
    assert f[-1] == pytest.approx(f_min, abs=1e-10)
    assert f[0] > f_min + 1.0
    assert kinetic.free_energy_rate(model, traj.final) == pytest.approx(0.0, abs=1e-14)
