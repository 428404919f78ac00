"""One API grammar (issue 22): ``f(model, initial_or_data, times, *, keywords)``, capacity a
keyword, grain counts only by name (``counts=``), masses and grains both spelled explicitly,
one time variable per solver call.  Each old spelling still works for one release: it warns
(``DeprecationWarning``) and gives the same answer, bit for bit."""

from __future__ import annotations

import inspect
import re

import numpy as np
import pytest

import kinetic
from kinetic import Model

MODEL = Model.monodisperse(4, 0.5)
COUNTS = np.array([6, 3, 1, 0])  # integer dtype: the old spelling of counts
CAPACITY = 8
DEPRECATED = pytest.warns(DeprecationWarning, match="counts=initial")


def _public_functions():
    return [
        (name, obj)
        for name in kinetic.__all__
        if inspect.isfunction(obj := getattr(kinetic, name))
    ]  # fmt: skip


@pytest.mark.parametrize(("name", "fn"), _public_functions())
def test_the_grammar_holds_for_every_public_function(name, fn):
    """``model`` first, ``capacity`` and ``counts`` keyword-only, wherever they appear."""
    params = inspect.signature(fn).parameters
    if "model" in params:
        assert next(iter(params)) == "model", name
    for keyword in ("capacity", "counts", "time_unit"):
        if keyword in params:
            assert params[keyword].kind is inspect.Parameter.KEYWORD_ONLY, (name, keyword)


# ------------------------------------------------------------------ counts=
def test_kmc_counts_keyword_is_the_old_integer_initial_bit_for_bit():
    kw = {"capacity": CAPACITY, "replicas": 3, "seed": 5, "workers": 1}
    new = kinetic.simulate_kmc(MODEL, counts=COUNTS, times=[0.5, 2.0], **kw)
    with DEPRECATED:
        old = kinetic.simulate_kmc(MODEL, COUNTS, [0.5, 2.0], **kw)
    np.testing.assert_array_equal(new.replicas, old.replicas)
    assert new.metadata["initial_counts"] == [[6, 3, 1, 0]]
    # the same state as densities: the same chain, the same numbers
    dens = kinetic.simulate_kmc(MODEL, COUNTS / CAPACITY, [0.5, 2.0], **kw)
    np.testing.assert_array_equal(new.replicas, dens.replicas)


def test_counts_may_be_whole_floats_and_are_not_read_as_densities():
    """``counts=`` are grains whatever the dtype: 1.0 is one grain, not a full plane."""
    run = kinetic.simulate_kmc(
        MODEL, counts=np.array([1.0, 0.0, 0.0, 0.0]), times=[0.0], capacity=CAPACITY, seed=1
    )
    np.testing.assert_array_equal(run.density[0, 0], [1 / CAPACITY, 0, 0, 0])
    full = kinetic.simulate_kmc(MODEL, np.array([1.0, 0, 0, 0]), [0.0], capacity=CAPACITY, seed=1)
    np.testing.assert_array_equal(full.density[0, 0], [1.0, 0, 0, 0])


def test_linear_noise_counts_keyword_is_the_old_integer_initial_bit_for_bit():
    new = kinetic.linear_noise(MODEL, counts=COUNTS, times=[1.0, 3.0], capacity=CAPACITY)
    with DEPRECATED:
        old = kinetic.linear_noise(MODEL, COUNTS, [1.0, 3.0], capacity=CAPACITY)
    np.testing.assert_array_equal(new.mean, old.mean)
    np.testing.assert_array_equal(new.covariance, old.covariance)


def test_scaling_error_counts_keyword_is_the_old_integer_initial_bit_for_bit():
    counts = np.array([30, 20, 10, 0, 0, 0])
    model = Model.monodisperse(6, 0.2)
    new = kinetic.estimate_scaling_error(model, counts=counts, times=[1.0, 10.0], capacity=40)
    with DEPRECATED:
        old = kinetic.estimate_scaling_error(model, counts, [1.0, 10.0], capacity=40)
    np.testing.assert_array_equal(new["scaling_error_density"], old["scaling_error_density"])


@pytest.mark.parametrize(
    "solve",
    [
        lambda **kw: kinetic.simulate_kmc(MODEL, capacity=CAPACITY, seed=0, **kw),
        lambda **kw: kinetic.linear_noise(MODEL, capacity=CAPACITY, **kw),
        lambda **kw: kinetic.estimate_scaling_error(MODEL, capacity=CAPACITY, **kw),
    ],
    ids=["simulate_kmc", "linear_noise", "estimate_scaling_error"],
)
def test_initial_and_counts_are_exclusive_and_checked(solve):
    with pytest.raises(ValueError, match="initial and counts are exclusive"):
        solve(initial=COUNTS / CAPACITY, counts=COUNTS, times=[1.0])
    with pytest.raises(ValueError, match="give the initial state"):
        solve(times=[1.0])
    with pytest.raises(ValueError, match="counts must be whole numbers"):
        solve(counts=COUNTS + 0.5, times=[1.0])
    with pytest.raises(ValueError, match=re.escape("counts must have shape (n_species, n_planes)")):
        solve(counts=COUNTS[:3], times=[1.0])
    with pytest.raises(ValueError, match="counts must be >= 0"):
        solve(counts=-COUNTS, times=[1.0])
    with pytest.raises(ValueError, match="capacity = 8 is too small"):
        solve(counts=COUNTS * 2, times=[1.0])
    with pytest.raises(ValueError, match="times is required"):
        solve(counts=COUNTS)


def test_counts_from_density_positional_capacity_is_deprecated():
    rho = np.array([0.7, 0.4, 0.1, 0.0])
    new = kinetic.counts_from_density(MODEL, rho, capacity=CAPACITY)
    with pytest.warns(DeprecationWarning, match=re.escape("pass capacity by keyword")):
        old = kinetic.counts_from_density(MODEL, rho, CAPACITY)
    np.testing.assert_array_equal(new, old)
    with pytest.raises(TypeError, match="multiple values"):
        kinetic.counts_from_density(MODEL, rho, CAPACITY, capacity=CAPACITY)
    with pytest.raises(TypeError, match="positional arguments"):
        kinetic.counts_from_density(MODEL, rho, CAPACITY, 3)


# ------------------------------------------------------------------ stationary_law
def test_stationary_law_capacity_keyword_and_mass_or_grains():
    model = Model.monodisperse(6, 0.5)
    new = kinetic.stationary_law(model, 18, capacity=10)
    with pytest.warns(DeprecationWarning, match=re.escape("capacity=...")):
        old = kinetic.stationary_law(model, 18, 10)
    by_mass = kinetic.stationary_law(model, mass=1.8, capacity=10)
    for law in (old, by_mass):
        np.testing.assert_array_equal(law.mean, new.mean)
        np.testing.assert_array_equal(law.var, new.var)
    assert by_mass.grains == 18 and by_mass.mass == pytest.approx(1.8)
    with pytest.raises(ValueError, match="exactly one of the two"):
        kinetic.stationary_law(model, 18, capacity=10, mass=1.8)
    with pytest.raises(ValueError, match="exactly one of the two"):
        kinetic.stationary_law(model, capacity=10)
    with pytest.raises(ValueError, match="mass x capacity must be a whole number of grains"):
        kinetic.stationary_law(model, mass=1.85, capacity=10)
    with pytest.raises(ValueError, match="mass must be"):
        kinetic.stationary_law(model, mass=-1.0, capacity=10)


def test_step_profile_takes_the_model_or_its_planes():
    model = Model.monodisperse(12, 0.5)
    np.testing.assert_array_equal(
        kinetic.step_profile(model, 4.5), kinetic.step_profile(12, 4.5)
    )  # fmt: skip
    with pytest.raises(ValueError, match="one species"):
        kinetic.step_profile(Model.bidisperse(12, 0.5), 4.5)


# ------------------------------------------------------------------ continuum
EPS = 0.125  # eps^2 / 2 = 1/128 exactly: the t and tau grids below are the same numbers
COLUMN = Model.monodisperse(16, (1 - EPS / 2) / (1 + EPS / 2))  # beta = 1, height 2


def _u0(X):
    return 0.3 + 0.2 * np.cos(np.pi * X / 2)


def test_solve_continuum_times_in_t_or_tau_by_name():
    in_t = kinetic.solve_continuum(COLUMN, _u0, [0.0, 32.0, 64.0], eps=EPS)
    named = kinetic.solve_continuum(COLUMN, _u0, [0.0, 32.0, 64.0], eps=EPS, time_unit="t")
    in_tau = kinetic.solve_continuum(COLUMN, _u0, [0.0, 0.25, 0.5], eps=EPS, time_unit="tau")
    assert in_t.metadata["time_unit"] == "t" and in_tau.metadata["time_unit"] == "tau"
    np.testing.assert_array_equal(in_t.density, named.density)
    np.testing.assert_array_equal(in_t.density, in_tau.density)
    np.testing.assert_array_equal(in_tau.times, [0.0, 0.25, 0.5])
    np.testing.assert_array_equal(in_t.metadata["tau_scale"] * in_t.times, in_tau.times)
    # read at the planes, both are in the model's t
    a, b = kinetic.continuum_on_planes(COLUMN, in_t), kinetic.continuum_on_planes(COLUMN, in_tau)
    np.testing.assert_array_equal(a.times, b.times)
    np.testing.assert_array_equal(a.density, b.density)
    assert a.metadata["time_unit"] == b.metadata["time_unit"] == "t"


def test_solve_continuum_time_unit_errors():
    with pytest.raises(ValueError, match="time_unit must be 't' or 'tau'"):
        kinetic.solve_continuum(COLUMN, _u0, [0.0, 1.0], eps=EPS, time_unit="s")
    with pytest.raises(ValueError, match="time_unit='t' needs eps"):
        kinetic.solve_continuum(
            COLUMN, _u0, [0.0, 0.5], beta=1.0, height=2.0, n_cells=8, time_unit="t"
        )  # fmt: skip
    pde = kinetic.solve_continuum(COLUMN, _u0, [0.0, 0.5], beta=1.0, height=2.0, n_cells=8)
    assert pde.metadata["time_unit"] == "tau"


def test_continuum_on_planes_old_order_is_deprecated():
    pde = kinetic.solve_continuum(COLUMN, _u0, [0.0, 64.0], eps=EPS)
    new = kinetic.continuum_on_planes(COLUMN, pde)
    with pytest.warns(DeprecationWarning, match=re.escape("continuum_on_planes(model, pde)")):
        old = kinetic.continuum_on_planes(pde, COLUMN)
    np.testing.assert_array_equal(new.density, old.density)
    np.testing.assert_array_equal(new.times, old.times)
