"""The model as data: constructors, validation, currents, Jacobian, compiled twins, protocols.

The currents are checked against the formulas of docs/physics.md written out by hand here (not via
the package's Function objects), the analytic Jacobian against finite differences, and the
compiled RODAS kernel's right-hand side and block-Thomas solver against the NumPy model.
"""

import math

import numpy as np
import pytest
from helpers import general_model

import kinetic
from kinetic import Model, Protocol
from kinetic._kernels import master_rodas
from kinetic.master import _MasterSystem


# --------------------------------------------------------------------------- helpers
def _hand_currents_mono(rho, x, alpha, d0):
    """A_k, B_k of docs/physics.md for f = rho, g = (1-rho) d0 exp(-alpha/(1-rho))."""
    p_up, p_down = x / (1 + x), 1 / (1 + x)
    g = (1 - rho) * d0 * np.exp(-alpha / (1 - rho))
    return p_up * rho[:-1] * g[1:], p_down * rho[1:] * g[:-1]


def _hand_currents_bi(small, big, x_s, x_b, alpha):
    """Per-species currents of Eq. (dymo): J^i = p_up rho^i_k D^i(u_{k+1}) - p_down ..."""
    u = small + alpha * big
    d_s = (1 - u) * np.exp(-1 / (1 - u))
    d_b = (1 - u) ** alpha * np.exp(-alpha / (1 - u))
    out = []
    for rho, d, x in ((small, d_s, x_s), (big, d_b, x_b)):
        p_up, p_down = x / (1 + x), 1 / (1 + x)
        out.append((p_up * rho[:-1] * d[1:], p_down * rho[1:] * d[:-1]))
    return out


def _random_bidisperse(rng, n_planes, alpha, max_volume=0.95):
    volume = rng.uniform(0.05, max_volume, n_planes)
    share = rng.uniform(0.1, 0.9, n_planes)
    return np.stack([(1 - share) * volume, share * volume / alpha])


def _kernel_parameters(model):
    mobs = [s.mobility for s in model.species]
    return (
        model.sizes.astype(float),
        np.log([m.d0 for m in mobs]),
        np.array([m.alpha for m in mobs], float),
        np.array([m.power for m in mobs], float),
    )


# --------------------------------------------------------------------------- constructors
def test_monodisperse_parameters_and_probabilities():
    model = Model.monodisperse(12, 0.25, alpha=1.5, d0=2.0)
    (grain,) = model.species
    assert model.n_planes == 12 and model.n_species == 1 and model.kind == "monodisperse"
    assert grain.p_up == pytest.approx(0.2) and grain.p_down == pytest.approx(0.8)
    assert grain.p_up / grain.p_down == pytest.approx(0.25)
    assert model.gamma[0] == pytest.approx(np.log(4.0))
    assert Model.monodisperse(3, 0.0).gamma[0] == np.inf
    # the mobility is D0 (1-rho) exp(-alpha/(1-rho)) and vanishes at rho = 1
    rho = np.array([0.0, 0.3, 0.9, 1.0])
    expected = 2.0 * (1 - rho[:3]) * np.exp(-1.5 / (1 - rho[:3]))
    np.testing.assert_allclose(grain.mobility(rho)[:3], expected, rtol=1e-14)
    assert grain.mobility(rho)[3] == 0.0
    assert model.describe()["alpha"] == 1.5


def test_bidisperse_species_and_the_power_alpha_relation():
    model = Model.bidisperse(9, 0.5, alpha=2.5, x_big=0.3)
    assert model.species_names == ("small", "big")
    np.testing.assert_array_equal(model.sizes, [1.0, 2.5])
    np.testing.assert_allclose(model.x, [0.5, 0.3])
    u = np.linspace(0.0, 0.99, 50)
    d_s = model.species[0].mobility(u)
    d_b = model.species[1].mobility(u)
    # D^b = (D^s)^alpha: what makes an entropy exist (docs/physics.md); do not "simplify" it
    np.testing.assert_allclose(d_b, d_s**2.5, rtol=1e-12)
    np.testing.assert_allclose(d_s, (1 - u) * np.exp(-1 / (1 - u)), rtol=1e-13)
    assert Model.bidisperse(9, 0.5).x[1] == 0.5  # x_big defaults to x


def test_with_x_replaces_gravity_and_validates():
    model = Model.bidisperse(5, 0.5)
    np.testing.assert_allclose(model.with_x([0.2, 0.7]).x, [0.2, 0.7])
    np.testing.assert_allclose(model.with_x(0.1).x, [0.1, 0.1])
    assert model.x[0] == 0.5  # frozen: the original is untouched
    with pytest.raises(ValueError, match=r"^x must"):
        model.with_x(1.5)


GOOD_G = lambda r: 1.0 - r  # noqa: E731


@pytest.mark.parametrize(
    ("build", "match"),
    [
        (lambda: Model.monodisperse(1, 0.5), r"^n_planes must"),
        (lambda: Model.monodisperse(0, 0.5), r"^n_planes must"),
        (lambda: Model.monodisperse(4.0, 0.5), r"^n_planes must"),
        (lambda: Model.monodisperse(True, 0.5), r"^n_planes must"),
        (lambda: Model.monodisperse(5, -0.1), r"^x must"),
        (lambda: Model.monodisperse(5, 1.01), r"^x must"),
        (lambda: Model.monodisperse(5, math.nan), r"^x must"),
        (lambda: Model.monodisperse(5, math.inf), r"^x must"),
        (lambda: Model.monodisperse(5, "0.5"), r"^x must"),
        (lambda: Model.monodisperse(5, 0.5, alpha=-1e-9), r"^alpha must"),
        (lambda: Model.monodisperse(5, 0.5, alpha=math.nan), r"^alpha must"),
        (lambda: Model.monodisperse(5, 0.5, d0=0.0), r"^d0 must"),
        (lambda: Model.monodisperse(5, 0.5, d0=-1.0), r"^d0 must"),
        (lambda: Model.monodisperse(5, 0.5, d0=math.inf), r"^d0 must"),
        (lambda: Model.bidisperse(1, 0.5), r"^n_planes must"),
        (lambda: Model.bidisperse(5, 2.0), r"^x must"),
        (lambda: Model.bidisperse(5, math.nan), r"^x must"),
        (lambda: Model.bidisperse(5, 0.5, alpha=0.99), r"^alpha must"),
        (lambda: Model.bidisperse(5, 0.5, alpha=0.0), r"^alpha must"),
        (lambda: Model.bidisperse(5, 0.5, x_big=1.5), r"^x_big must"),
        (lambda: Model.bidisperse(5, 0.5, x_big=-0.5), r"^x_big must"),
        (lambda: Model.bidisperse(5, 0.5, x_big=math.nan), r"^x_big must"),
        (lambda: Model.general(1, 0.5, lambda r: r, GOOD_G), r"^n_planes must"),
        (lambda: Model.general(5, -1.0, lambda r: r, GOOD_G), r"^x must"),
        # f not non-decreasing
        (lambda: Model.general(5, 0.5, lambda r: r * (1 - r), GOOD_G), r"^f must be non-decr"),
        # g increasing somewhere
        (lambda: Model.general(5, 0.5, lambda r: r, lambda r: (1 - r) * (1 + 4 * r)), r"^g must"),
        (lambda: Model.general(5, 0.5, lambda r: r, lambda r: r), r"^g must be non-incr"),
        # f(0) != 0
        (lambda: Model.general(5, 0.5, lambda r: 0.1 + r, GOOD_G), r"^f must satisfy f\(0\)"),
        # f(1) = 0 everywhere (f identically zero)
        (lambda: Model.general(5, 0.5, lambda r: 0 * r, GOOD_G), r"^f must satisfy"),
        # g(1) != 0
        (lambda: Model.general(5, 0.5, lambda r: r, lambda r: 1 - 0.5 * r), r"^g must satisfy"),
        # negative or non-finite values
        (lambda: Model.general(5, 0.5, lambda r: r - 0.5, GOOD_G), r"^f must be >= 0"),
        (lambda: Model.general(5, 0.5, lambda r: r, lambda r: np.log(1 - r)), r"^g must"),
        # not vectorised: math functions and Python control flow on an array
        (lambda: Model.general(5, 0.5, lambda r: math.sqrt(r), GOOD_G), r"^f must be a vect"),
        (
            lambda: Model.general(5, 0.5, lambda r: r if r < 0.5 else 0.5, GOOD_G),
            r"^f must be a vect",
        ),
        (lambda: Model.general(5, 0.5, lambda r: r, lambda r: 1 - float(r)), r"^g must be a vect"),
        # wrong output shape
        (lambda: Model.general(5, 0.5, lambda r: r[:10], GOOD_G), r"^f must"),
    ],
)
def test_model_constructors_refuse_bad_input(build, match):
    with np.errstate(all="ignore"), pytest.raises(ValueError, match=match):
        build()


def test_general_accepts_valid_functions():
    model = general_model(7, 0.6)
    assert model.kind == "general"
    rho = np.linspace(0, 1, 11)
    np.testing.assert_allclose(model.species[0].activity(rho), rho**2)


# --------------------------------------------------------------------------- densities
@pytest.mark.parametrize(
    ("density", "match"),
    [
        (np.full(5, 0.5), r"^initial must have shape"),
        (np.full((2, 6), 0.25), r"^initial must have shape"),
        (np.array([0.5, -1e-3, 0.2, 0.1, 0.0, 0.0]), r"^initial must be >= 0"),
        (np.array([0.5, np.nan, 0.2, 0.1, 0.0, 0.0]), r"^initial must be finite"),
        (np.array([0.5, np.inf, 0.2, 0.1, 0.0, 0.0]), r"^initial must be finite"),
        (np.array([0.5, 1.01, 0.2, 0.1, 0.0, 0.0]), r"^initial: occupied volume"),
    ],
)
def test_as_density_refuses_bad_profiles(density, match):
    with pytest.raises(ValueError, match=match):
        Model.monodisperse(6, 0.5).as_density(density)


def test_as_density_checks_volume_not_grains_for_bidisperse():
    model = Model.bidisperse(3, 0.5, alpha=2.0)
    ok = np.array([[0.5, 0.1, 0.0], [0.25, 0.1, 0.0]])  # volume 1.0 on plane 0
    np.testing.assert_array_equal(model.as_density(ok), ok)
    with pytest.raises(ValueError, match=r"^initial: occupied volume"):
        model.as_density(np.array([[0.5, 0.1, 0.0], [0.3, 0.1, 0.0]]))
    with pytest.raises(ValueError, match=r"^initial must have shape"):
        model.as_density(np.zeros(3))
    np.testing.assert_allclose(model.volume_fraction(ok), [1.0, 0.3, 0.0])


# --------------------------------------------------------------------------- currents
def test_monodisperse_currents_match_the_hand_written_formula(rng):
    x, alpha, d0 = 0.37, 1.3, 0.8
    model = Model.monodisperse(15, x, alpha, d0)
    rho = rng.uniform(0.0, 0.97, 15)
    up, down = model.currents(rho[None, :])
    a, b = _hand_currents_mono(rho, x, alpha, d0)
    np.testing.assert_allclose(up[0], a, rtol=1e-13)
    np.testing.assert_allclose(down[0], b, rtol=1e-13)
    # rate of change: d rho_k/dt = J_{k-1} - J_k with J_{-1} = J_{K-1} = 0
    j = a - b
    expected = np.concatenate([[0.0], j]) - np.concatenate([j, [0.0]])
    np.testing.assert_allclose(model.rate_of_change(rho[None, :])[0], expected, atol=1e-15)
    # the x argument overrides the model's gravity
    up0, _ = model.currents(rho[None, :], x=0.0)
    assert np.all(up0 == 0.0)


def test_bidisperse_currents_match_eq_dymo(rng):
    model = Model.bidisperse(11, 0.6, alpha=2.0, x_big=0.45)
    rho = _random_bidisperse(rng, 11, 2.0)
    up, down = model.currents(rho)
    for i, (a, b) in enumerate(_hand_currents_bi(rho[0], rho[1], 0.6, 0.45, 2.0)):
        np.testing.assert_allclose(up[i], a, rtol=1e-13)
        np.testing.assert_allclose(down[i], b, rtol=1e-13)


def test_currents_broadcast_over_leading_axes(rng):
    model = Model.bidisperse(6, 0.5)
    stack = np.stack([_random_bidisperse(rng, 6, 2.0) for _ in range(4)])
    up, down = model.currents(stack)
    assert up.shape == down.shape == (4, 2, 5)
    for n in range(4):
        single_up, single_down = model.currents(stack[n])
        np.testing.assert_array_equal(up[n], single_up)
        np.testing.assert_array_equal(down[n], single_down)
    assert model.rate_of_change(stack).shape == stack.shape


@pytest.mark.parametrize("kind", ["mono", "bi", "general"])
def test_rate_of_change_conserves_mass_exactly(kind, rng):
    if kind == "mono":
        model, rho = Model.monodisperse(20, 0.7, 2.0), rng.uniform(0, 0.99, (1, 20))
    elif kind == "bi":
        model, rho = Model.bidisperse(20, 0.7), _random_bidisperse(rng, 20, 2.0)
    else:
        model, rho = general_model(20, 0.6), rng.uniform(0, 0.99, (1, 20))
    rate = model.rate_of_change(rho)
    scale = np.abs(rate).max()
    assert scale > 0
    np.testing.assert_allclose(rate.sum(axis=-1), 0.0, atol=1e-15 * 20 * scale)


# --------------------------------------------------------------------------- Jacobian
def _fd_jacobian(system, y, step=1e-7):
    jac = np.empty((y.size, y.size))
    for j in range(y.size):
        hi, lo = y.copy(), y.copy()
        hi[j] += step
        lo[j] -= step
        jac[:, j] = (system.rhs(0.0, hi) - system.rhs(0.0, lo)) / (2 * step)
    return jac


@pytest.mark.parametrize("kind", ["mono", "naive", "bi", "bi_x_big", "general"])
def test_sparse_jacobian_matches_finite_differences(kind, rng):
    if kind == "mono":
        model, rho = Model.monodisperse(9, 0.4, 1.7, 1.3), rng.uniform(0.05, 0.9, (1, 9))
    elif kind == "naive":
        model, rho = Model.monodisperse(9, 0.4, 0.0), rng.uniform(0.05, 0.9, (1, 9))
    elif kind == "bi":
        model, rho = Model.bidisperse(7, 0.5, 2.0), _random_bidisperse(rng, 7, 2.0, 0.9)
    elif kind == "bi_x_big":
        model, rho = Model.bidisperse(7, 0.5, 3.0, 0.2), _random_bidisperse(rng, 7, 3.0, 0.9)
    else:
        model, rho = general_model(9, 0.6), rng.uniform(0.05, 0.9, (1, 9))
    system = _MasterSystem(model, model.x)
    y = system.pack(rho)
    analytic = system.jacobian(0.0, y).toarray()
    numeric = _fd_jacobian(system, y)
    np.testing.assert_allclose(analytic, numeric, atol=1e-7 * np.abs(numeric).max())
    # flux form: every column sums to zero for each species (mass of every species conserved)
    per_species = analytic.reshape(model.n_planes, model.n_species, -1).sum(axis=0)
    np.testing.assert_allclose(per_species, 0.0, atol=1e-14 * np.abs(analytic).max())


def test_pack_unpack_round_trip(rng):
    model = Model.bidisperse(5, 0.5)
    system = _MasterSystem(model, model.x)
    rho = _random_bidisperse(rng, 5, 2.0)
    y = system.pack(rho)
    assert y[2 * 3 + 1] == rho[1, 3]  # plane-major: y[k * S + i] = rho^i_k
    np.testing.assert_array_equal(system.unpack(y), rho)


# --------------------------------------------------------------------------- compiled twins
@pytest.mark.parametrize("kind", ["mono", "naive", "bi", "bi_x_big"])
def test_compiled_rate_of_change_matches_numpy_model(kind, rng):
    if kind == "mono":
        model, rho = Model.monodisperse(13, 0.3, 1.2, 0.6), rng.uniform(0, 0.98, (1, 13))
    elif kind == "naive":
        model, rho = Model.monodisperse(13, 0.3, 0.0, 2.0), rng.uniform(0, 0.98, (1, 13))
    elif kind == "bi":
        model, rho = Model.bidisperse(13, 0.8, 2.0), _random_bidisperse(rng, 13, 2.0)
    else:
        model, rho = Model.bidisperse(13, 0.8, 2.5, 0.1), _random_bidisperse(rng, 13, 2.5)
    sizes, log_d0, alpha, power = _kernel_parameters(model)
    xs = model.x
    y = np.ascontiguousarray(rho.T)
    mob, dmob, out = np.empty_like(y), np.empty_like(y), np.empty_like(y)
    master_rodas.rate_of_change(
        y, sizes, xs / (1 + xs), 1 / (1 + xs), log_d0, alpha, power, mob, dmob, out
    )
    np.testing.assert_allclose(out.T, model.rate_of_change(rho), rtol=1e-12, atol=1e-16)
    u = model.volume_fraction(rho)
    for i, species in enumerate(model.species):
        np.testing.assert_allclose(mob[:, i], species.mobility(u), rtol=1e-13)
        np.testing.assert_allclose(dmob[:, i], species.mobility.derivative(u), rtol=1e-12)


@pytest.mark.parametrize("kind", ["mono", "bi"])
def test_compiled_block_thomas_solves_shift_minus_jacobian(kind, rng):
    """factorise + solve give (shift I - J)^{-1} r with J the analytic sparse Jacobian."""
    if kind == "mono":
        model, rho = Model.monodisperse(10, 0.5, 1.0), rng.uniform(0.05, 0.95, (1, 10))
    else:
        model, rho = Model.bidisperse(10, 0.5, 2.0, 0.3), _random_bidisperse(rng, 10, 2.0)
    n_k, n_s = model.n_planes, model.n_species
    sizes, log_d0, alpha, power = _kernel_parameters(model)
    xs = model.x
    p_up, p_down = xs / (1 + xs), 1 / (1 + xs)
    y = np.ascontiguousarray(rho.T)
    mob, dmob, f0 = np.empty_like(y), np.empty_like(y), np.empty_like(y)
    master_rodas.rate_of_change(y, sizes, p_up, p_down, log_d0, alpha, power, mob, dmob, f0)
    blocks = [np.zeros((n_k, n_s, n_s)) for _ in range(4)]
    shift = 3.7
    master_rodas.factorise(y, sizes, p_up, p_down, mob, dmob, shift, *blocks)
    rhs = rng.normal(size=(n_k, n_s))
    solution = rhs.copy()
    master_rodas.solve(blocks[1], blocks[2], blocks[3], solution)
    system = _MasterSystem(model, xs)
    w = shift * np.eye(n_k * n_s) - system.jacobian(0.0, system.pack(rho)).toarray()
    expected = np.linalg.solve(w, rhs.ravel()).reshape(n_k, n_s)
    np.testing.assert_allclose(solution, expected, rtol=1e-10, atol=1e-12)


# --------------------------------------------------------------------------- protocols
def test_protocol_taps_layout():
    p = Protocol.taps(0.4, 2.0, 10.0, 3)
    np.testing.assert_allclose(p.switch_times, [2, 12, 14, 24, 26, 36])
    np.testing.assert_allclose(p.x_values, [0.4, 0, 0.4, 0, 0.4, 0, 0])
    np.testing.assert_allclose(p.rest_ends(), [12, 24, 36])  # one per tap, the last included
    assert p.x_at(0.0) == 0.4 and p.x_at(1.999) == 0.4
    assert p.x_at(2.0) == 0.0  # right-continuous
    assert p.x_at(1e9) == 0.0
    segments = list(p.segments(13.0))
    assert segments == [(0.0, 2.0, 0.4), (2.0, 12.0, 0.0), (12.0, 13.0, 0.4)]
    # a horizon exactly at a switch ends with the segment that closes there
    assert [s[:2] for s in p.segments(12.0)] == [(0.0, 2.0), (2.0, 12.0)]


def test_protocol_ramp_layout():
    p = Protocol.ramp([0.1, 0.2, 0.3], dwell=5.0, cycles=2)
    np.testing.assert_allclose(p.x_values, [0.1, 0.2, 0.3, 0.2, 0.1, 0.2, 0.3, 0.2, 0.1])
    np.testing.assert_allclose(p.switch_times, 5.0 * np.arange(1, 9))
    assert p.n_segments == 9


def test_protocol_constant_and_steps():
    p = Protocol.constant(0.3)
    assert p.n_segments == 1 and list(p.segments(7.0)) == [(0.0, 7.0, 0.3)]
    two = Protocol.constant([0.3, 0.6])
    assert two.x_values.shape == (1, 2)
    s = Protocol.steps([1.0, 3.0], [[0.2, 0.1], [0.0, 0.0], [0.5, 0.4]])
    np.testing.assert_allclose(s.x_at(2.0), [0.0, 0.0])
    np.testing.assert_allclose(s.rest_ends(), [3.0])
    assert s.describe() == {
        "switch_times": [1.0, 3.0],
        "x_values": [[0.2, 0.1], [0.0, 0.0], [0.5, 0.4]],
    }


@pytest.mark.parametrize(
    ("build", "match"),
    [
        (lambda: Protocol.steps([1.0], [0.5]), r"^x_values must have one row"),
        (lambda: Protocol.steps([1.0], [0.5, 0.2, 0.1]), r"^x_values must have one row"),
        (lambda: Protocol.steps([1.0], [0.5, 1.2]), r"^x_values must be in"),
        (lambda: Protocol.steps([1.0], [0.5, -0.2]), r"^x_values must be in"),
        (lambda: Protocol.steps([1.0], [0.5, np.nan]), r"^x_values must be in"),
        (lambda: Protocol.constant(1.5), r"^x_values must be in"),
        (lambda: Protocol.steps([0.0], [0.5, 0.2]), r"^switch_times must"),
        (lambda: Protocol.steps([-1.0], [0.5, 0.2]), r"^switch_times must"),
        (lambda: Protocol.steps([2.0, 1.0], [0.5, 0.2, 0.1]), r"^switch_times must"),
        (lambda: Protocol.steps([1.0, 1.0], [0.5, 0.2, 0.1]), r"^switch_times must"),
        (lambda: Protocol.steps([np.inf], [0.5, 0.2]), r"^switch_times must"),
        (lambda: Protocol.taps(1.5, 1.0, 1.0, 2), r"^x0 must"),
        (lambda: Protocol.taps(np.nan, 1.0, 1.0, 2), r"^x0 must"),
        (lambda: Protocol.taps(0.5, 0.0, 1.0, 2), r"^tau0 must"),
        (lambda: Protocol.taps(0.5, -1.0, 1.0, 2), r"^tau0 must"),
        (lambda: Protocol.taps(0.5, 1.0, 0.0, 2), r"^rest must"),
        (lambda: Protocol.taps(0.5, 1.0, np.inf, 2), r"^rest must"),
        (lambda: Protocol.taps(0.5, 1.0, 1.0, 0), r"^n_taps must"),
        (lambda: Protocol.taps(0.5, 1.0, 1.0, 2.0), r"^n_taps must"),
        (lambda: Protocol.ramp([0.5], 1.0), r"^levels must"),
        (lambda: Protocol.ramp([[0.1, 0.2]], 1.0), r"^levels must"),
        (lambda: Protocol.ramp([0.1, 0.2], 0.0), r"^dwell must"),
        (lambda: Protocol.ramp([0.1, 0.2], np.nan), r"^dwell must"),
        (lambda: Protocol.ramp([0.1, 0.2], 1.0, cycles=0), r"^cycles must"),
    ],
)
def test_protocol_constructors_refuse_bad_input(build, match):
    with pytest.raises(ValueError, match=match):
        build()


def test_ramp_levels_out_of_range_names_levels():
    with pytest.raises(ValueError, match=r"^levels"):
        Protocol.ramp([0.1, 1.5], 1.0)


def test_model_is_frozen():
    model = Model.monodisperse(5, 0.5)
    with pytest.raises(AttributeError):
        model.n_planes = 6
    assert isinstance(
        kinetic.Model.monodisperse(5, 0.5).species[0].mobility, kinetic.activity_mobility.Function
    )


# --------------------------------------------------------------------------- user functions
def test_user_function_log_survives_float64_underflow():
    from kinetic.activity_mobility import UserFunction

    square = UserFunction(lambda r: r**2)
    u = np.array([0.0, 1e-200, 1e-170, 1e-150, 0.3])
    expected = 2.0 * np.log(u[1:])
    with np.errstate(divide="ignore"):
        out = square.log(u)
    assert out[0] == -np.inf
    np.testing.assert_allclose(out[1:], expected, rtol=1e-14)
    assert np.all(square(u[1:3]) == 0.0)  # the float64 values did underflow


def test_user_function_log_fn_is_used_and_float64_only_functions_are_kept():
    import math

    from kinetic.activity_mobility import UserFunction

    exact = UserFunction(lambda r: np.exp(-1.0 / r), log_fn=lambda r: -1.0 / r)
    np.testing.assert_allclose(exact.log(np.array([1e-3, 0.5])), [-1000.0, -2.0], rtol=1e-15)

    def scalar_only(r):  # math.exp refuses arrays: cannot be retried in longdouble
        if np.asarray(r).dtype == np.longdouble:
            raise TypeError("float64 only")
        return np.exp(-1.0 / np.asarray(r))

    plain = UserFunction(scalar_only)
    out = plain.log(np.array([1e-3, 0.5]))
    assert out[0] == -np.inf and out[1] == pytest.approx(-2.0, rel=1e-15)
    assert math.isfinite(out[1])


def test_user_function_derivative_is_accurate_near_both_ends():
    """The finite-difference step is relative to the distance from the nearer end of [0, 1]."""
    from kinetic.activity_mobility import UserFunction

    root = UserFunction(lambda r: np.sqrt(r))
    u = np.array([1e-11, 1e-9, 1e-6, 0.3])
    np.testing.assert_allclose(root.derivative(u), 0.5 / np.sqrt(u), rtol=1e-8)
    hole = UserFunction(lambda r: np.sqrt(1.0 - r))
    near_one = 1.0 - u
    distance = 1.0 - near_one  # exact (Sterbenz): the distance actually represented
    np.testing.assert_allclose(hole.derivative(near_one), -0.5 / np.sqrt(distance), rtol=1e-6)
    exact = UserFunction(lambda r: r**3, derivative_fn=lambda r: 3 * r**2)
    np.testing.assert_array_equal(exact.derivative(u), 3 * u**2)


def test_general_model_uses_exact_logs_when_given():
    """f = exp(-1/r) is below even longdouble's range at r = 1e-5 (log f = -1e5): only the
    exact log_f gets it right there."""

    def f(r):
        return np.where(r > 0, np.exp(-1.0 / np.maximum(r, 1e-300)), 0.0)

    def g(r):
        return 1.0 - r

    u = np.array([1e-5, 0.5])
    exact = Model.general(3, 0.5, f, g, log_f=lambda r: -1.0 / r, log_g=lambda r: np.log1p(-r))
    np.testing.assert_allclose(exact.species[0].activity.log(u), -1.0 / u, rtol=1e-15)
    np.testing.assert_allclose(exact.species[0].mobility.log(u), np.log1p(-u), rtol=1e-15)
    plain = Model.general(3, 0.5, f, g)
    assert plain.species[0].activity.log(u)[0] == -np.inf


def test_with_x_keeps_the_described_parameters_in_step():
    """``with_x`` used to keep the constructors' parameters, so ``describe()`` reported the
    old ``x_big`` of a bidisperse model (and the metadata of every run of it)."""
    model = Model.bidisperse(10, 0.3, 2.0, x_big=0.1).with_x([0.5, 0.2])
    described = model.describe()
    assert described["x"] == [0.5, 0.2]
    assert described["x_big"] == 0.2
    assert model.parameters["x"] == 0.5
    assert Model.monodisperse(10, 0.3).with_x(0.7).parameters["x"] == 0.7
    general = Model.general(10, 0.3, lambda r: r, lambda r: 1 - r).with_x(0.6)
    assert general.parameters["x"] == 0.6


# ------------------------------------------------------------- derivatives of user functions
_ENDS = np.array([0.0, 1e-9, 0.5, 1.0 - 1e-9, 1.0])
_POLYNOMIALS = {  # f, f', f'' written out by hand; degrees 1 to 4
    "1 - u": (lambda u: 1 - u, lambda u: -1 + 0 * u, lambda u: 0 * u),
    "(1 - u)^2": (lambda u: (1 - u) ** 2, lambda u: -2 * (1 - u), lambda u: 2 + 0 * u),
    "u(1 - u)^2": (
        lambda u: u**3 - 2 * u**2 + u,
        lambda u: (3 * u - 1) * (u - 1),
        lambda u: 6 * u - 4,
    ),
    "1 + u^2/3": (lambda u: 1 + u**2 / 3, lambda u: 2 * u / 3, lambda u: 2 / 3 + 0 * u),
    "u^4 - u": (lambda u: u**4 - u, lambda u: 4 * u**3 - 1, lambda u: 12 * u**2),
}


def test_user_function_derivative_of_the_issue_is_exact_at_the_ends():
    """The issue's numbers: the old step underflowed at 0 (slope 0) and the clipped centred
    difference at 1 still divided by 2h (slope -1/2); (1 - u)^2 had f''(0) = -1.6e10."""
    from kinetic.activity_mobility import UserFunction

    slope = UserFunction(lambda u: 1 - u).derivative([0, 1e-9, 0.5, 1])
    np.testing.assert_allclose(slope, [-1.0, -1.0, -1.0, -1.0], rtol=1e-12)
    # a state that strayed outside [0, 1] sees the clipped function: flat
    np.testing.assert_array_equal(UserFunction(lambda u: 1 - u).derivative([-1e-9, 1.01]), 0.0)
    curvature = UserFunction(lambda u: (1 - u) ** 2).second_derivative(_ENDS)
    np.testing.assert_allclose(curvature, 2.0, rtol=1e-9)


@pytest.mark.parametrize("name", list(_POLYNOMIALS))
def test_user_function_derivatives_of_polynomials_near_and_at_the_ends(name):
    """First and second derivatives to 1e-8 of the function's scale at 0, 1e-9, 1/2, 1 - 1e-9
    and 1, from the function alone and (second) from its exact derivative."""
    from kinetic.activity_mobility import UserFunction

    f, df, ddf = _POLYNOMIALS[name]
    plain, exact = UserFunction(f), UserFunction(f, derivative_fn=df)
    np.testing.assert_allclose(plain.derivative(_ENDS), df(_ENDS), rtol=0, atol=1e-8)
    np.testing.assert_allclose(plain.second_derivative(_ENDS), ddf(_ENDS), rtol=0, atol=1e-8)
    np.testing.assert_allclose(exact.second_derivative(_ENDS), ddf(_ENDS), rtol=0, atol=1e-10)


def test_second_derivatives_of_the_built_in_functions():
    """Identity'' = 0; the frustrated mobility's closed form against differences of its own
    closed-form first derivative (the ladder of kinetic.activity_mobility), 1e-9 of its scale."""
    from kinetic.activity_mobility import FrustratedMobility, Identity, UserFunction

    np.testing.assert_array_equal(Identity().second_derivative(_ENDS), 0.0)
    # at u = 1: every derivative of exp(-alpha/(1-u)) vanishes; without it, d0 (1-u)^p's
    simple = [FrustratedMobility(2.0, 0.0, p) for p in (1.0, 2.0, 3.0)]
    assert [g.derivative(1.0) for g in simple] == [-2.0, 0.0, 0.0]
    assert [g.second_derivative(1.0) for g in simple] == [0.0, 4.0, 0.0]
    assert FrustratedMobility(2.0, 1.0, 1.0).derivative(1.0) == 0.0
    u = np.r_[0.0, 1e-9, np.linspace(0.01, 0.99, 50), 1 - 1e-6, 1.0]
    for mobility in (FrustratedMobility(1.0, 1.0, 1.0), FrustratedMobility(2.0, 0.5, 3.0)):
        differenced = UserFunction(mobility, derivative_fn=mobility.derivative)
        expected = differenced.second_derivative(u)
        scale = np.max(np.abs(expected))
        np.testing.assert_allclose(mobility.second_derivative(u), expected, atol=1e-9 * scale)
