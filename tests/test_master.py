"""The master-equation solver: conservation, accuracy, protocols, compaction, warnings, errors.

Oracles: the closed-form and Ei solutions of one- and two-plane compaction (docs/physics.md
"Compaction"), a piecewise scipy integration of a right-hand side written out here from
docs/physics.md, tight-tolerance reference runs of a different integrator, and the fixed-step
convergence order of the compiled RODAS4 kernel.
"""

import itertools
import time

import numpy as np
import pytest
from helpers import general_model, loose
from scipy.integrate import solve_ivp
from scipy.optimize import brentq
from scipy.special import expi

import kinetic
from kinetic import ColumnTooShortWarning, Model, Protocol, solve_master
from kinetic._kernels import master_rodas

LOG_TIMES = np.logspace(-3, 14, 35)


# --------------------------------------------------------------------------- helpers
def _loose_bidisperse(n_planes, filled, small=0.3, big=0.15):
    rho = np.zeros((2, n_planes))
    rho[0, :filled] = small
    rho[1, :filled] = big
    return rho


def _hand_rhs_mono(rho, x, alpha, d0):
    """d rho/dt of Eq. (n-plan) in flux form, written from docs/physics.md (not from kinetic)."""
    p_up, p_down = x / (1 + x), 1 / (1 + x)
    hole = np.clip(1 - rho, 0.0, 1.0)
    with np.errstate(divide="ignore", under="ignore"):
        g = np.where(hole > 0, hole * d0 * np.exp(-alpha / np.where(hole > 0, hole, 1)), 0.0)
    j = p_up * rho[:-1] * g[1:] - p_down * rho[1:] * g[:-1]
    return np.concatenate([[0.0], j]) - np.concatenate([j, [0.0]])


def _hand_currents_bi(small, big, x_s, x_b, alpha):
    u = small + alpha * big
    with np.errstate(divide="ignore", under="ignore"):
        d_s = (1 - u) * np.exp(-1 / (1 - u))
        d_b = (1 - u) ** alpha * np.exp(-alpha / (1 - u))
    out = []
    for rho, d, x in ((small, d_s, x_s), (big, d_b, x_b)):
        p_up, p_down = x / (1 + x), 1 / (1 + x)
        out.append((p_up * rho[:-1] * d[1:], p_down * rho[1:] * d[:-1]))
    return out


def _piecewise_reference(rhs, y0, switches, xs, obs, rtol=1e-12, atol=1e-15):
    """Integrate segment by segment with scipy Radau in *local* time; values at ``obs``."""
    edges = [0.0, *switches, float(obs[-1])]
    out = np.full((obs.size, y0.size), np.nan)
    y = np.array(y0, dtype=float)
    if obs[0] == 0.0:
        out[0] = y
    for j, (a, b) in enumerate(itertools.pairwise(edges)):
        if b <= a:
            continue
        inside = (obs > a) & (obs < b)
        local = np.append(obs[inside] - a, b - a)
        sol = solve_ivp(
            lambda t, v, x=xs[j]: rhs(v, x),
            (0.0, b - a),
            y,
            method="Radau",
            t_eval=local,
            rtol=rtol,
            atol=atol,
        )
        assert sol.success, sol.message
        out[inside] = sol.y[:, :-1].T
        y = sol.y[:, -1]
        out[obs == b] = y
    return out


def _kernel_args(model, x):
    mobs = [s.mobility for s in model.species]
    xs = np.broadcast_to(np.asarray(x, float), (model.n_species,))
    return (
        model.sizes.astype(float),
        xs / (1 + xs),
        1 / (1 + xs),
        np.log([m.d0 for m in mobs]),
        np.array([m.alpha for m in mobs], float),
        np.array([m.power for m in mobs], float),
    )


def _kernel_run(model, x, rho, t0, t1, obs, rtol, atol, h0, max_steps):
    """Call the compiled integrator directly; returns (code, n_done, state, counters)."""
    y = np.ascontiguousarray(np.asarray(rho, float).T.copy())
    obs = np.asarray(obs, float)
    buffer = np.empty((obs.size, *y.shape))
    counters = np.zeros(3, dtype=np.int64)
    sizes, p_up, p_down, log_d0, alpha, power = _kernel_args(model, x)
    code, n_done, _ = master_rodas.integrate(
        y, t0, t1, obs, buffer, 0, sizes, p_up, p_down, log_d0, alpha, power,
        rtol, atol, h0, max_steps, counters,
    )  # fmt: skip
    return code, n_done, y.T, counters


# --------------------------------------------------------------------------- conservation
def _conservation_cases():
    taps = Protocol.taps(0.5, 10.0, 1000.0, 4)
    ramp = Protocol.ramp([0.1, 0.3, 0.6, 0.8], dwell=100.0, cycles=2)
    return {
        "constant": (None, LOG_TIMES),
        "taps": (taps, np.unique(np.concatenate([np.logspace(-3, 4.2, 25), taps.rest_ends()]))),
        "ramp": (ramp, np.unique(np.concatenate([np.logspace(-3, 3.3, 25), ramp.switch_times]))),
    }


@pytest.mark.parametrize("protocol_name", ["constant", "taps", "ramp"])
@pytest.mark.parametrize(
    ("kind", "method"),
    [
        ("mono", "rodas4"),
        ("mono", "BDF"),
        ("bi", "rodas4"),
        ("bi_x_big", "rodas4"),
        ("bi", "Radau"),
        ("general", "BDF"),
        ("general", "LSODA"),
    ],
)
def test_mass_is_conserved_and_densities_stay_physical(kind, method, protocol_name):
    protocol, times = _conservation_cases()[protocol_name]
    if kind == "mono":
        model, rho0 = Model.monodisperse(60, 0.5, 1.0), loose(60, 14, 0.6)
    elif kind == "bi":
        model, rho0 = Model.bidisperse(60, 0.5, 2.0), _loose_bidisperse(60, 14)
    elif kind == "bi_x_big":
        model, rho0 = Model.bidisperse(60, 0.5, 2.0, x_big=0.2), _loose_bidisperse(60, 14)
    else:
        model, rho0 = general_model(60), loose(60, 14, 0.6)
    if kind == "general" and protocol_name != "constant":
        times = times[times <= 3e3]
    traj = solve_master(model, rho0, times, protocol=protocol, method=method)
    assert traj.success, traj.status
    assert traj.density.shape == (times.size, model.n_species, model.n_planes)
    mass0 = rho0.reshape(model.n_species, -1).sum(axis=-1)
    relative = np.abs(traj.density.sum(axis=-1) / mass0 - 1.0)
    assert relative.max() <= 1e-10
    assert traj.stats["mass_error"] <= 1e-10
    assert np.all(traj.density >= 0.0)
    assert np.all(model.volume_fraction(traj.density) <= 1.0 + 1e-12)
    # something happened: the profile moved
    assert np.abs(traj.density[-1] - traj.density[0]).max() > 1e-3


def test_solution_relaxes_towards_gravity():
    """Energy E = sum k rho_k falls from an inverted start (mono and both bidisperse species)."""
    model = Model.bidisperse(30, 0.3, 2.0)
    rho0 = np.zeros((2, 30))
    rho0[0, 5:11] = 0.3
    rho0[1, 5:11] = 0.2
    traj = solve_master(model, rho0, np.logspace(-2, 8, 20))
    height = kinetic.centre_of_mass(model, traj.density)
    assert np.all(height[-1] < height[0])


# --------------------------------------------------------------------------- accuracy
@pytest.mark.parametrize("kind", ["mono", "naive", "bi"])
def test_methods_agree(kind):
    if kind == "mono":
        model, rho0 = Model.monodisperse(40, 0.5, 1.0), loose(40, 16)
    elif kind == "naive":
        model, rho0 = Model.monodisperse(40, 0.3, 0.0, 2.0), loose(40, 24)
    else:
        model, rho0 = Model.bidisperse(30, 0.5, 2.0, x_big=0.4), _loose_bidisperse(30, 8)
    results = {
        method: solve_master(model, rho0, LOG_TIMES, method=method)
        for method in ("rodas4", "BDF", "Radau", "LSODA")
    }
    assert all(r.success for r in results.values())
    base = results["rodas4"].density
    for method, result in results.items():
        assert result.metadata["method"] == method
        np.testing.assert_allclose(result.density, base, atol=1e-7, err_msg=method)


@pytest.mark.parametrize("kind", ["mono", "strong", "bi"])
@pytest.mark.parametrize("method", ["rodas4", "BDF"])
def test_default_tolerance_is_accurate_from_1e_minus_3_to_1e14(kind, method):
    """Default rtol/atol against a tight-tolerance run of a *different* integrator."""
    if kind == "mono":
        model, rho0 = Model.monodisperse(40, 0.5, 1.0), loose(40, 16)
    elif kind == "strong":
        model, rho0 = Model.monodisperse(30, 0.2, 3.0, 0.5), loose(30, 18, 0.7)
    else:
        model, rho0 = Model.bidisperse(30, 0.5, 2.0), _loose_bidisperse(30, 8)
    reference_method = "Radau" if method == "rodas4" else "rodas4"
    reference = solve_master(
        model, rho0, LOG_TIMES, method=reference_method, rtol=1e-12, atol=1e-15
    )
    result = solve_master(model, rho0, LOG_TIMES, method=method)
    assert reference.success and result.success
    error = np.abs(result.density - reference.density).max(axis=(1, 2))
    assert error.max() <= 1e-7, (LOG_TIMES[np.argmax(error)], error.max())


@pytest.mark.slow  # long: runs in CI with -m slow
def test_error_shrinks_with_tolerance():
    model, rho0 = Model.monodisperse(40, 0.5, 1.0), loose(40, 16)
    times = np.logspace(-2, 6, 12)
    ref = solve_master(model, rho0, times, method="Radau", rtol=1e-13, atol=1e-16).density
    errors = []
    for rtol in (1e-4, 1e-6, 1e-8, 1e-10):
        run = solve_master(model, rho0, times, method="rodas4", rtol=rtol, atol=rtol * 1e-4)
        errors.append(np.abs(run.density - ref).max())
    assert all(b < a for a, b in itertools.pairwise(errors)), errors
    assert errors[-1] < 1e-9


def test_rodas_kernel_has_order_four():
    """Fixed steps (outputs on a uniform grid, loose tolerance): a log-log slope of ~4."""
    model = Model.monodisperse(6, 0.5, 1.0)
    rho0 = np.array([0.9, 0.7, 0.5, 0.3, 0.1, 0.0])
    t_end = 4.0
    ref = solve_master(
        model, rho0, [t_end], method="Radau", rtol=1e-13, atol=1e-16, top_tolerance=1.0
    )
    steps = np.array([4, 8, 16, 32])
    errors = []
    for n in steps:
        grid = t_end * np.arange(1, n + 1) / n
        code, done, y, counters = _kernel_run(
            model, 0.5, rho0[None, :], 0.0, t_end, grid, 1.0, 1e10, t_end / n, 10_000
        )
        assert code == master_rodas.OK and done == n
        assert counters[0] == n and counters[1] == 0  # exactly the grid, no rejections
        errors.append(np.abs(y[0] - ref.final[0]).max())
    slope = np.polyfit(np.log(steps), np.log(errors), 1)[0]
    assert -4.4 < slope < -3.7, (slope, errors)


# --------------------------------------------------------------------------- compaction
ALPHA, D0 = 1.5, 2.0


def test_single_plane_compaction_obeys_the_ei_law():
    """docs/physics.md: d rho/dt = D0 (1-rho) exp(-alpha/(1-rho)) <=> Ei(w(t)) = Ei(w(0)) + D0 t.

    Realised exactly by a 2-plane general model at x = 0 whose activity saturates,
    f(r) = min(1, r/0.25): plane 1 holds >= 0.5 throughout, so f(rho_1) = 1 and plane 0 obeys
    d rho_0/dt = f(rho_1) g(rho_0) = g(rho_0), the single-plane equation.
    """
    eps = 0.25

    def g(r):
        hole = 1 - r
        with np.errstate(divide="ignore"):
            return D0 * hole * np.exp(-ALPHA / hole)

    def dg(r):
        hole = 1 - r
        with np.errstate(divide="ignore", invalid="ignore"):
            out = -D0 * np.exp(-ALPHA / hole) * (1 + ALPHA / hole)
        return np.where(hole > 0, out, 0.0)

    model = Model.general(
        2,
        0.0,
        lambda r: np.minimum(1.0, r / eps),
        g,
        df=lambda r: np.where(r < eps, 1 / eps, 0.0),
        dg=dg,
    )
    rho0 = np.array([0.5, 1.0])
    w0 = ALPHA / (1 - rho0[0])

    def w_exact(t):
        target = expi(w0) + D0 * t
        return brentq(lambda w: expi(w) - target, w0, 400.0, xtol=1e-14, rtol=1e-15)

    w = np.array([w_exact(t) for t in LOG_TIMES])
    for method, tol in (("BDF", 2e-6), ("Radau", 2e-7), ("LSODA", 1e-6)):
        traj = solve_master(model, rho0, LOG_TIMES, method=method, top_tolerance=1.0)
        assert traj.success
        hole = 1 - traj.density[:, 0, 0]
        # compare the free volume 1 - rho = alpha / w relatively: it spans 0.5 .. 0.04
        np.testing.assert_allclose(hole, ALPHA / w, rtol=tol, err_msg=method)
        assert np.all(traj.density[:, 0, 1] >= 0.5)  # f(rho_1) = 1 held throughout


def test_two_plane_compaction_closed_form():
    """Built-in model, K = 2, x = 0, M = 1: d rho_0/dt = (1-rho_0)^2 D0 e^{-alpha/(1-rho_0)};
    with w = alpha/(1-rho_0) this is dw/dt = alpha D0 e^{-w}, so e^w = e^{w0} + alpha D0 t."""
    model = Model.monodisperse(2, 0.0, ALPHA, D0)
    rho0 = np.array([0.3, 0.7])
    w = np.log(np.exp(ALPHA / (1 - rho0[0])) + ALPHA * D0 * LOG_TIMES)
    for method, tol in (("rodas4", 1e-9), ("Radau", 1e-8), ("BDF", 2e-7)):
        traj = solve_master(model, rho0, LOG_TIMES, method=method, top_tolerance=1.0)
        np.testing.assert_allclose(1 - traj.density[:, 0, 0], ALPHA / w, rtol=tol, err_msg=method)
        np.testing.assert_allclose(traj.density.sum(axis=-1), 1.0, rtol=1e-12)


def test_two_plane_compaction_ei_relation_any_mass():
    """K = 2, x = 0, mass M > 1: rho_1 = M - rho_0 and the same substitution gives
    D0 t = int_{w0}^{w} e^s / ((M-1) s + alpha) ds, i.e. with c = alpha/(M-1)
    Ei(w + c) = Ei(w0 + c) + (M-1) e^{c} D0 t (exact)."""
    model = Model.monodisperse(2, 0.0, ALPHA, D0)
    rho0 = np.array([0.4, 0.9])
    m1 = rho0.sum() - 1.0
    c = ALPHA / m1
    w0 = ALPHA / (1 - rho0[0])

    def w_exact(t):
        target = expi(w0 + c) + m1 * np.exp(c) * D0 * t
        return brentq(lambda w: expi(w + c) - target, w0, 400.0, xtol=1e-14, rtol=1e-15)

    w = np.array([w_exact(t) for t in LOG_TIMES])
    traj = solve_master(model, rho0, LOG_TIMES, method="rodas4", top_tolerance=1.0)
    np.testing.assert_allclose(1 - traj.density[:, 0, 0], ALPHA / w, rtol=1e-9)
    # inverse-logarithmic compaction: 1 - rho ~ alpha / ln t at late times
    late = LOG_TIMES > 1e8
    ratio = (1 - traj.density[late, 0, 0]) * np.log(LOG_TIMES[late]) / ALPHA
    assert np.all((ratio > 0.8) & (ratio < 1.0))


@pytest.mark.slow  # long: runs in CI with -m slow
# --------------------------------------------------------------------------- protocols
def test_step_protocol_matches_piecewise_hand_integration():
    """x = 0.5, then x = 0 (rest), then 0.8, then 0.3; observations on and next to switches."""
    x_model, alpha, d0 = 0.9, 1.2, 0.7  # the model's own x must be ignored under a protocol
    model = Model.monodisperse(30, x_model, alpha, d0)
    rho0 = loose(30, 12, 0.55)
    switches = [10.0, 200.0, 230.0]
    xs = [0.5, 0.0, 0.8, 0.3]
    protocol = Protocol.steps(switches, xs)
    obs = np.array([0.0, 1.0, 9.999, 10.0, 10.001, 50.0, 199.0, 200.0, 200.5, 230.0, 231.0, 1e4])
    ref = _piecewise_reference(
        lambda v, x: _hand_rhs_mono(v, x, alpha, d0), rho0, switches, xs, obs
    )
    for method in ("rodas4", "BDF", "Radau"):
        traj = solve_master(model, rho0, obs, protocol=protocol, method=method)
        assert traj.success, (method, traj.status)
        np.testing.assert_array_equal(traj.density[0, 0], rho0)
        np.testing.assert_allclose(traj.density[:, 0], ref, atol=2e-8, err_msg=method)
    # the rest really was a rest: between 10 and 200 the energy only falls
    rest = solve_master(model, rho0, np.linspace(10, 200, 40), protocol=protocol)
    energies = kinetic.energy(model, rest.density)
    assert np.all(np.diff(energies) < 0)


def test_protocol_segment_without_observations_and_zero_length_horizon():
    model = Model.monodisperse(20, 0.5, 1.0)
    rho0 = loose(20, 8)
    protocol = Protocol.steps([1.0, 2.0, 3.0], [0.5, 0.0, 0.9, 0.2])
    both = solve_master(model, rho0, [0.5, 5.0], protocol=protocol)
    ref = _piecewise_reference(
        lambda v, x: _hand_rhs_mono(v, x, 1.0, 1.0),
        rho0,
        [1.0, 2.0, 3.0],
        [0.5, 0.0, 0.9, 0.2],
        np.array([0.5, 5.0]),
    )
    np.testing.assert_allclose(both.density[:, 0], ref, atol=1e-8)
    only_zero = solve_master(model, rho0, [0.0], protocol=protocol)
    np.testing.assert_array_equal(only_zero.density[0, 0], rho0)


@pytest.mark.slow  # long: runs in CI with -m slow
def test_taps_protocol_matches_piecewise_hand_integration():
    model = Model.monodisperse(30, 0.5, 1.0)
    rho0 = loose(30, 12)
    protocol = Protocol.taps(0.6, 5.0, 500.0, 4)
    obs = protocol.rest_ends()
    ref = _piecewise_reference(
        lambda v, x: _hand_rhs_mono(v, x, 1.0, 1.0),
        rho0,
        list(protocol.switch_times),
        list(protocol.x_values),
        obs,
    )
    traj = solve_master(model, rho0, obs, protocol=protocol)
    np.testing.assert_allclose(traj.density[:, 0], ref, atol=2e-8)
    # each tap-and-rest compacts the bottom further (rho_0 at the end of every rest rises)
    assert np.all(np.diff(traj.density[:, 0, 0]) > 0)


@pytest.mark.slow  # long: runs in CI with -m slow
def test_bidisperse_protocol_with_two_columns():
    """A 2-column protocol drives the two species separately; x = 0 for both is a rest."""
    model = Model.bidisperse(25, 0.5, 2.0)
    rho0 = _loose_bidisperse(25, 8)
    switches, xs = [20.0], [[0.6, 0.3], [0.0, 0.0]]
    protocol = Protocol.steps(switches, xs)
    obs = np.array([5.0, 20.0, 100.0])

    def rhs(v, x):
        rho = v.reshape(25, 2).T
        up, down = [], []
        for a, b in _hand_currents_bi(rho[0], rho[1], x[0], x[1], 2.0):
            up.append(a)
            down.append(b)
        j = np.array(up) - np.array(down)
        out = np.zeros((2, 25))
        out[:, :-1] -= j
        out[:, 1:] += j
        return out.T.ravel()

    ref = _piecewise_reference(rhs, rho0.T.ravel(), switches, xs, obs)
    traj = solve_master(model, rho0, obs, protocol=protocol)
    got = np.transpose(traj.density, (0, 2, 1)).reshape(obs.size, -1)
    np.testing.assert_allclose(got, ref, atol=2e-8)


def test_zero_gravity_ratio_model_only_falls():
    """x = 0 from the start: no upward move, so the centre of mass never rises."""
    model = Model.monodisperse(20, 0.0, 1.0)
    rho0 = np.zeros(20)
    rho0[4:9] = 0.5
    traj = solve_master(model, rho0, np.logspace(-3, 10, 30))
    assert traj.success
    assert np.all(np.diff(kinetic.energy(model, traj.density)) <= 1e-12)
    assert np.all(traj.density[:, 0, 9:] == 0.0)  # nothing ever reaches above the start


# --------------------------------------------------------------------------- bugs
def _compacted_state():
    """A column relaxed at x = 0 for 1e11: the state a late tap starts from."""
    model = Model.monodisperse(30, 0.5, 1.0)
    rest = Protocol.steps([1.0], [0.5, 0.0])
    return model, solve_master(model, loose(30, 12), [1e11], protocol=rest).final


def test_late_switch_equals_a_fresh_start_from_the_switch_state():
    # solve_master integrates each segment in time since its start: a tap at t = 1e11 is
    # integrated exactly like a tap at t = 0 from the same state.
    model, state = _compacted_state()
    late = solve_master(
        model,
        state,
        [1e11, 1e11 + 1.0],
        protocol=Protocol.steps([1e11], [0.0, 0.5]),
        rtol=1e-8,
        atol=1e-12,
    )
    fresh = solve_master(model, late.density[0], [0.0, 1.0], rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(late.final, fresh.final, atol=1e-9)


def test_bdf_survives_late_protocol_switches():
    model = Model.monodisperse(30, 0.5, 1.0)
    protocol = Protocol.taps(0.5, 1.0, 1e8, 3)
    obs = protocol.rest_ends()
    ref = solve_master(model, loose(30, 12), obs, protocol=protocol, method="rodas4")
    traj = solve_master(model, loose(30, 12), obs, protocol=protocol, method="BDF")
    assert traj.success, traj.status
    np.testing.assert_allclose(traj.density, ref.density, atol=1e-7)


@pytest.mark.parametrize("method", ["Radau", "LSODA"])
@pytest.mark.parametrize("rest", [1e8, 1e10])
def test_scipy_methods_survive_late_protocol_switches(method, rest):
    model = Model.monodisperse(30, 0.5, 1.0)
    protocol = Protocol.taps(0.5, 1.0, rest, 3)
    obs = protocol.rest_ends()
    ref = solve_master(model, loose(30, 12), obs, protocol=protocol, method="rodas4")
    traj = solve_master(model, loose(30, 12), obs, protocol=protocol, method=method)
    assert traj.success, traj.status
    np.testing.assert_allclose(traj.density, ref.density, atol=1e-7)


@pytest.mark.slow
def test_rodas_taps_after_a_very_long_rest():
    model = Model.monodisperse(30, 0.5, 1.0)
    protocol = Protocol.taps(0.5, 1.0, 1e11, 3)
    start = time.perf_counter()
    traj = solve_master(model, loose(30, 12), protocol.rest_ends(), protocol=protocol)
    assert traj.success, traj.status
    assert time.perf_counter() - start < 10.0


# --------------------------------------------------------------------------- warnings
def test_column_too_short_warning():
    model = Model.monodisperse(6, 0.9, 1.0)
    with pytest.warns(ColumnTooShortWarning, match="top plane"):
        traj = solve_master(model, loose(6, 5, 0.8), [1.0, 1e4])
    assert traj.success
    assert traj.density[-1, 0, -1] > 1e-6
    # bidisperse: the warning looks at the occupied volume of the top plane
    with pytest.warns(ColumnTooShortWarning):
        solve_master(Model.bidisperse(5, 0.9), _loose_bidisperse(5, 4), [1e3])


def test_no_warning_for_a_tall_column():
    # filterwarnings = error: any ColumnTooShortWarning would fail this test
    traj = solve_master(Model.monodisperse(60, 0.5, 1.0), loose(60, 20), [1.0, 1e12])
    assert traj.density[:, 0, -1].max() < 1e-6
    traj = solve_master(Model.bidisperse(40, 0.5), _loose_bidisperse(40, 8), [1e12])
    assert traj.success


def test_top_tolerance_sets_the_threshold():
    model = Model.monodisperse(8, 0.5, 1.0)
    rho0 = loose(8, 6, 0.6)
    top = solve_master(model, rho0, [1e6], top_tolerance=1.0).final[0, -1]
    assert 1e-4 < top < 0.5
    solve_master(model, rho0, [1e6], top_tolerance=2 * top)  # silent
    with pytest.warns(ColumnTooShortWarning):
        solve_master(model, rho0, [1e6], top_tolerance=top / 2)


# --------------------------------------------------------------------------- results
def test_trajectory_contents_and_method_choice():
    model = Model.monodisperse(20, 0.5, 1.0)
    traj = solve_master(model, loose(20, 8), [0.0, 1.0, 10.0])
    assert traj.success and traj.status == "success"
    np.testing.assert_array_equal(traj.times, [0.0, 1.0, 10.0])
    assert traj.species == ("grain",)
    assert traj.metadata["method"] == "rodas4" and traj.metadata["solver"] == "master"
    assert traj.metadata["model"]["kind"] == "monodisperse"
    assert traj.stats["steps"] > 0 and traj.stats["nfev"] > 0
    assert traj.stats["mass_error"] < 1e-13
    general = solve_master(general_model(20), loose(20, 8), [1.0])
    assert general.metadata["method"] == "BDF" == general.stats["method"]
    # a scalar time and a 1-D initial profile are accepted for one species
    assert solve_master(model, loose(20, 8), 3.0).density.shape == (1, 1, 20)


# --------------------------------------------------------------------------- bad input
BAD_CALLS = [
    ({"model": "not a model"}, r"^model must"),
    ({"initial": np.full(19, 0.1)}, r"^initial must have shape"),
    ({"initial": np.full((2, 20), 0.1)}, r"^initial must have shape"),
    ({"initial": np.r_[0.5, -0.1, np.zeros(18)]}, r"^initial must be >= 0"),
    ({"initial": np.r_[0.5, np.nan, np.zeros(18)]}, r"^initial must be finite"),
    ({"initial": np.r_[0.5, 1.2, np.zeros(18)]}, r"^initial: occupied volume"),
    ({"times": [1.0, 1.0]}, r"^times must be strictly increasing"),
    ({"times": [2.0, 1.0]}, r"^times must be strictly increasing"),
    ({"times": [-1.0, 1.0]}, r"^times must be finite and >= 0"),
    ({"times": [1.0, np.nan]}, r"^times must be finite"),
    ({"times": [1.0, np.inf]}, r"^times must be finite"),
    ({"times": []}, r"^times must be a non-empty"),
    ({"times": [[1.0, 2.0]]}, r"^times must be a non-empty 1-D"),
    ({"rtol": 0.0}, r"^rtol must"),
    ({"rtol": -1e-8}, r"^rtol must"),
    ({"rtol": 2.0}, r"^rtol must"),
    ({"rtol": np.nan}, r"^rtol must"),
    ({"atol": 0.0}, r"^atol must"),
    ({"atol": np.inf}, r"^atol must"),
    ({"method": "RK45"}, r"^method must"),
    ({"method": "bdf"}, r"^method must"),
    ({"protocol": 0.5}, r"^protocol must"),
    ({"protocol": Protocol.constant([0.5, 0.5, 0.5])}, r"^protocol x_values must"),
]


@pytest.mark.parametrize(("change", "match"), BAD_CALLS)
def test_solve_master_refuses_bad_input(change, match):
    args = {
        "model": Model.monodisperse(20, 0.5),
        "initial": loose(20, 8),
        "times": [1.0, 2.0],
    }
    args.update(change)
    model, initial, times = args.pop("model"), args.pop("initial"), args.pop("times")
    with pytest.raises(ValueError, match=match):
        solve_master(model, initial, times, **args)


def test_solve_master_refuses_rodas_for_user_functions_and_bad_bidisperse_input():
    with pytest.raises(ValueError, match=r"^method 'rodas4'"):
        solve_master(general_model(10), loose(10, 4), [1.0], method="rodas4")
    bi = Model.bidisperse(10, 0.5)
    with pytest.raises(ValueError, match=r"^initial must have shape"):
        solve_master(bi, loose(10, 4), [1.0])
    with pytest.raises(ValueError, match=r"^initial: occupied volume"):
        solve_master(bi, _loose_bidisperse(10, 4, small=0.5, big=0.3), [1.0])
    with pytest.raises(ValueError, match=r"^protocol x_values must"):
        solve_master(
            bi, _loose_bidisperse(10, 4), [1.0], protocol=Protocol.constant([0.5, 0.5, 0.5])
        )


def test_large_negative_excursions_are_reported():
    """A loose integration of a sublinear user activity (f = rho^0.5: infinite slope at 0) lets
    a nearly empty plane overshoot below 0; solve_master clips it and says so."""
    model = kinetic.Model.general(
        6, 0.01, lambda r: np.sqrt(r), lambda r: 3.6 * (1 - r) ** 1.6 * np.exp(-1.5 * r)
    )
    rho0 = np.array([0.831, 0.312, 0.0, 0.0, 0.0, 0.0])
    times = np.logspace(-3, 3, 13)
    with pytest.warns(kinetic.NegativeDensityWarning, match="clipped to 0"):
        loose = kinetic.solve_master(model, rho0, times, method="BDF", rtol=1e-3, atol=1e-6)
    assert loose.stats["clipped"] > 1e3 * 1e-6
    assert np.all(loose.density >= 0.0)


# --------------------------------------------------------------------------- step counts
@pytest.mark.parametrize("method", ["BDF", "Radau", "LSODA"])
def test_scipy_steps_are_the_integrators_accepted_steps(method):
    """``stats["steps"]`` is the number of accepted steps, not of outputs: equal to the step
    count of ``solve_ivp`` without ``t_eval`` (which returns every step), far above the three
    outputs of this stiff run, with the same densities as ``solve_ivp(t_eval=...)``."""
    model = Model.monodisperse(30, 0.3, 1.0)
    rho0 = loose(30, 15)
    times = np.array([1.0, 1e4, 1e8])
    traj = solve_master(model, rho0, times, method=method, top_tolerance=1.0)
    system = kinetic.master._MasterSystem(model, model.x)
    band = 1
    jac = kinetic.master._banded(system.jacobian, band) if method == "LSODA" else system.jacobian
    extra = {"lband": band, "uband": band} if method == "LSODA" else {}
    y0 = system.pack(model.as_density(rho0))
    kwargs = {"method": method, "rtol": 1e-8, "atol": 1e-12, "jac": jac, **extra}
    every = solve_ivp(system.rhs, (0.0, times[-1]), y0, **kwargs)
    at_times = solve_ivp(system.rhs, (0.0, times[-1]), y0, t_eval=times, **kwargs)
    assert traj.stats["steps"] == every.t.size - 1
    assert traj.stats["steps"] > 30 * times.size
    assert traj.stats["nfev"] == at_times.nfev
    assert traj.stats["rejected"] is None  # scipy does not expose rejected steps
    np.testing.assert_allclose(traj.density[:, 0].T, at_times.y, rtol=0, atol=1e-13)


def test_rodas_counts_accepted_and_rejected_steps():
    model = Model.monodisperse(30, 0.3, 1.0)
    traj = solve_master(model, loose(30, 15), [1.0, 1e4, 1e8], method="rodas4", top_tolerance=1)
    assert traj.stats["steps"] > 30 * 3 and isinstance(traj.stats["rejected"], int)
    # six stages per attempted step (one RHS call each): accepted + rejected attempts
    assert traj.stats["nfev"] == 6 * (traj.stats["steps"] + traj.stats["rejected"])


AUTO_CASES = [  # (model, documented choice of solve_master's "auto")
    (Model.monodisperse(40, 0.5), "rodas4"),
    (Model.monodisperse(1400, 0.5), "rodas4"),
    (Model.monodisperse(1401, 0.5), "BDF"),
    (Model.bidisperse(700, 0.5), "rodas4"),
    (Model.bidisperse(701, 0.5), "LSODA"),
    (general_model(100), "BDF"),
    (general_model(101), "Radau"),
]


@pytest.mark.parametrize(("model", "expected"), AUTO_CASES, ids=lambda v: getattr(v, "kind", v))
def test_auto_follows_the_documented_rule(model, expected):
    assert kinetic.master.auto_method(model) == expected
    rho0 = np.zeros((model.n_species, model.n_planes))
    rho0[:, :10] = 0.2
    traj = solve_master(model, rho0, [1e-3])
    assert traj.stats["method"] == traj.metadata["method"] == expected


@pytest.mark.parametrize("alpha", [1.0, 0.0])
def test_jacobian_of_a_general_model_matches_the_identical_monodisperse_one_at_full_planes(alpha):
    """Paper Eq. (16) with f = rho and the monodisperse g written out by hand, without
    derivatives: its finite-difference Jacobian equals the closed-form one to 1e-12 of its
    scale on a column with full (rho = 1), half-full and empty planes (the old centred
    difference, clipped at rho = 1, was off by 0.18 there; and at alpha = 0 the closed form
    itself had g'(1) = 0 instead of -1)."""
    mono = Model.monodisperse(10, 0.5, alpha)
    general = Model.general(
        10, 0.5, lambda r: r, lambda r: (1 - r) * np.exp(-alpha / np.maximum(1 - r, 1e-300))
    )
    rho = np.r_[np.full(4, 1.0), np.full(3, 0.5), 1e-9, 0.0, 0.0]
    expected = kinetic.master._MasterSystem(mono, mono.x)
    system = kinetic.master._MasterSystem(general, general.x)
    y = expected.pack(mono.as_density(rho))
    reference = expected.jacobian(0.0, y).toarray()
    np.testing.assert_allclose(
        system.jacobian(0.0, y).toarray(), reference, rtol=0, atol=1e-12 * np.abs(reference).max()
    )
