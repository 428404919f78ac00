"""Tests of the continuum-limit solver (paper Eqs. (19), (20), (21))."""

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import quad
from scipy.interpolate import CubicSpline
from scipy.optimize import brentq

import kinetic
from kinetic.continuum import (
    _ContinuumScheme,
    cell_centres,
    continuum_dissipation,
    continuum_free_energy,
    continuum_on_planes,
    continuum_stationary,
    solve_continuum,
)


def _general_model():
    """f = u^2 (non-linear activity), g = (1-u)^2: a model with no closed-form entropy."""
    return kinetic.Model.general(
        10,
        0.5,
        lambda u: u**2,
        lambda u: (1.0 - u) ** 2,
        df=lambda u: 2.0 * u,
        dg=lambda u: -2.0 * (1.0 - u),
    )


MODELS = {
    "frustrated": lambda: kinetic.Model.monodisperse(10, 0.5, alpha=1.0, d0=1.0),
    "naive": lambda: kinetic.Model.monodisperse(10, 0.5, alpha=0.0, d0=1.0),
    "strong": lambda: kinetic.Model.monodisperse(10, 0.5, alpha=2.0, d0=3.0),
    "general": _general_model,
}


def _smooth(height):
    return lambda X: 0.3 + 0.2 * np.cos(np.pi * X / height)


def _mu(model, u, beta, height):
    sp = model.species[0]
    X = cell_centres(height, u.size)
    return beta * X - (sp.mobility.log(u) - sp.activity.log(u))


# --------------------------------------------------------------------------- conservation, bounds
@pytest.mark.parametrize("name", sorted(MODELS))
@pytest.mark.parametrize("method", ["BDF", "Radau"])
def test_mass_is_conserved_to_round_off(name, method):
    model = MODELS[name]()
    traj = solve_continuum(
        model, _smooth(1.5), np.linspace(0, 3, 7), beta=2.0, height=1.5, n_cells=30, method=method
    )
    assert traj.success
    mass = 1.5 / 30 * traj.density[:, 0, :].sum(axis=-1)
    assert np.all(np.abs(mass - mass[0]) <= 1e-12 * mass[0])
    assert traj.stats["mass_error"] <= 1e-12


@pytest.mark.parametrize("name", sorted(MODELS))
def test_full_and_empty_cells_stay_in_unit_interval(name):
    # A packed bottom (u = 1 exactly) under an empty top (u = 0 exactly): the degenerate ends.
    model = MODELS[name]()
    traj = solve_continuum(
        model,
        lambda X: np.where(X < 0.4, 1.0, 0.0),
        np.geomspace(1e-4, 10, 12),
        beta=1.0,
        height=1.0,
        n_cells=40,
    )
    assert traj.success
    assert np.all(traj.density >= 0.0) and np.all(traj.density <= 1.0)
    assert traj.stats["clipped"] <= 1e-8
    assert traj.stats["mass_error"] <= 1e-12
    # Mass moved: the top cell is no longer empty (diffusion works against gravity).
    assert traj.final[0, -1] > 0.0


@pytest.mark.slow  # long: runs in CI with -m slow
# --------------------------------------------------------------------------- free energy
@settings(max_examples=12, deadline=None)
@given(
    name=st.sampled_from(sorted(MODELS)),
    beta=st.floats(-4.0, 6.0),
    seed=st.integers(0, 2**32 - 1),
    n_cells=st.integers(5, 16),
)
def test_free_energy_never_increases(name, beta, seed, n_cells):
    model = MODELS[name]()
    u0 = np.random.default_rng(seed).uniform(0.02, 0.98, n_cells)
    traj = solve_continuum(
        model,
        u0,
        np.concatenate([[0.0], np.geomspace(1e-4, 50.0, 25)]),
        beta=beta,
        height=1.0,
        n_cells=n_cells,
        rtol=1e-10,
        atol=1e-13,
    )
    assert traj.success
    F = continuum_free_energy(model, traj.density, beta=beta, height=1.0)
    assert F.shape == (26,)
    assert np.all(np.diff(F) <= 1e-10 * (1.0 + np.abs(F[:-1])))
    dissipation = continuum_dissipation(model, traj.density, beta=beta, height=1.0)
    assert np.all(dissipation <= 0.0)


@settings(max_examples=25, deadline=None)
@given(
    name=st.sampled_from(sorted(MODELS)),
    beta=st.floats(-5.0, 5.0),
    height=st.floats(0.2, 5.0),
    seed=st.integers(0, 2**32 - 1),
    n_cells=st.integers(3, 30),
)
def test_dissipation_is_exact_derivative_of_semi_discrete_free_energy(
    name, beta, height, seed, n_cells
):
    # dF_h/dtau = sum_j h mu_j du_j/dtau must equal the closed form, to round-off (paper Eq. (21)).
    model = MODELS[name]()
    u = np.random.default_rng(seed).uniform(0.01, 0.99, n_cells)
    scheme = _ContinuumScheme(model, beta, height, n_cells)
    h = height / n_cells
    chain_rule = h * np.sum(_mu(model, u, beta, height) * scheme.rhs(0.0, u))
    closed = continuum_dissipation(model, u, beta=beta, height=height)
    assert closed <= 0.0
    scale = h * np.sum(np.abs(_mu(model, u, beta, height) * scheme.rhs(0.0, u)))
    assert abs(chain_rule - closed) <= 1e-11 * scale


@pytest.mark.parametrize("name", ["frustrated", "general"])
def test_dissipation_matches_numerical_derivative_along_a_trajectory(name):
    model = MODELS[name]()
    beta, height, n = 3.0, 1.0, 25
    centres = np.array([0.01, 0.05, 0.2, 0.5])
    delta = 1e-3 * centres  # central differences, truncation error ~ 1e-6 relative
    times = np.column_stack([centres - delta, centres, centres + delta]).ravel()
    traj = solve_continuum(
        model, _smooth(height), times, beta=beta, height=height, n_cells=n, rtol=1e-12, atol=1e-14
    )
    F = continuum_free_energy(model, traj.density, beta=beta, height=height).reshape(-1, 3)
    numerical = (F[:, 2] - F[:, 0]) / (2 * delta)
    exact = continuum_dissipation(model, traj.density, beta=beta, height=height).reshape(-1, 3)
    np.testing.assert_allclose(numerical, exact[:, 1], rtol=1e-5)
    assert np.all(exact < 0)


def test_free_energy_matches_quadrature_definition():
    model = MODELS["frustrated"]()
    u = np.linspace(0.1, 0.8, 7)
    X = cell_centres(2.0, 7)
    expected = (2.0 / 7) * np.sum(1.5 * u * X - model.entropy(u[None, :]))
    assert continuum_free_energy(model, u, beta=1.5, height=2.0) == pytest.approx(expected)
    assert continuum_free_energy(model, u[None, :], beta=1.5, height=2.0) == pytest.approx(expected)
    # (n_times, n_cells) and (n_times, 1, n_cells) give one value per row.
    rows = np.stack([u, u[::-1]])
    both = continuum_free_energy(model, rows, beta=1.5, height=2.0)
    assert both.shape == (2,) and both[0] == pytest.approx(expected)
    np.testing.assert_array_equal(
        both, continuum_free_energy(model, rows[:, None, :], beta=1.5, height=2.0)
    )


# --------------------------------------------------------------------------- stationary state
@pytest.mark.parametrize("name", sorted(MODELS))
@pytest.mark.parametrize("beta", [-1.0, 0.0, 2.0, 8.0])
def test_stationary_profile_solves_implicit_equation(name, beta):
    model = MODELS[name]()
    height, n, mass = 2.0, 40, 0.7
    stationary = continuum_stationary(model, mass, beta=beta, height=height, n_cells=n)
    assert stationary.shape == (1, n)  # (species, cells), like kinetic.stationary_profile
    u = stationary[0]
    assert np.all((u > 0.0) & (u < 1.0))
    assert height / n * u.sum() == pytest.approx(mass, rel=1e-13)
    sp = model.species[0]
    log_c = sp.activity.log(u) - sp.mobility.log(u) + beta * cell_centres(height, n)
    np.testing.assert_allclose(log_c, log_c[0], rtol=1e-10, atol=1e-10)
    # It is a fixed point of the scheme (the flux is exponentially fitted: well balanced).
    scheme = _ContinuumScheme(model, beta, height, n)
    scale = np.abs(scheme.rhs(0.0, np.full(n, mass / height) + 0.1 * np.sin(np.arange(n)))).max()
    assert np.abs(scheme.rhs(0.0, u)).max() <= 1e-12 * max(scale, 1.0)


@settings(max_examples=20, deadline=None)
@given(name=st.sampled_from(sorted(MODELS)), seed=st.integers(0, 2**32 - 1))
def test_stationary_profile_minimises_free_energy_at_fixed_mass(name, seed):
    model = MODELS[name]()
    beta, height, n = 2.0, 1.0, 12
    u = continuum_stationary(model, 0.4, beta=beta, height=height, n_cells=n)[0]
    rng = np.random.default_rng(seed)
    room = np.minimum(u, 1 - u)
    push = room * rng.normal(size=n)
    push -= room * push.sum() / room.sum()  # keeps the mass, stays inside (0, 1)
    other = u + 0.05 * push / np.abs(push / room).max()
    assert other.sum() == pytest.approx(u.sum(), rel=1e-14)
    F = continuum_free_energy(model, np.stack([u, other])[:, None, :], beta=beta, height=height)
    assert F[0] < F[1]


@pytest.mark.parametrize("name", sorted(MODELS))
def test_long_time_solution_reaches_stationary_profile(name):
    model = MODELS[name]()
    beta, height, n = 2.0, 1.0, 30
    traj = solve_continuum(
        model, _smooth(height), [0.0, 400.0], beta=beta, height=height, n_cells=n, atol=1e-13
    )
    mass = height / n * traj.density[0, 0].sum()
    expected = continuum_stationary(model, mass, beta=beta, height=height, n_cells=n)
    # Measured: 1e-16 .. 3e-14 (the scheme's stationary state is exactly this profile).
    assert np.abs(traj.final - expected).max() <= 1e-10


def test_stationary_extremes():
    model = MODELS["frustrated"]()
    assert np.all(continuum_stationary(model, 0.0, beta=1.0, height=1.0, n_cells=5) == 0.0)
    assert np.all(continuum_stationary(model, 1.0, beta=1.0, height=1.0, n_cells=5) == 1.0)
    # Strong gravity: a packed bottom and an exponentially thin tail, still inverted accurately.
    u = continuum_stationary(model, 0.5, beta=40.0, height=1.0, n_cells=20)[0]
    assert u[0] > 0.9 and 0 < u[-1] < 1e-6
    # Dilute tail: u ~ C g(0) exp(-beta X), so neighbours differ by exp(-beta h).
    assert u[-1] / u[-2] == pytest.approx(np.exp(-40.0 / 20), rel=1e-5)
    assert u.sum() / 20 == pytest.approx(0.5, rel=1e-13)


# --------------------------------------------------------------------------- the scheme itself
@pytest.mark.parametrize("name", sorted(MODELS))
def test_jacobian_matches_finite_differences(name, rng):
    model = MODELS[name]()
    scheme = _ContinuumScheme(model, 1.7, 1.3, 9)
    u = rng.uniform(0.1, 0.9, 9)
    jac = scheme.jacobian(0.0, u).toarray()
    step = 1e-6
    numeric = np.empty_like(jac)
    for j in range(9):
        e = np.zeros(9)
        e[j] = step
        numeric[:, j] = (scheme.rhs(0.0, u + e) - scheme.rhs(0.0, u - e)) / (2 * step)
    tol = 1e-4 if name == "naive" else 1e-6
    np.testing.assert_allclose(jac, numeric, rtol=tol, atol=tol * np.abs(jac).max())
    # Zero column sums: what makes the implicit integrators conserve mass.
    assert np.abs(jac.sum(axis=0)).max() <= 1e-12 * np.abs(jac).max()


def test_scheme_is_the_master_equation_with_exponential_gravity():
    # With n_cells = K and x = exp(-beta h), the scheme is paper Eq. (16) in rescaled time:
    # t = 2 cosh(beta h / 2) tau / h^2.  An exact cross-solver identity.
    beta, height, K = 1.5, 1.2, 12
    h = height / K
    u0 = _smooth(height)(cell_centres(height, K))
    taus = np.array([0.0, 0.05, 0.3])
    cont = solve_continuum(
        MODELS["frustrated"](),
        u0,
        taus,
        beta=beta,
        height=height,
        n_cells=K,
        rtol=1e-11,
        atol=1e-14,
    )
    discrete = kinetic.Model.monodisperse(K, float(np.exp(-beta * h)), alpha=1.0)
    master = kinetic.solve_master(
        discrete,
        u0,
        2 * np.cosh(beta * h / 2) * taus / h**2,
        rtol=1e-11,
        atol=1e-14,
        top_tolerance=1.0,
    )
    np.testing.assert_allclose(cont.density, master.density, atol=1e-9)


@pytest.mark.parametrize("name", ["frustrated", "naive", "general"])
def test_functionals_are_the_discrete_lyapunov_functional_rescaled(name, rng):
    # With gamma = beta h and X_k = h (k + 1/2): F_h = h F_master + beta h^2 M / 2, and
    # dF_h/dtau = (2 cosh(beta h / 2) / h) dF_master/dt (the time change of the scheme).
    beta, height, K = 1.3, 2.6, 13
    h = height / K
    model = MODELS[name]()
    discrete = dataclasses.replace(model.with_x(float(np.exp(-beta * h))), n_planes=K)
    u = rng.uniform(0.05, 0.95, (4, 1, K))
    F = continuum_free_energy(model, u, beta=beta, height=height)
    expected = h * kinetic.free_energy(discrete, u) + beta * h**2 * u.sum(axis=(-2, -1)) / 2
    np.testing.assert_allclose(F, expected, rtol=1e-12)
    rate = continuum_dissipation(model, u, beta=beta, height=height)
    factor = 2 * np.cosh(beta * h / 2) / h
    np.testing.assert_allclose(rate, factor * kinetic.free_energy_rate(discrete, u), rtol=1e-10)


# --------------------------------------------------------------------------- convergence
def _fitted_slope(hs, errors):
    return np.polyfit(np.log(hs), np.log(errors), 1)[0]


def test_second_order_under_grid_refinement():
    # Cell counts 6, 18, 54, 162 all divide 1458 by an odd factor, so each coarse centre is a
    # fine-grid centre: the error is read off without interpolation.
    model = MODELS["frustrated"]()
    beta, height, tau = 2.0, 1.0, 0.1
    kwargs = {"beta": beta, "height": height, "rtol": 1e-12, "atol": 1e-14}
    n_ref = 1458
    ref = solve_continuum(model, _smooth(height), [tau], n_cells=n_ref, **kwargs).final[0]
    hs, errors = [], []
    for n in (6, 18, 54, 162):
        u = solve_continuum(model, _smooth(height), [tau], n_cells=n, **kwargs).final[0]
        step = n_ref // n
        errors.append(np.abs(u - ref[step // 2 :: step]).max())
        hs.append(height / n)
    slope = _fitted_slope(hs, errors)
    # Measured: errors 4.3e-4, 5.9e-5, 6.5e-6, 7.2e-7; slope 1.95.
    assert 1.8 < slope < 2.3, (slope, errors)


def _master_versus_pde(identification):
    """Max error between the discrete model at t = 2 tau/eps^2 and the PDE at tau.

    ``identification(eps, K)`` gives the X of planes 0..K-1 (used for the initial state and the
    comparison).  p_down - p_up = eps beta / 2, K = height / eps planes, lid at the top plane.
    """
    beta, height, tau, alpha = 1.0, 2.0, 0.5, 1.0
    u0 = _smooth(height)
    ref = solve_continuum(
        kinetic.Model.monodisperse(10, 0.5, alpha=alpha),
        u0,
        [tau],
        beta=beta,
        height=height,
        n_cells=2000,
        rtol=1e-12,
        atol=1e-14,
    )
    spline = CubicSpline(ref.coordinates, ref.final[0])
    eps_values = np.array([0.2, 0.1, 0.05, 0.025])
    errors = []
    for eps in eps_values:
        K = round(height / eps)
        x = (1 - eps * beta / 2) / (1 + eps * beta / 2)
        X = identification(eps, K)
        master = kinetic.solve_master(
            kinetic.Model.monodisperse(K, x, alpha=alpha),
            u0(X),
            [2 * tau / eps**2],
            rtol=1e-12,
            atol=1e-14,
            top_tolerance=1.0,
        )
        assert master.success
        # X = 0 lies half a cell below the grid's first centre: extrapolate there (clip to it).
        errors.append(np.abs(master.final[0] - spline(np.clip(X, spline.x[0], None))).max())
    return eps_values, np.array(errors)


def test_master_equation_approaches_pde_at_second_order():
    # Plane k is the cell [eps k, eps (k+1)]: its centre is X = eps (k + 1/2), the floor
    # (J_{-1} = 0) is the face X = 0 and the lid (J_{K-1} = 0) the face X = K eps = height.
    eps, errors = _master_versus_pde(lambda eps, K: eps * (np.arange(K) + 0.5))
    slope = _fitted_slope(eps, errors)
    # Measured: errors 7.2e-4, 1.8e-4, 4.7e-5, 1.2e-5; slope 1.98.
    assert 1.8 < slope < 2.3, (slope, errors)
    assert errors[-1] < 2e-5


def test_plane_at_eps_k_is_only_first_order():
    # The tempting identification X = eps k shifts the column by half a plane: O(eps) error.
    eps, errors = _master_versus_pde(lambda eps, K: eps * np.arange(K))
    slope = _fitted_slope(eps, errors)
    # Measured: slope 0.90.
    assert 0.7 < slope < 1.3, (slope, errors)


# --------------------------------------------------------------------------- from a discrete model
def _discrete(eps, beta=1.0, height=2.0, alpha=1.0):
    """K = height/eps planes with p_down - p_up = eps beta / 2."""
    x = (1 - eps * beta / 2) / (1 + eps * beta / 2)
    return kinetic.Model.monodisperse(round(height / eps), x, alpha=alpha)


def _planes(model):
    eps = 2.0 / model.n_planes  # height 2
    return eps * (np.arange(model.n_planes) + 0.5)


def test_one_line_comparison_with_solve_master_is_second_order():
    # solve_continuum takes beta and height from the model and eps, and its times are t: the
    # comparison with solve_master is one line.  Same setting as _master_versus_pde (tau = 0.5).
    u0 = _smooth(2.0)
    eps_values = np.array([0.2, 0.1, 0.05, 0.025])
    errors = []
    for eps in eps_values:
        model = _discrete(eps)
        t = [0.0, 1.0 / eps**2]
        tol = {"rtol": 1e-12, "atol": 1e-14}
        pde = solve_continuum(model, u0, t, eps=eps, **tol)
        master = kinetic.solve_master(model, u0(_planes(model)), t, top_tolerance=1.0, **tol)
        assert pde.success and master.success
        assert pde.times.tolist() == t and pde.metadata["tau_scale"] == pytest.approx(eps**2 / 2)
        errors.append(np.abs(continuum_on_planes(model, pde).density - master.density).max())
    slope = _fitted_slope(eps_values, errors)
    # Measured: errors 7.2e-4, 1.9e-4, 4.7e-5, 1.2e-5 (the 2000-cell reference's, to 2 digits);
    # slope 1.98.  With tau = eps^2 t (no 1/2) the error is O(1) and does not fall.
    assert 1.8 < slope < 2.3, (slope, errors)
    assert errors[-1] < 2e-5


def test_eps_parameterisation_is_the_beta_height_one_in_time_t():
    eps, n = 0.1, 60
    model = _discrete(eps, beta=1.5)
    t = np.array([0.0, 30.0, 200.0])
    tol = {"rtol": 1e-11, "atol": 1e-14}
    from_model = solve_continuum(model, _smooth(2.0), t, eps=eps, n_cells=n, **tol)
    x = model.species[0].x
    beta = 2 / eps * (1 - x) / (1 + x)
    assert from_model.metadata["beta"] == pytest.approx(1.5, rel=1e-14)
    assert from_model.metadata["height"] == pytest.approx(2.0, rel=1e-14)
    assert from_model.metadata["eps"] == eps
    direct = solve_continuum(
        model, _smooth(2.0), eps**2 * t / 2, beta=beta, height=2.0, n_cells=n, **tol
    )
    np.testing.assert_array_equal(from_model.times, t)
    np.testing.assert_allclose(from_model.density, direct.density, atol=1e-10)
    np.testing.assert_allclose(from_model.coordinates, direct.coordinates, rtol=1e-14)
    # The default grid is 5 cells per plane.
    assert solve_continuum(model, _smooth(2.0), [0.0], eps=eps).n_planes == 5 * model.n_planes


def test_on_planes_samples_the_centres_and_keeps_the_time():
    model = _discrete(0.2)
    pde = solve_continuum(model, _smooth(2.0), [0.0, 10.0, 50.0], eps=0.2, n_cells=30)
    planes = continuum_on_planes(model, pde)
    # n_cells = 3 K: plane k is the centre of cell 3k + 1, where the spline is the cell value.
    np.testing.assert_allclose(planes.density, pde.density[:, :, 1::3], rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(planes.coordinates, _planes(model), rtol=1e-14)
    np.testing.assert_array_equal(planes.times, pde.times)
    assert planes.status == pde.status and planes.metadata["solver"] == "continuum_on_planes"


def test_on_planes_of_another_spacing_converts_the_time():
    # One PDE, read at a coarser model's planes and time t = 2 tau / eps^2, is that model's PDE.
    fine, coarse = _discrete(0.05), _discrete(0.1)
    tol = {"rtol": 1e-12, "atol": 1e-14, "n_cells": 120}
    taus = np.array([0.0, 0.05, 0.4])
    pde = solve_continuum(fine, _smooth(2.0), 2 * taus / 0.05**2, eps=0.05, **tol)
    own = solve_continuum(coarse, _smooth(2.0), 2 * taus / 0.1**2, eps=0.1, **tol)
    read = continuum_on_planes(coarse, pde)
    np.testing.assert_allclose(read.times, own.times, rtol=1e-14)
    np.testing.assert_allclose(read.density, continuum_on_planes(coarse, own).density, atol=1e-9)
    assert read.density.shape == (3, 1, 20)
    # The beta-height parameterisation (times tau) reads the same way.
    direct = solve_continuum(fine, _smooth(2.0), taus, beta=1.0, height=2.0, **tol)
    np.testing.assert_allclose(continuum_on_planes(coarse, direct).times, own.times, rtol=1e-14)


def test_failure_status_is_in_time_t_and_leaves_nan_rows(monkeypatch):
    import kinetic.continuum as module

    real = module.solve_ivp

    def stops_early(fun, span, y0, *, t_eval, **kwargs):
        result = real(fun, (span[0], t_eval[1]), y0, t_eval=t_eval[:2], **kwargs)
        result.success, result.message = False, "step size too small (forced)"
        return result

    monkeypatch.setattr(module, "solve_ivp", stops_early)
    model = _discrete(0.2)
    pde = solve_continuum(model, _smooth(2.0), [0.0, 50.0, 100.0], eps=0.2, n_cells=10)
    assert not pde.success
    assert pde.status == "failed at t = 50: step size too small (forced)"
    assert np.isnan(pde.density[2]).all() and np.isfinite(pde.density[:2]).all()
    planes = continuum_on_planes(model, pde)
    assert planes.status == pde.status
    assert np.isnan(planes.density[2]).all() and np.isfinite(planes.density[:2]).all()
    direct = solve_continuum(model, _smooth(2.0), [0.0, 0.5, 1.0], beta=1.0, height=2.0, n_cells=10)
    assert direct.status.startswith("failed at tau = 0.5:")


@pytest.mark.parametrize(
    ("change", "name"),
    [
        ({"eps": 0.0}, "eps"),
        ({"eps": -0.1}, "eps"),
        ({"eps": np.nan}, "eps"),
        ({"eps": 0.2, "beta": 1.0}, "beta"),
        ({"eps": 0.2, "height": 2.0}, "height"),
        ({"eps": 0.2, "n_cells": 2}, "n_cells"),
        ({"beta": 1.0, "height": 2.0}, "n_cells"),
        ({"height": 2.0, "n_cells": 10}, "beta"),
        ({"beta": 1.0, "n_cells": 10}, "height"),
        ({}, "beta"),
    ],
)
def test_bad_scaling_names_the_parameter(change, name):
    with pytest.raises(ValueError, match=name):
        solve_continuum(_discrete(0.2), _smooth(2.0), [0.0, 1.0], **change)


def test_bad_models_for_the_limit_are_refused():
    # x = 0 is eps beta / 2 = 1: no continuum limit.
    with pytest.raises(ValueError, match=r"model\.x .*\(0, 1\]"):
        solve_continuum(kinetic.Model.monodisperse(10, 0.0), _smooth(2.0), [0.0, 1.0], eps=0.2)
    with pytest.raises(ValueError, match="model"):
        solve_continuum(kinetic.Model.bidisperse(10, 0.5), _smooth(2.0), [0.0, 1.0], eps=0.2)
    # x = 1 is no gravity, beta = 0: allowed.
    flat = solve_continuum(kinetic.Model.monodisperse(10, 1.0), _smooth(2.0), [0.0], eps=0.2)
    assert flat.metadata["beta"] == 0.0


@pytest.mark.parametrize(
    ("model", "name"),
    [
        (_discrete(0.1, beta=1.2), r"model\.x"),  # other gravity
        (_discrete(0.1, alpha=2.0), "model"),  # other g
        (_discrete(0.02), "n_planes"),  # 100 planes, 50 cells
        (kinetic.Model.bidisperse(20, 0.5), "model"),
    ],
)
def test_on_planes_refuses_a_model_of_another_pde(model, name):
    pde = solve_continuum(_discrete(0.1), _smooth(2.0), [0.0, 1.0], eps=0.1, n_cells=50)
    with pytest.raises(ValueError, match=name):
        continuum_on_planes(model, pde)


def test_on_planes_refuses_a_discrete_trajectory():
    model = _discrete(0.2)
    master = kinetic.solve_master(
        model, _smooth(2.0)(_planes(model)), [0.0, 1.0], top_tolerance=1.0
    )
    with pytest.raises(ValueError, match="pde"):
        continuum_on_planes(model, master)


# --------------------------------------------------------------------------- result object
def test_trajectory_layout_and_metadata():
    model = MODELS["frustrated"]()
    u0 = np.linspace(0.6, 0.1, 8)
    traj = solve_continuum(model, u0[None, :], [0.0, 0.5, 1.0], beta=1.0, height=2.0, n_cells=8)
    assert traj.density.shape == (3, 1, 8)
    assert traj.species == model.species_names
    np.testing.assert_array_equal(traj.density[0, 0], u0)
    np.testing.assert_allclose(traj.coordinates, (np.arange(8) + 0.5) / 4)
    assert "cell_centres" not in traj.stats
    meta = traj.metadata
    assert meta["model"] == model.describe()
    assert (meta["beta"], meta["height"], meta["n_cells"]) == (1.0, 2.0, 8)
    # Without eps there is no discrete model: the times are tau.
    assert (meta["eps"], meta["tau_scale"]) == (None, 1.0)
    for key in ("nfev", "njev", "nlu", "wall_time", "mass_error", "clipped"):
        assert key in traj.stats
    frame = traj.to_frame()
    assert len(frame) == 3 * 8


def test_callable_initial_gives_cell_averages():
    model = MODELS["frustrated"]()
    # Gauss-Legendre with 4 nodes is exact for cubics: the average of X^3 on every cell.
    traj = solve_continuum(model, lambda X: X**3 / 8, [0.0], beta=1.0, height=2.0, n_cells=4)
    edges = np.linspace(0, 2, 5)
    averages = (edges[1:] ** 4 - edges[:-1] ** 4) / 4 / 0.5 / 8
    np.testing.assert_allclose(traj.density[0, 0], averages, rtol=1e-14)
    constant = solve_continuum(model, lambda X: 0.25, [0.0], beta=1.0, height=2.0, n_cells=4)
    np.testing.assert_array_equal(constant.density[0, 0], 0.25)


def test_times_not_starting_at_zero():
    model = MODELS["frustrated"]()
    traj = solve_continuum(model, _smooth(1.0), [0.5, 1.0], beta=1.0, height=1.0, n_cells=10)
    assert traj.times.tolist() == [0.5, 1.0]
    full = solve_continuum(model, _smooth(1.0), [0.0, 0.5, 1.0], beta=1.0, height=1.0, n_cells=10)
    np.testing.assert_allclose(traj.density, full.density[1:], atol=1e-9)


# --------------------------------------------------------------------------- bad input
GOOD = {"beta": 1.0, "height": 1.0, "n_cells": 5}


@pytest.mark.parametrize(
    ("change", "name"),
    [
        ({"n_cells": 2}, "n_cells"),
        ({"n_cells": 4.0}, "n_cells"),
        ({"height": 0.0}, "height"),
        ({"height": -1.0}, "height"),
        ({"height": np.nan}, "height"),
        ({"beta": np.nan}, "beta"),
        ({"beta": np.inf}, "beta"),
        ({"initial": [0.1, 0.2, np.nan, 0.1, 0.1]}, "initial"),
        ({"initial": [0.1, 0.2, 1.2, 0.1, 0.1]}, "initial"),
        ({"initial": [0.1, 0.2, -0.1, 0.1, 0.1]}, "initial"),
        ({"initial": [0.1, 0.2, 0.3]}, "initial"),
        ({"initial": np.full((2, 5), 0.1)}, "initial"),
        ({"initial": lambda X: 2 * X}, "initial"),
        ({"initial": lambda X: np.full_like(X, np.nan)}, "initial"),
        ({"times": [1.0, 0.5]}, "times"),
        ({"times": [0.0, 0.0]}, "times"),
        ({"times": [-1.0, 1.0]}, "times"),
        ({"method": "RK45"}, "method"),
        ({"rtol": 0.0}, "rtol"),
    ],
)
def test_bad_input_names_the_parameter(change, name):
    args = {"initial": np.full(5, 0.3), "times": [0.0, 1.0], **GOOD, **change}
    initial, times = args.pop("initial"), args.pop("times")
    with pytest.raises(ValueError, match=name):
        solve_continuum(MODELS["frustrated"](), initial, times, **args)


def test_bidisperse_model_is_refused_everywhere():
    model = kinetic.Model.bidisperse(10, 0.5)
    u = np.full(5, 0.3)
    with pytest.raises(ValueError, match="model"):
        solve_continuum(model, u, [0.0, 1.0], **GOOD)
    with pytest.raises(ValueError, match="model"):
        continuum_free_energy(model, u, beta=1.0, height=1.0)
    with pytest.raises(ValueError, match="model"):
        continuum_dissipation(model, u, beta=1.0, height=1.0)
    with pytest.raises(ValueError, match="model"):
        continuum_stationary(model, 0.3, **GOOD)
    with pytest.raises(ValueError, match="model"):
        solve_continuum("not a model", u, [0.0, 1.0], **GOOD)


@pytest.mark.parametrize(
    ("call", "name"),
    [
        (lambda m: continuum_stationary(m, 1.5, **GOOD), "mass"),
        (lambda m: continuum_stationary(m, -0.1, **GOOD), "mass"),
        (lambda m: continuum_stationary(m, 0.5, beta=1.0, height=1.0, n_cells=2), "n_cells"),
        (lambda m: continuum_stationary(m, 0.5, beta=np.nan, height=1.0, n_cells=5), "beta"),
        (lambda m: continuum_free_energy(m, np.full(5, 0.3), beta=1.0, height=0.0), "height"),
        (lambda m: continuum_free_energy(m, np.full((2, 2), 0.3), beta=1.0, height=1.0), "u"),
        (lambda m: continuum_free_energy(m, 0.3, beta=1.0, height=1.0), "u"),
        (lambda m: continuum_free_energy(m, np.full(5, 1.3), beta=1.0, height=1.0), "u"),
        (lambda m: continuum_dissipation(m, np.full(5, -0.3), beta=1.0, height=1.0), "u"),
        (lambda m: continuum_dissipation(m, np.full(5, 0.3), beta=np.inf, height=1.0), "beta"),
    ],
)
def test_bad_input_to_functionals_names_the_parameter(call, name):
    with pytest.raises(ValueError, match=name):
        call(MODELS["frustrated"]())


# ----------------------------------------------------------- functionals of a PDE result
LOWER_HALF = np.where(np.arange(16) < 8, 0.4, 0.0)  # a column tall enough at x = 0.2


@pytest.mark.parametrize("functional", [continuum_free_energy, continuum_dissipation])
def test_functionals_take_a_pde_trajectory_with_its_own_beta_and_height(functional):
    """A solve_continuum result carries its beta and height: the functionals read them, in
    both modes (the PDE on its own, and the continuum limit of a discrete model)."""
    model = kinetic.Model.monodisperse(16, 0.2, alpha=1.0)
    times = [0.0, 0.5, 4.0]
    alone = solve_continuum(model, np.full(12, 0.4), times, beta=1.3, height=2.0, n_cells=12)
    np.testing.assert_array_equal(
        functional(model, alone), functional(model, alone.density, beta=1.3, height=2.0)
    )
    limit = solve_continuum(model, LOWER_HALF, times, eps=0.25, n_cells=16)
    beta, height = limit.metadata["beta"], limit.metadata["height"]
    assert height == pytest.approx(16 * 0.25)
    np.testing.assert_array_equal(
        functional(model, limit), functional(model, limit.density, beta=beta, height=height)
    )


@pytest.mark.parametrize("functional", [continuum_free_energy, continuum_dissipation])
def test_functionals_refuse_a_trajectory_with_other_beta_or_height(functional):
    model = kinetic.Model.monodisperse(16, 0.2, alpha=1.0)
    pde = solve_continuum(model, np.full(10, 0.4), [0.0, 1.0], beta=1.3, height=2.0, n_cells=10)
    # the same values may be repeated; other values are a mistake
    assert np.array_equal(functional(model, pde, beta=1.3, height=2.0), functional(model, pde))
    with pytest.raises(ValueError, match="beta"):
        functional(model, pde, beta=1.0)
    with pytest.raises(ValueError, match="height"):
        functional(model, pde, height=3.0)
    with pytest.raises(ValueError, match="beta"):
        functional(model, pde.density, height=2.0)  # an array needs both
    discrete = kinetic.solve_master(model, LOWER_HALF[None, :], [0.0, 1.0])
    with pytest.raises(ValueError, match="solve_continuum"):
        functional(model, discrete)


def test_pde_frame_has_the_cell_positions():
    model = kinetic.Model.monodisperse(16, 0.2, alpha=1.0)
    pde = solve_continuum(model, LOWER_HALF, [0.0, 1.0], eps=0.25, n_cells=16)
    frame = pde.to_frame()
    assert list(frame.columns) == ["time", "plane", "X", "species", "density"]
    np.testing.assert_array_equal(frame["X"], pde.coordinates[frame["plane"]])
    np.testing.assert_allclose(pde.coordinates, 0.25 * (np.arange(16) + 0.5))
    discrete = kinetic.solve_master(model, LOWER_HALF[None, :], [0.0, 1.0])
    assert "X" not in discrete.to_frame().columns


def test_plane_densities_start_the_pde_with_one_cell_per_plane():
    """With eps, solve_master's initial state starts the PDE when n_cells = n_planes; with the
    default 5 cells per plane the refusal says how."""
    model = kinetic.Model.monodisperse(16, 0.2, alpha=1.0)
    with pytest.raises(ValueError, match="n_cells=16"):
        solve_continuum(model, LOWER_HALF, [0.0, 1.0], eps=0.25)
    pde = solve_continuum(model, LOWER_HALF[None, :], [0.0, 1.0], eps=0.25, n_cells=16)
    np.testing.assert_array_equal(pde.density[0, 0], LOWER_HALF)


# --------------------------------------------------------------------------- gradient flow
# The continuum limit is the gradient flow d_tau u = d_X (D d_X mu), mu = dF/du = beta X -
# log(g/f)(u), D = f g, so dF/dtau = -int D (d_X mu)^2 dX (paper Eqs. (20), (21); the paper's
# Eq. (22) prints it without the integral and without the d_X).  Below, a profile given by its
# mu(X) = m0 + A cos(pi X / H), which has d_X mu = 0, i.e. zero flux, at the floor and the lid,
# and the integral evaluated by adaptive quadrature from f and g written out here.
def _gradient_flow_case(name):
    if name == "general":  # f = u^2, g = (1-u)^2: log(f/g) = 2 logit(u)
        model = _general_model()

        def profile(X, mu):
            return expit_((mu - BETA * X) / 2.0)

        def mobility(u):
            return u**2 * (1.0 - u) ** 2

    else:  # frustrated, alpha = 1, d0 = 1: f = u, g = (1-u) exp(-1/(1-u))
        model = MODELS["frustrated"]()

        def log_f_over_g(u):
            return np.log(u) - np.log1p(-u) + 1.0 / (1.0 - u)

        def profile(X, mu):
            target = np.broadcast_to(mu - BETA * X, np.shape(X))
            return np.array([brentq(lambda u, t=t: log_f_over_g(u) - t, 1e-12, 1 - 1e-3)
                             for t in np.ravel(target)]).reshape(np.shape(X))  # fmt: skip

        def mobility(u):
            return u * (1.0 - u) * np.exp(-1.0 / (1.0 - u))

    return model, profile, mobility


BETA, HEIGHT, AMPLITUDE = 2.0, 1.0, 0.8


def _mu_of(X):
    return 1.0 + AMPLITUDE * np.cos(np.pi * X / HEIGHT)


def expit_(z):
    return 1.0 / (1.0 + np.exp(-z))


@pytest.mark.parametrize("name", ["frustrated", "general"])
def test_solver_free_energy_falls_at_the_continuum_rate_to_second_order(name):
    model, profile, mobility = _gradient_flow_case(name)

    def u0(X):
        return profile(X, _mu_of(X))

    def integrand(X):
        grad_mu = -AMPLITUDE * np.pi / HEIGHT * np.sin(np.pi * X / HEIGHT)
        return mobility(u0(X)) * grad_mu**2

    exact = -quad(integrand, 0.0, HEIGHT, epsabs=1e-14, epsrel=1e-12)[0]
    delta = 1e-4
    errors = []
    for n in (20, 40, 80):
        traj = solve_continuum(model, u0, np.array([0.0, delta, 2 * delta]), beta=BETA,
                               height=HEIGHT, n_cells=n, rtol=1e-12, atol=1e-14)  # fmt: skip
        F = continuum_free_energy(model, traj.density, beta=BETA, height=HEIGHT)
        from_solver = (-3 * F[0] + 4 * F[1] - F[2]) / (2 * delta)  # second-order one-sided
        closed = continuum_dissipation(model, traj.density[0], beta=BETA, height=HEIGHT)
        assert from_solver == pytest.approx(closed, rel=1e-5)
        errors.append(abs(from_solver - exact) / abs(exact))
    order = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all((order > 1.7) & (order < 2.3)), (errors, order)
    assert errors[-1] < 2e-3, errors
