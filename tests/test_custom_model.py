"""A Model built by hand, ``Model(n_planes, species, "custom")``: it works everywhere, or is
refused at construction.

Oracles: the entropy written out here from its defining property ``dS/drho^i =
log(g_i(u)/rho^i)`` (docs/physics.md "Lyapunov functional"), detailed balance on every bond at
stationarity (``dS/dE = log(1/x_i)``, paper Eq. (15)), the long-time master equation, and the
built-in constructors, whose species a hand-built model may reuse under any label.
"""

import warnings

import numpy as np
import pytest

import kinetic
from kinetic import FrustratedMobility, Identity, Model, Species, UserFunction


def _linear(u):
    return 1.0 - u


def _square(u):
    return (1.0 - u) ** 2


def _custom(n_planes=12, x_small=0.4, x_big=0.6):
    """Sizes 1 and 2, mobilities 1 - u and (1 - u)^2 = h^size with h = 1 - u."""
    small = Species("small", 1.0, x_small, Identity(), UserFunction(_linear))
    big = Species("big", 2.0, x_big, Identity(), UserFunction(_square))
    return Model(n_planes, (small, big), "custom")


def _hand_entropy(rho):
    """S = sum_i (rho_i - rho_i log rho_i) + int_0^u log(1 - v) dv (g_i(0) = 1)."""
    small, big = rho[..., 0, :], rho[..., 1, :]
    u = small + 2.0 * big
    grains = sum(r - r * np.log(r) for r in (small, big))
    return grains - (1.0 - u) * np.log(1.0 - u) - u


def _loose(n_planes=12):
    rho = np.zeros((2, n_planes))
    rho[0, :3] = 0.5  # 1.5 small
    rho[1, :4] = 0.25  # 1.0 big
    return rho


def _random_state(rng, n_planes=12):
    u = rng.uniform(0.05, 0.9, n_planes)
    share = rng.uniform(0.1, 0.9, n_planes)
    return np.stack([(1 - share) * u, share * u / 2.0])


# --------------------------------------------------------------------------- free energy
def test_free_energy_counts_every_species(rng):
    model = _custom()
    rho = _random_state(rng)
    k = np.arange(model.n_planes)
    expected = np.sum(model.gamma[:, None] * k * rho) - _hand_entropy(rho).sum()
    assert kinetic.free_energy(model, rho) == pytest.approx(expected, rel=1e-12, abs=1e-12)
    # the big grains alone change F (the bug: F read species 0 only)
    moved = rho.copy()
    moved[1] = moved[1, ::-1] * 0.5
    assert kinetic.free_energy(model, moved) != pytest.approx(kinetic.free_energy(model, rho))


def test_entropy_gradient_is_log_g_over_rho_with_quadrature(rng):
    """Mobilities with no closed-form entropy: S comes from a quadrature of log h; its gradient
    must be log(g_i(u)/rho^i) for both species (central differences)."""
    small = Species("small", 1.0, 0.5, Identity(), UserFunction(lambda u: (1 - u) * np.exp(-u)))
    big = Species(
        "big", 3.0, 0.3, Identity(), UserFunction(lambda u: (1 - u) ** 3 * np.exp(-3 * u))
    )
    model = Model(6, (small, big), "custom")
    rho = np.stack([rng.uniform(0.05, 0.3, 6), rng.uniform(0.02, 0.15, 6)])
    h = 1e-6
    for i in range(2):
        step = np.zeros_like(rho)
        step[i] = h
        grad = (model.entropy(rho + step) - model.entropy(rho - step)) / (2 * h)
        np.testing.assert_allclose(grad, model.log_ratio(rho)[i], rtol=1e-7, atol=1e-7)


def test_free_energy_falls_at_the_exact_rate_along_the_master_equation(rng):
    model = _custom()
    times = np.logspace(-2, 2, 17)  # before F reaches its round-off floor
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", kinetic.ColumnTooShortWarning)
        traj = kinetic.solve_master(model, _loose(), times)
    energy = kinetic.free_energy(model, traj.density)
    assert np.all(np.diff(energy) < -1e-9)
    rho = traj.density[4]
    drift = model.rate_of_change(rho)
    eps = 1e-6
    numeric = (
        kinetic.free_energy(model, rho + eps * drift)
        - kinetic.free_energy(model, rho - eps * drift)
    ) / (2 * eps)
    assert kinetic.free_energy_rate(model, rho) == pytest.approx(numeric, rel=1e-6)


def test_hand_built_copies_of_builtin_models_ignore_the_label(rng):
    """What a model computes follows its species, not its ``kind`` string."""
    bi = Model.bidisperse(10, 0.5, alpha=2.0, x_big=0.3)
    mono = Model.monodisperse(10, 0.4, alpha=1.5, d0=2.0)
    for built, label in ((bi, "custom"), (mono, "custom"), (mono, "bidisperse")):
        copy = Model(built.n_planes, built.species, label)
        rho = rng.uniform(0.01, 0.3, (built.n_species, 10))
        assert kinetic.free_energy(copy, rho) == pytest.approx(
            kinetic.free_energy(built, rho), rel=1e-13
        )
    np.testing.assert_allclose(
        kinetic.stationary_profile(Model(10, bi.species, "custom"), (2.0, 1.0)),
        kinetic.stationary_profile(bi, (2.0, 1.0)),
        rtol=1e-12,
    )


# --------------------------------------------------------------------------- stationary
def test_stationary_profile_balances_every_bond_and_is_the_long_time_limit():
    model = _custom(n_planes=20)
    profile = kinetic.stationary_profile(model, (1.5, 1.0))
    np.testing.assert_allclose(profile.sum(axis=1), [1.5, 1.0], rtol=1e-12)
    slope = kinetic.entropy_slope(model, profile)
    np.testing.assert_allclose(slope, np.broadcast_to(model.gamma[:, None], slope.shape), atol=1e-9)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", kinetic.ColumnTooShortWarning)
        rho0 = np.zeros((2, 20))
        rho0[0, :3], rho0[1, :4] = 0.5, 0.25
        late = kinetic.solve_master(model, rho0, [1e5], rtol=1e-10, atol=1e-14).final
    np.testing.assert_allclose(late, profile, atol=1e-9)
    # the minimum of F at fixed masses: a mass-preserving perturbation raises F
    bump = np.zeros_like(profile)
    bump[1, 2], bump[1, 3] = 1e-3, -1e-3
    assert kinetic.free_energy(model, profile + bump) > kinetic.free_energy(model, profile)


def test_three_species_stationary_profile():
    sizes = (1.0, 2.0, 3.0)
    species = tuple(
        Species(name, s, x, Identity(), FrustratedMobility(1.0, s, s))
        for name, s, x in zip(("a", "b", "c"), sizes, (0.5, 0.4, 0.3), strict=True)
    )
    model = Model(15, species, "three")
    profile = kinetic.stationary_profile(model, (1.0, 0.5, 0.3))
    np.testing.assert_allclose(profile.sum(axis=1), [1.0, 0.5, 0.3], rtol=1e-11)
    slope = kinetic.entropy_slope(model, profile)
    np.testing.assert_allclose(slope, np.broadcast_to(model.gamma[:, None], slope.shape), atol=1e-8)
    with pytest.raises(ValueError, match=r"^mass must be 3 values"):
        kinetic.stationary_profile(model, (1.0, 0.5))


# --------------------------------------------------------------------------- other solvers
def test_kmc_and_linear_noise_run_the_hand_built_model():
    model = _custom(n_planes=8)
    counts = np.zeros((2, 8), dtype=np.int64)
    counts[0, :3], counts[1, :3] = 5, 2
    traj = kinetic.simulate_kmc(
        model, counts=counts, times=[0.0, 1.0, 5.0], capacity=10, replicas=20, seed=3
    )
    totals = np.rint(traj.replicas.sum(axis=-1) * 10)
    assert np.all(totals == counts.sum(axis=-1))
    noise = kinetic.linear_noise_stationary(model, (1.5, 0.6), capacity=50)
    np.testing.assert_allclose(noise.mean_field, kinetic.stationary_profile(model, (1.5, 0.6)))
    cov = noise.covariance
    assert np.all(np.linalg.eigvalsh(0.5 * (cov + cov.T)) > -1e-12)


# --------------------------------------------------------------------------- refusals
GOOD = Species("small", 1.0, 0.5, Identity(), UserFunction(_linear))
BIG = Species("big", 2.0, 0.5, Identity(), UserFunction(_square))


def _one(size=1.0, x=0.5, f=None, g=None):
    return Model(5, (Species("s", size, x, f or Identity(), g or GOOD.mobility),), "c")


def _with_big(f=None, g=None, size=2.0):
    return Model(5, (GOOD, Species("big", size, 0.5, f or Identity(), g or BIG.mobility)), "c")


@pytest.mark.parametrize(
    ("build", "match"),
    [
        (lambda: Model(1, (GOOD,), "custom"), r"^n_planes must"),
        (lambda: Model(5, (), "custom"), r"^species must"),
        (lambda: Model(5, ("grain",), "custom"), r"^species must"),
        (lambda: Model(5, (GOOD,), ""), r"^kind must"),
        (lambda: Model(5, (GOOD, GOOD), "custom"), r"^species names must be distinct"),
        (lambda: _one(size=0.5), r"^size must"),
        (lambda: _one(x=1.5), r"^x must"),
        (lambda: _one(f=FrustratedMobility(1, 1, 1)), r"^activity must be kinetic.Identity or"),
        (lambda: _one(g=Identity()), r"^mobility must be kinetic.FrustratedMobility"),
        (lambda: _one(g=FrustratedMobility(0, 1, 1)), r"^mobility d0 must"),
        (lambda: _one(g=UserFunction(lambda u: 1 - u / 2)), r"^g must satisfy g\(1\) = 0"),
        (lambda: _with_big(size=0.9), r"^size of species 'big' must"),
        (
            lambda: _with_big(g=UserFunction(lambda u: 1 - u / 2)),
            r"^g of species 'big' must satisfy g\(1\) = 0",
        ),
        (
            lambda: _with_big(f=UserFunction(lambda r: r**2)),
            r"^activity of species 'big' must be kinetic.Identity",
        ),
        (
            lambda: _with_big(g=UserFunction(lambda u: (1 - u) ** 3)),
            r"^mobility of species 'big' must be g\(u\) = g\(0\) h\(u\)\^size",
        ),
        (
            lambda: Model(5, (Species("s", 1, 0.5, Identity(), FrustratedMobility(1, 1, 1)),
                              Species("b", 2, 0.5, Identity(), FrustratedMobility(1, 3, 2))), "c"),
            r"^mobility of species 'b' must be",
        ),
    ],
)  # fmt: skip
def test_construction_refuses_what_cannot_work(build, match):
    with np.errstate(all="ignore"), pytest.raises(ValueError, match=match):
        build()


def test_entropy_condition_accepts_constant_prefactors():
    """g_i = c_i h^{s_i} with different c_i has an entropy (the rho^i log g_i(0) terms)."""
    small = Species("small", 1.0, 0.5, Identity(), FrustratedMobility(0.5, 1.0, 1.0))
    big = Species("big", 2.0, 0.5, Identity(), UserFunction(
        lambda u: 0.8 * _square(u) * np.exp(-2 / np.maximum(1 - u, 1e-300))))  # fmt: skip
    with np.errstate(all="ignore"):
        model = Model(6, (small, big), "custom")
    rho = np.array([[0.2, 0.1, 0.05, 0, 0, 0], [0.1, 0.1, 0.05, 0, 0, 0]])
    h = 1e-6
    step = np.zeros_like(rho)
    step[1, 0] = h
    grad = (model.entropy(rho + step) - model.entropy(rho - step))[0] / (2 * h)
    assert grad == pytest.approx(model.log_ratio(rho)[1, 0], rel=1e-7)
