"""The exact finite-L stationary law of the one-species chain (kinetic.stationary_law).

Oracles: the stationary vector of the chain's full generator on tiny systems (tests/
reference_chain.py, built from the rate description alone, no product form), and, as L grows,
the closed-form Gaussian limit of the system-size expansion (kinetic.linear_noise_stationary),
approached with a fitted 1/L trend.
"""

import numpy as np
import pytest
from helpers import general_model
from reference_chain import stationary_from_generator

from kinetic import Model, linear_noise_stationary, stationary_law, stationary_profile
from kinetic.fits import loglog_slope


def _generator_moments(model, grains, capacity):
    states, pi = stationary_from_generator(model, [grains], capacity)
    n = states[:, 0, :].astype(float)
    mean = pi @ n
    dev = n - mean
    var = pi @ dev**2
    cov = pi @ (dev[:, :-1] * dev[:, 1:])
    occupancy = np.zeros((model.n_planes, capacity + 1))
    for k in range(model.n_planes):
        np.add.at(occupancy[k], states[:, 0, k], pi)
    return mean, var, cov, occupancy


@pytest.mark.parametrize(
    ("model", "grains", "capacity"),
    [
        (Model.monodisperse(4, 0.5, 1.0), 7, 3),
        (Model.monodisperse(3, 0.3, 2.0, d0=2.0), 5, 4),
        (Model.monodisperse(5, 0.8, 0.0), 6, 2),  # simple exclusion
        (general_model(4, 0.6), 6, 3),
    ],
)
def test_exact_law_is_the_generators_stationary_vector(model, grains, capacity):
    mean, var, cov, occupancy = _generator_moments(model, grains, capacity)
    law = stationary_law(model, grains, capacity=capacity, occupancy=True)
    scale = capacity
    np.testing.assert_allclose(law.mean[0] * scale, mean, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(law.var[0] * scale**2, var, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(law.neighbour_cov[0] * scale**2, cov, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(law.occupancy[0], occupancy, rtol=1e-9, atol=1e-13)
    assert law.mean.shape == (1, model.n_planes)
    assert law.neighbour_cov.shape == (1, model.n_planes - 1)
    assert np.isclose(law.mean.sum() * scale, grains)


def test_law_of_a_tall_column_keeps_the_grain_count_and_anticorrelates_neighbours():
    """A product of log-concave weights conditioned on its sum is negatively associated
    (Joag-Dev & Proschan, Ann. Stat. 11, 286 (1983)): every covariance is <= 0."""
    model = Model.monodisperse(40, 0.7, 1.0)
    law = stationary_law(model, 1200, capacity=100, occupancy=True)
    assert np.isclose(law.mean.sum() * 100, 1200, rtol=1e-12)
    assert np.allclose(law.occupancy.sum(axis=-1), 1.0)
    assert np.all(law.var >= 0)
    corr = law.neighbour_corr[0][law.var[0, 1:] > 1e-8]
    assert np.all((corr > -1) & (corr < 0))  # the fixed total anticorrelates neighbours


def test_exact_law_approaches_the_gaussian_limit_like_one_over_l():
    """L Var(rho_k) -> Sigma_kk and L (E rho_k - phi_k) -> eps_k with O(1/L) corrections: the
    fitted log-log slope of the remaining discrepancy is -1."""
    model = Model.monodisperse(10, 0.5, 1.0)
    mass = 3.0
    limit = linear_noise_stationary(model, mass, capacity=1)
    sigma = limit.var[0]
    eps = limit.correction[0]
    phi = limit.mean_field[0]
    capacities = np.array([20, 40, 80, 160, 320, 640])
    var_gap, mean_gap = [], []
    for capacity in capacities:
        law = stationary_law(model, int(mass * capacity), capacity=int(capacity))
        var_gap.append(np.max(np.abs(capacity * law.var[0] - sigma)))
        mean_gap.append(np.max(np.abs(capacity * (law.mean[0] - phi) - eps)))
    slope, stderr = loglog_slope(capacities, np.array(var_gap))
    assert abs(slope + 1.0) < 0.1, (slope, stderr)
    slope, stderr = loglog_slope(capacities, np.array(mean_gap))
    assert abs(slope + 1.0) < 0.1, (slope, stderr)
    # the limits themselves are not small, and the largest L is close to them
    assert np.max(sigma) > 0.1 and np.max(np.abs(eps)) > 0.1
    assert var_gap[-1] < 0.01 * np.max(sigma) and mean_gap[-1] < 0.01 * np.max(np.abs(eps))


def test_grand_canonical_law_is_close_and_the_gap_closes_like_one_over_l():
    model = Model.monodisperse(10, 0.5, 1.0)
    mean_gap, var_gap = [], []
    capacities = np.array([20, 80, 320])
    for capacity in capacities:
        exact = stationary_law(model, 3 * int(capacity), capacity=int(capacity))
        grand = stationary_law(model, 3 * int(capacity), capacity=int(capacity), ensemble="grand")
        assert grand.ensemble == "grand"
        assert np.isclose(grand.mean.sum() * capacity, 3 * capacity)
        finite_size = np.max(np.abs(exact.mean - stationary_profile(model, 3.0)))
        mean_gap.append(np.max(np.abs(grand.mean - exact.mean)))
        # several times smaller than the finite-size effect the exact law resolves
        assert mean_gap[-1] < 0.2 * finite_size
        busy = exact.var[0] > 1e-6
        var_gap.append(np.max(np.abs(grand.var[0, busy] / exact.var[0, busy] - 1)))
        assert var_gap[-1] < 0.5 / capacity
    assert loglog_slope(capacities, np.array(mean_gap))[0] == pytest.approx(-1.0, abs=0.1)
    assert loglog_slope(capacities, np.array(var_gap))[0] == pytest.approx(-1.0, abs=0.1)


def test_empty_and_full_columns_are_point_masses():
    model = Model.monodisperse(5, 0.5, 1.0)
    empty = stationary_law(model, 0, capacity=7, occupancy=True)
    assert np.all(empty.mean == 0) and np.all(empty.var == 0)
    assert np.all(empty.occupancy[0, :, 0] == 1)
    full = stationary_law(model, 35, capacity=7)
    assert np.all(full.mean == 1) and np.all(full.var == 0)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"grains": 2.5}, "grains must be an integer"),
        ({"grains": -1}, "grains must be an integer number of grains >= 0"),
        ({"grains": "10"}, "grains must be an integer"),
        ({"grains": 41}, r"grains must be an integer in \[0, 40\]"),
        ({"capacity": 0}, "capacity must be an integer >= 1"),
        ({"capacity": 8.0}, "capacity must be an integer"),
        ({"ensemble": "micro"}, "ensemble must be one of"),
    ],
)
def test_bad_input_names_the_parameter(kwargs, match):
    args = {"grains": 10, "capacity": 8, **kwargs}
    with pytest.raises(ValueError, match=match):
        stationary_law(Model.monodisperse(5, 0.5, 1.0), **args)


def test_refuses_models_without_a_product_form():
    with pytest.raises(ValueError, match=r"one-species model.*bidisperse.*no exact product form"):
        stationary_law(Model.bidisperse(5, 0.5, 2.0), 4, capacity=8)
    with pytest.raises(ValueError, match="x must be in"):
        stationary_law(Model.monodisperse(5, 0.0, 1.0), 4, capacity=8)
    with pytest.raises(ValueError, match="model must be"):
        stationary_law("mono", 4, capacity=8)


def test_integral_floats_are_grain_counts():
    model = Model.monodisperse(5, 0.5, 1.0)
    a = stationary_law(model, 10.0, capacity=8)
    b = stationary_law(model, np.int64(10), capacity=8)
    np.testing.assert_array_equal(a.mean, b.mean)
