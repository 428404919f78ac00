"""Stationary states: the long-time ODE state, detailed balance, limits and an independent
constrained minimisation of F (docs/physics.md "Stationary states").

Never tested against the paper's leading-order asymptotics with a tight tolerance: the oracles
are the implicit equations, the ODE itself, closed forms (Fermi-Dirac) and scipy.optimize.
"""

import itertools

import numpy as np
import pytest
from helpers import general_model, loose
from scipy.optimize import brentq, minimize
from scipy.special import expit

import kinetic
from kinetic import Model, entropy_slope, segregation_index, solve_master, stationary_profile

LONG = np.logspace(-3, 14, 18)


def _log_phi_mono(rho, alpha, d0):
    """log(f/g) = log(rho / ((1-rho) D(rho))), written from docs/physics.md."""
    return np.log(rho) - np.log1p(-rho) - np.log(d0) + alpha / (1 - rho)


# --------------------------------------------------------------------------- long-time ODE
@pytest.mark.parametrize(
    ("name", "build", "initial"),
    [
        ("mono", lambda: Model.monodisperse(40, 0.5, 1.0), loose(40, 16)),
        ("naive", lambda: Model.monodisperse(40, 0.3, 0.0, 2.0), loose(40, 16, 0.7)),
        ("strong", lambda: Model.monodisperse(40, 0.6, 2.5, 0.4), loose(40, 12, 0.6)),
        ("general", lambda: general_model(60), loose(60, 10, 0.6)),
    ],
)
def test_long_time_ode_state_is_the_stationary_profile_one_species(name, build, initial):
    model = build()
    traj = solve_master(model, initial, LONG)
    assert traj.success
    expected = stationary_profile(model, initial.sum())
    np.testing.assert_allclose(traj.final, expected, atol=1e-8, rtol=0)
    # ... and it was already there well before the end: the state is stationary
    np.testing.assert_allclose(traj.density[-3], expected, atol=1e-8, rtol=0)


@pytest.mark.parametrize(
    ("x", "x_big", "masses"),
    [
        (0.5, None, (3.0, 1.0)),  # bottom volume ~0.72
        (0.3, None, (5.0, 2.0)),  # bottom volume ~0.89: still equilibrates by 1e14
        (0.5, 0.3, (3.0, 1.0)),  # heavier big grains
        (0.5, 0.7, (3.0, 1.0)),  # lighter big grains
    ],
)
def test_long_time_ode_state_is_the_stationary_profile_bidisperse(x, x_big, masses):
    n_planes = 60
    model = Model.bidisperse(n_planes, x, 2.0, x_big=x_big)
    volume = masses[0] + 2 * masses[1]
    filled = int(np.ceil(volume / 0.6))
    rho0 = np.zeros((2, n_planes))
    rho0[0, :filled] = masses[0] / filled
    rho0[1, :filled] = masses[1] / filled
    traj = solve_master(model, rho0, LONG)
    assert traj.success
    expected = stationary_profile(model, masses)
    np.testing.assert_allclose(traj.final, expected, atol=1e-8, rtol=0)


# --------------------------------------------------------------------------- detailed balance
@pytest.mark.parametrize(
    "model",
    [
        Model.monodisperse(40, 0.5, 1.0),
        Model.monodisperse(40, 0.05, 3.0, 5.0),
        Model.monodisperse(60, 0.8, 0.0),
        Model.bidisperse(40, 0.5, 2.0),
        Model.bidisperse(40, 0.6, 3.0, x_big=0.4),
        general_model(40),
    ],
    ids=["mono", "cold", "naive", "bi", "bi_x_big", "general"],
)
def test_detailed_balance_on_every_bond(model):
    mass = (3.0, 1.0) if model.n_species == 2 else 7.3
    rho = stationary_profile(model, mass)
    up, down = model.currents(rho)
    assert np.all(up > 0) and np.all(down > 0)
    np.testing.assert_allclose(up, down, rtol=1e-10, atol=0)
    # the master equation is then at rest
    rate = np.abs(model.rate_of_change(rho))
    assert rate.max() <= 1e-10 * up.max()
    np.testing.assert_allclose(rho.sum(axis=-1), mass, rtol=1e-12)


def test_monodisperse_profile_solves_the_implicit_equation():
    """phi(rho_k) = phi(rho_0) x^k, phi = f/g (docs/physics.md), checked with a hand-written phi."""
    alpha, d0, x = 1.7, 0.6, 0.4
    rho = stationary_profile(Model.monodisperse(35, x, alpha, d0), 9.5)[0]
    log_phi = _log_phi_mono(rho, alpha, d0)
    k = np.arange(35)
    np.testing.assert_allclose(
        log_phi - log_phi[0], k * np.log(x), atol=1e-11 * np.abs(log_phi).max()
    )
    assert np.all(np.diff(rho) < 0)


def test_tail_ratio_tends_to_x():
    alpha, x = 1.0, 0.5
    rho = stationary_profile(Model.monodisperse(80, x, alpha), 5.0)[0]
    ratio = rho[1:] / rho[:-1]
    # log phi = log rho + (1+alpha) rho + O(rho^2) for small rho, hence
    # ratio / x - 1 = (1+alpha)(rho_k - rho_{k+1}) + O(rho_k^2)
    tail = rho[:-1] < 1e-3
    assert tail.sum() > 40
    first_order = (1 + alpha) * (rho[:-1] - rho[1:])
    residual = np.abs(ratio / x - 1 - first_order)[tail]
    assert np.all(residual <= 5 * rho[:-1][tail] ** 2 + 1e-13)
    assert abs(ratio[-1] / x - 1) < 1e-12
    deviation = np.abs(ratio / x - 1)[tail]
    above_round_off = deviation > 1e-12
    assert above_round_off.sum() > 10
    assert np.all(np.diff(deviation[above_round_off]) < 0)


@pytest.mark.parametrize("x", [0.3, 0.6])
def test_bidisperse_tail_ratio_tends_to_x_per_species(x):
    model = Model.bidisperse(60, x, 2.0, x_big=0.5)
    rho = stationary_profile(model, (2.0, 1.0))
    ratio = rho[:, -1] / rho[:, -2]
    np.testing.assert_allclose(ratio, [x, 0.5], rtol=1e-9)


@pytest.mark.parametrize("x", [1e-3, 0.1, 0.5, 0.9])
@pytest.mark.parametrize("mass", [0.3, 5.5, 17.0])
@pytest.mark.parametrize("d0", [1.0, 3.0])
def test_naive_mobility_gives_fermi_dirac(x, mass, d0):
    """alpha = 0: rho_k = 1/(1 + exp(gamma (k - mu))), mu solved from the mass here."""
    n_planes = 60
    rho = stationary_profile(Model.monodisperse(n_planes, x, 0.0, d0), mass)[0]
    gamma, k = np.log(1 / x), np.arange(n_planes)

    def fermi(mu):
        return expit(-gamma * (k - mu))

    mu = brentq(lambda m: fermi(m).sum() - mass, -1e3, 1e3, xtol=1e-15, rtol=1e-15, maxiter=500)
    np.testing.assert_allclose(rho, fermi(mu), atol=1e-12, rtol=0)


def test_step_limit_as_x_goes_to_zero():
    """theta(M - k) (kinetic.step_profile) is approached like 1/gamma = 1/log(1/x)."""
    n_planes, mass = 30, 10.3
    step = kinetic.step_profile(n_planes, mass)
    np.testing.assert_allclose(step[0, :12], [1.0] * 10 + [0.3, 0.0], atol=1e-15)
    xs = [1e-2, 1e-4, 1e-8, 1e-16, 1e-32, 1e-64, 1e-128, 1e-300]
    distances = []
    for x in xs:
        rho = stationary_profile(Model.monodisperse(n_planes, x, 1.0), mass)
        distance = np.abs(rho - step).max()
        distances.append(distance)
        if x <= 1e-8:
            # 1 - rho_k ~ alpha / (gamma (M - k)) deep in the packing
            assert distance * np.log(1 / x) < 4.0
    assert all(b < a for a, b in itertools.pairwise(distances)), distances
    assert distances[-1] < 5e-3


def test_step_limit_with_little_mass_is_reached_at_round_off():
    """M < 1: a single partly filled plane; exponentially close for small x."""
    rho = stationary_profile(Model.monodisperse(30, 1e-16, 1.0), 0.6)
    np.testing.assert_allclose(rho, kinetic.step_profile(30, 0.6), atol=1e-14)


def test_step_profile_properties():
    for mass in (0.0, 0.4, 3.0, 7.25, 12.0):
        step = kinetic.step_profile(12, mass)
        assert step.shape == (1, 12)
        assert step.sum() == pytest.approx(mass, abs=1e-14)
        assert np.all(np.diff(step) <= 0)
    with pytest.raises(ValueError, match=r"^mass must"):
        kinetic.step_profile(12, 13.0)
    with pytest.raises(ValueError, match=r"^mass must"):
        kinetic.step_profile(12, -1.0)
    with pytest.raises(ValueError, match=r"^n_planes must"):
        kinetic.step_profile(0, 0.0)


def test_uniform_profile_at_x_equal_one():
    """No gravity: every plane holds M/K."""
    rho = stationary_profile(Model.monodisperse(25, 1.0, 2.0), 10.0)
    np.testing.assert_allclose(rho, 0.4, rtol=1e-13)


def test_general_stationary_tail_keeps_decaying():
    """f = r^2 is below float64's range for rho < 1e-162; UserFunction.log then evaluates f in
    extended precision, so the tail keeps decaying like sqrt(x) down to rho ~ 1e-200."""
    model = general_model(100, x=1e-4)
    rho = stationary_profile(model, 3.0)[0]
    ratio = rho[1:] / rho[:-1]
    # phi = f/g ~ rho^2 in the tail, so rho_{k+1}/rho_k -> sqrt(x)
    np.testing.assert_allclose(ratio[20:], 1e-2, rtol=1e-6)
    assert np.isfinite(kinetic.free_energy(model, rho))


# --------------------------------------------------------------------------- robustness
def _check_robust(x, mass, n_planes, alpha):
    rho = stationary_profile(Model.monodisperse(n_planes, x, alpha), mass)[0]
    assert np.all(np.isfinite(rho))
    assert np.all((rho >= 0) & (rho <= 1))
    assert abs(rho.sum() - mass) <= 1e-10 * mass
    if x < 1:
        assert np.all(np.diff(rho) <= 0)


@pytest.mark.parametrize("x", [1e-64, 1e-16, 1e-4, 0.1, 0.5, 0.9, 0.999, 1.0])
@pytest.mark.parametrize(("mass", "n_planes"), [(1e-3, 40), (0.5, 40), (10.5, 60), (1e3, 1200)])
def test_stationary_profile_is_robust(x, mass, n_planes):
    _check_robust(x, mass, n_planes, 1.0)


@pytest.mark.slow  # long: runs in CI with -m slow
@pytest.mark.parametrize(
    ("x", "mass", "n_planes", "alpha"),
    [(1e-64, 1e4, 20_000, 1.0), (0.5, 1e4, 20_000, 3.0), (0.999, 1e4, 10_001, 0.0)],
)
def test_stationary_profile_is_robust_for_big_columns(x, mass, n_planes, alpha):
    _check_robust(x, mass, n_planes, alpha)


@pytest.mark.slow
@pytest.mark.parametrize("x", [1e-64, 1e-32, 1e-16, 1e-8, 1e-4, 0.1, 0.5, 0.9, 0.999, 1.0])
@pytest.mark.parametrize(
    ("mass", "n_planes"),
    [(1e-3, 40), (0.5, 40), (10.5, 60), (1e3, 1200), (1e4, 20_000), (1e4, 10_001)],
)
@pytest.mark.parametrize("alpha", [0.0, 1.0, 3.0])
def test_stationary_profile_is_robust_full_grid(x, mass, n_planes, alpha):
    _check_robust(x, mass, n_planes, alpha)


# --------------------------------------------------------------------------- minimisation
def test_constrained_minimum_of_f_is_the_stationary_profile_mono():
    """SLSQP on F at fixed mass (8 planes) finds the same profile as the implicit equations."""
    n_planes, mass, x, alpha, d0 = 8, 3.0, 0.5, 1.0, 1.5
    model = Model.monodisperse(n_planes, x, alpha, d0)
    k, gamma = np.arange(n_planes), np.log(1 / x)
    expected = stationary_profile(model, mass)[0]

    def objective(r):
        return float(kinetic.free_energy(model, r))

    def gradient(r):  # dF/drho_k = gamma k - S'(rho_k), S' = log(g/f) (docs/physics.md)
        return gamma * k + _log_phi_mono(r, alpha, d0)

    common = {
        "x0": np.full(n_planes, mass / n_planes),
        "method": "SLSQP",
        "bounds": [(1e-9, 1 - 1e-9)] * n_planes,
        "constraints": [{"type": "eq", "fun": lambda r: r.sum() - mass}],
        "options": {"ftol": 1e-15, "maxiter": 1000},
    }
    exact = minimize(objective, jac=gradient, **common)
    assert exact.success, exact.message
    np.testing.assert_allclose(exact.x, expected, atol=1e-8)
    # finite-difference gradients: only kinetic.free_energy is used
    numeric = minimize(objective, **common)
    assert numeric.success, numeric.message
    np.testing.assert_allclose(numeric.x, expected, atol=1e-6)


@pytest.mark.parametrize("x_big", [None, 0.3])
def test_constrained_minimum_of_f_is_the_stationary_profile_bidisperse(x_big):
    n_planes, alpha = 6, 2.0
    masses = (1.0, 0.5)
    model = Model.bidisperse(n_planes, 0.5, alpha, x_big=x_big)
    expected = stationary_profile(model, masses)

    def objective(v):
        return float(kinetic.free_energy(model, v.reshape(2, n_planes)))

    constraints = [
        {"type": "eq", "fun": lambda v: v[:n_planes].sum() - masses[0]},
        {"type": "eq", "fun": lambda v: v[n_planes:].sum() - masses[1]},
        {"type": "ineq", "fun": lambda v: 1 - 1e-9 - (v[:n_planes] + alpha * v[n_planes:])},
    ]
    start = np.concatenate([np.full(n_planes, masses[0] / n_planes), np.full(n_planes, 0.5 / 6)])
    result = minimize(
        objective,
        start,
        method="SLSQP",
        bounds=[(1e-12, 1.0)] * (2 * n_planes),
        constraints=constraints,
        options={"ftol": 1e-15, "maxiter": 1000},
    )
    assert result.success, result.message
    np.testing.assert_allclose(result.x.reshape(2, n_planes), expected, atol=1e-6)


# --------------------------------------------------------------------------- bidisperse
@pytest.mark.parametrize(("alpha", "x"), [(1.5, 0.5), (2.0, 0.2), (2.0, 0.5), (3.0, 0.8)])
def test_big_grains_end_on_top(alpha, x):
    model = Model.bidisperse(50, x, alpha)
    rho = stationary_profile(model, (3.0, 1.0))
    assert segregation_index(model, rho) > 0
    centre = kinetic.centre_of_mass(model, rho)
    assert centre[1] > centre[0]
    # the ratio rho_b/rho_s = h0 h(u) grows upwards (saturating where u -> 0)
    share = rho[1] / rho[0]
    assert np.all(np.diff(share) > -1e-12 * share[1:])
    assert share[-1] > 1.5 * share[0]


def test_equal_sizes_do_not_segregate():
    """alpha = 1: the two species are identical, so they stay mixed in proportion."""
    model = Model.bidisperse(30, 0.5, 1.0)
    rho = stationary_profile(model, (2.0, 1.0))
    np.testing.assert_allclose(rho[1], rho[0] / 2, rtol=1e-10)
    assert abs(segregation_index(model, rho)) < 1e-10


@pytest.mark.parametrize(("x", "x_big"), [(0.5, None), (0.5, 0.2), (0.3, 0.8), (0.9, 0.6)])
def test_entropy_slope_equals_log_one_over_x_for_both_species(x, x_big):
    model = Model.bidisperse(40, x, 2.0, x_big=x_big)
    rho = stationary_profile(model, (3.0, 1.5))
    slope = entropy_slope(model, rho)
    assert slope.shape == (2, 39)
    expected = np.log(1 / np.array([x, x if x_big is None else x_big]))
    np.testing.assert_allclose(slope, np.broadcast_to(expected[:, None], slope.shape), rtol=1e-9)


def test_stationary_bidisperse_is_self_consistent():
    """rho^i_k = c_i x_i^k D^i(u_k) with u_k the volume of the returned profile itself."""
    model = Model.bidisperse(30, 0.4, 2.5, x_big=0.6)
    rho = stationary_profile(model, (4.0, 1.0))
    u = model.volume_fraction(rho)
    for i, species in enumerate(model.species):
        c = rho[i] / (species.x ** np.arange(30) * species.mobility(u))
        np.testing.assert_allclose(c, c[0], rtol=1e-10)
    np.testing.assert_allclose(rho.sum(axis=-1), [4.0, 1.0], rtol=1e-11)


def test_entropy_slope_is_log_one_over_x_for_one_species():
    model = Model.monodisperse(40, 0.35, 1.4, 0.9)
    slope = entropy_slope(model, stationary_profile(model, 8.0))
    np.testing.assert_allclose(slope, np.log(1 / 0.35), rtol=1e-10)


# --------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    ("model", "mass", "match"),
    [
        (Model.monodisperse(10, 0.5), 0.0, r"^mass must"),
        (Model.monodisperse(10, 0.5), -1.0, r"^mass must"),
        (Model.monodisperse(10, 0.5), 10.0, r"^mass must"),
        (Model.monodisperse(10, 0.5), 11.0, r"^mass must"),
        (Model.monodisperse(10, 0.5), np.nan, r"^mass must"),
        (Model.monodisperse(10, 0.5), (1.0, 1.0), r"^mass must"),
        (Model.monodisperse(10, 0.0), 3.0, r"^x must be > 0"),
        (Model.bidisperse(10, 0.0), (1.0, 1.0), r"^x must be > 0"),
        (Model.bidisperse(10, 0.5, x_big=0.0), (1.0, 1.0), r"^x must be > 0"),
        (Model.bidisperse(10, 0.5), 2.0, r"^mass must be a pair"),
        (Model.bidisperse(10, 0.5), (1.0, 1.0, 1.0), r"^mass must be a pair"),
        (Model.bidisperse(10, 0.5), (0.0, 1.0), r"^mass\[0\] must"),
        (Model.bidisperse(10, 0.5), (1.0, -1.0), r"^mass\[1\] must"),
        (Model.bidisperse(10, 0.5), (1.0, np.nan), r"^mass\[1\] must"),
        (Model.bidisperse(10, 0.5, 2.0), (4.0, 3.0), r"^mass: occupied volume"),
        ("model", 1.0, r"^model must"),
    ],
)
def test_stationary_profile_refuses_bad_input(model, mass, match):
    with pytest.raises(ValueError, match=match):
        stationary_profile(model, mass)
