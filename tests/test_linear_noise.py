"""The system-size expansion of the chain (kinetic.linear_noise, linear_noise_stationary).

Oracles: the exact transient law of the chain on a tiny column (the matrix exponential of its
generator, tests/reference_chain.py), whose L (mean - ODE) and L Cov must approach the
expansion's correction and covariance like 1/L; the closed-form stationary covariance; and KMC
ensembles, compared with tolerances from the replicas' own standard errors.
"""

import inspect

import numpy as np
import pytest
import scipy.linalg
from helpers import general_model
from reference_chain import exact_transient

import kinetic._kernels.linear_noise as kernels
import kinetic.theory.linear_noise as ln_module
from kinetic import (
    LinearNoise,
    Model,
    counts_from_density,
    linear_noise,
    linear_noise_stationary,
    simulate_kmc,
    solve_master,
    stationary_law,
)
from kinetic.fits import loglog_slope


def _kmc_moments(kmc):
    """Replica variances and neighbour covariances with standard errors from the replicas."""
    x = kmc.replicas  # (R, T, S, K)
    r = x.shape[0]
    dev = x - x.mean(axis=0)
    sq = dev**2
    var = sq.sum(axis=0) / (r - 1)
    var_se = sq.std(axis=0, ddof=1) / np.sqrt(r)
    prod = dev[..., :-1] * dev[..., 1:]
    cov = prod.sum(axis=0) / (r - 1)
    cov_se = prod.std(axis=0, ddof=1) / np.sqrt(r)
    return var, var_se, cov, cov_se


# ---------------------------------------------------------------------------- exact oracles
@pytest.mark.parametrize(
    ("model", "rho0", "capacities"),
    [
        (Model.monodisperse(3, 0.5, 1.0), [0.8, 0.4, 0.0], [10, 20, 40, 80]),
        (Model.bidisperse(3, 0.5, 2.0), [[0.5, 0.3, 0.0], [0.2, 0.1, 0.0]], [10, 20, 40]),
    ],
    ids=["mono", "bidisperse"],
)
def test_exact_transient_law_approaches_the_expansion_like_one_over_l(model, rho0, capacities):
    """On a 3-plane column the exact law at t = 1 and t = 4 gives ``L (E rho - phi) -> eps``
    and ``L Cov -> Sigma``; the fitted slope of the remaining gap in L is -1."""
    times = [1.0, 4.0]
    capacities = np.array(capacities)
    mean_gap, cov_gap = [], []
    for capacity in capacities:
        counts = counts_from_density(model, np.array(rho0), capacity=int(capacity))
        states, probs = exact_transient(model, counts, int(capacity), times)
        rho = states.reshape(len(states), -1) / capacity  # species-major, as the covariance
        mean = probs @ rho  # (T, S K)
        dev = rho[None] - mean[:, None]
        cov = np.einsum("ts,tsk,tsl->tkl", probs, dev, dev)
        expansion = linear_noise(model, counts=counts, times=times, capacity=int(capacity))
        phi = expansion.mean_field.reshape(len(times), -1)
        eps = capacity * expansion.correction.reshape(len(times), -1)
        mean_gap.append(np.max(np.abs(capacity * (mean - phi) - eps)))
        cov_gap.append(np.max(np.abs(capacity * (cov - expansion.covariance))))
    # a correction to resolve, and resolved: at the largest L the gap is < 5% of it
    size = np.max(np.abs(eps))
    assert size > 0.01 and mean_gap[-1] < 0.05 * size
    slope, _ = loglog_slope(capacities, np.array(mean_gap))
    assert slope == pytest.approx(-1.0, abs=0.15)
    slope, _ = loglog_slope(capacities, np.array(cov_gap))
    assert slope == pytest.approx(-1.0, abs=0.15)


@pytest.mark.parametrize(
    ("model", "initial", "mass"),
    [
        (Model.monodisperse(10, 0.5, 1.0), np.r_[np.full(6, 0.5), np.zeros(4)], 3.0),
        (general_model(8, 0.5), np.r_[np.full(4, 0.5), np.zeros(4)], 2.0),
        (
            Model.bidisperse(8, 0.5, 2.0),
            np.array([np.r_[np.full(4, 0.3), np.zeros(4)], np.r_[np.full(4, 0.15), np.zeros(4)]]),
            (1.2, 0.6),
        ),
    ],
)
def test_trajectory_relaxes_to_the_closed_form_stationary_state(model, initial, mass):
    capacity = 20
    traj = linear_noise(model, initial, [1.0, 1e7], capacity=capacity)
    stat = linear_noise_stationary(model, mass, capacity=capacity)
    np.testing.assert_allclose(traj.mean_field[-1], stat.mean_field, atol=1e-9)
    scale = np.max(np.abs(stat.covariance))
    np.testing.assert_allclose(traj.covariance[-1], stat.covariance, atol=1e-7 * scale)
    scale = np.max(np.abs(stat.correction))
    np.testing.assert_allclose(traj.correction[-1], stat.correction, atol=1e-6 * scale)
    # and the transient is not already there at t = 1
    assert np.max(np.abs(traj.covariance[0] - stat.covariance)) > 0.01 * scale


def test_stationary_result_has_no_time_axis_like_the_exact_law():
    """linear_noise_stationary's arrays are (S, K) as StationaryLaw's; the file round trip and
    the tidy frame keep that (one row at time inf); a trajectory keeps its time axis."""
    model = Model.monodisperse(10, 0.5, 1.0)
    gauss = linear_noise_stationary(model, 3.0, capacity=20)
    law = stationary_law(model, 60, capacity=20)
    assert gauss.stationary
    for name in ("mean", "var", "std", "neighbour_cov"):
        assert getattr(gauss, name).shape == getattr(law, name).shape, name
    assert gauss.mean_field.shape == gauss.correction.shape == (1, 10)
    assert gauss.covariance.shape == (10, 10)
    np.testing.assert_allclose(gauss.var, np.diagonal(gauss.covariance)[None])
    back = LinearNoise.from_xarray(gauss.to_xarray())
    assert back.stationary
    for name in ("mean_field", "correction", "covariance"):
        np.testing.assert_array_equal(getattr(back, name), getattr(gauss, name))
    frame = gauss.to_frame()
    assert len(frame) == 10 and np.all(np.isinf(frame["time"]))
    np.testing.assert_array_equal(frame["mean"], gauss.mean[0])
    traj = linear_noise(model, np.full(10, 0.3), [1.0], capacity=20)
    assert not traj.stationary and traj.mean.shape == (1, 1, 10)


def test_covariance_keeps_the_masses_and_is_positive():
    model = Model.bidisperse(6, 0.5, 2.0)
    initial = np.array([[0.4, 0.4, 0.4, 0, 0, 0], [0.1, 0.2, 0.1, 0, 0, 0]])
    out = linear_noise(model, initial, [0.0, 0.5, 5.0], capacity=30)
    assert out.covariance.shape == (3, 12, 12) and out.std.shape == (3, 2, 6)
    assert np.all(out.covariance[0] == 0) and np.all(out.correction[0] == 0)
    cov = out.covariance.reshape(3, 2, 6, 2, 6)
    assert np.allclose(cov.sum(axis=(2,)), 0.0, atol=1e-14)  # each species' mass is fixed
    assert np.allclose(out.correction.sum(axis=-1), 0.0, atol=1e-14)
    for c in out.covariance:
        assert np.allclose(c, c.T)
        assert np.min(np.linalg.eigvalsh(c)) > -1e-12 * max(np.max(np.abs(c)), 1e-300)
    np.testing.assert_allclose(out.neighbour_cov[:, 0, 0], cov[:, 0, 0, 0, 1])
    frame = out.to_frame()
    assert len(frame) == 3 * 2 * 6
    big = frame[(frame.species == "big") & (frame.time == 5.0)]
    np.testing.assert_allclose(big["std"], out.std[2, 1])
    np.testing.assert_allclose(big["mean"], out.mean_field[2, 1] + out.correction[2, 1])


@pytest.mark.slow  # long: runs in CI with -m slow
def test_the_three_steppers_agree_and_converge_at_second_order(monkeypatch):
    """Force each stepper on one problem (mono, loose start); the frozen-Jacobian steps converge
    at second order in the step (fitted), RK4 substeps agree with the fine solution."""
    model = Model.monodisperse(10, 0.5, 1.0)
    rho0 = np.r_[np.full(6, 0.5), np.zeros(4)]
    times = [0.5, 5.0, 50.0]

    def run(steps, *, stepper):
        with monkeypatch.context() as m:
            # the eigenbasis: always trusted (a 10-plane column is mildly non-normal) or never
            m.setattr(ln_module, "_PRECISION", 1.0 if stepper == "eigen" else 0.0)
            if stepper == "rk4":
                m.setattr(ln_module, "_RK4_ABOVE", 0)
            out = linear_noise(
                model, rho0, times, capacity=10, steps_per_decade=steps, max_change=1.0
            )
        used = {"eigen": "eigen_steps", "propagator": "propagator_steps", "rk4": "rk4_steps"}
        assert out.stats[used[stepper]] > 0.8 * out.stats["steps"], out.stats
        return out

    reference = run(384, stepper="propagator")
    errors = []
    steps = np.array([24, 48, 96])
    for n in steps:
        out = run(int(n), stepper="propagator")
        errors.append(np.max(np.abs(out.covariance - reference.covariance)))
    slope, _ = loglog_slope(steps, np.array(errors))
    assert slope == pytest.approx(-2.0, abs=0.3)
    assert errors[0] < 2e-3 * np.max(np.abs(reference.covariance))  # the default grid
    for stepper in ("eigen", "rk4"):
        out = run(48, stepper=stepper)
        scale = np.max(np.abs(reference.covariance))
        assert np.max(np.abs(out.covariance - reference.covariance)) < 2e-3 * scale
        scale = np.max(np.abs(reference.correction))
        assert np.max(np.abs(out.correction - reference.correction)) < 5e-3 * scale


# ---------------------------------------------------------------------------- the stepping
def _old_refinement_loop(model, rho0, grid, max_change=0.01, rtol=None, atol=None):
    """The grid refinement as first written: every round re-solves the whole trajectory (by
    default at linear_noise's default tolerances)."""
    defaults = inspect.signature(linear_noise).parameters
    rtol = defaults["rtol"].default if rtol is None else rtol
    atol = defaults["atol"].default if atol is None else atol
    for _ in range(8):
        mids = 0.5 * (grid[1:] + grid[:-1])
        every = np.union1d(grid, mids)
        traj = solve_master(model, rho0, every, rtol=rtol, atol=atol, top_tolerance=1.0)
        phi = traj.density[np.searchsorted(every, grid)]
        phi_mid = traj.density[np.searchsorted(every, mids)]
        split = np.max(np.abs(np.diff(phi, axis=0)), axis=(1, 2)) > max_change
        if not np.any(split):
            return grid, phi, phi_mid
        grid = np.union1d(grid, mids[split])
    raise AssertionError("not refined in 8 rounds")


def _augmented_step(generator, x0, f0, f1, h):
    """``x(h)`` of ``x' = G x + f0 + (t/h)(f1 - f0)`` by one matrix exponential of the
    system augmented with ``(1, t)`` (scipy.linalg.expm)."""
    n = x0.size
    big = np.zeros((n + 2, n + 2))
    big[:n, :n] = generator
    big[:n, n] = f0
    big[:n, n + 1] = (f1 - f0) / h
    big[n + 1, n] = 1.0
    return (scipy.linalg.expm(h * big) @ np.r_[x0, 1.0, 0.0])[:n]


def _frozen_midpoint_reference(model, counts, times, capacity):
    """The expansion's scheme done independently: the grid of the original refinement loop,
    then every step exact for J frozen at the midpoint and Bn, the source linear in time, by
    the matrix exponential of the vectorised (Kronecker) Lyapunov system (n^2 unknowns)."""
    rho0 = counts / capacity
    obs = np.asarray(times, dtype=float)
    grid, phi, phi_mid = _old_refinement_loop(model, rho0, ln_module._time_grid(obs, 24))
    system = ln_module._Expansion(model)  # drift, noise and source: the equations themselves
    n = system.size
    eye = np.eye(n)
    sigma, eps = np.zeros((n, n)), np.zeros(n)
    source = system.source(system.pack(phi[0]), sigma)
    out_sigma, out_eps = {}, {}
    for step in range(grid.size - 1):
        h = grid[step + 1] - grid[step]
        jac = system.jacobian(system.pack(phi_mid[step])).toarray()
        y0, y1 = system.pack(phi[step]), system.pack(phi[step + 1])
        kron = np.kron(eye, jac) + np.kron(jac, eye)  # vec(J S + S J^T), column-major vec
        b0, b1 = system.noise(y0).ravel(order="F"), system.noise(y1).ravel(order="F")
        sigma = _augmented_step(kron, sigma.ravel(order="F"), b0, b1, h).reshape(n, n, order="F")
        sigma = 0.5 * (sigma + sigma.T)
        c1 = system.source(y1, sigma)
        eps = _augmented_step(jac, eps, source, c1, h)
        source = c1
        out_sigma[grid[step + 1]], out_eps[grid[step + 1]] = sigma, eps
    correction, covariance = system.expand(
        np.array([out_eps.get(t, np.zeros(n)) for t in obs]),
        np.array([out_sigma.get(t, np.zeros((n, n))) for t in obs]),
        capacity,
    )
    return correction, covariance


@pytest.mark.parametrize(
    ("model", "initial"),
    [
        (Model.monodisperse(6, 0.3, 1.0), np.r_[np.full(4, 0.5), np.zeros(2)]),
        # slow compaction: long steps (many doublings) while the noise still changes
        (Model.monodisperse(5, 0.1, 2.0), np.r_[np.full(3, 0.75), np.zeros(2)]),
        (
            Model.bidisperse(4, 0.5, 2.0),
            np.array([[0.3, 0.3, 0.0, 0.0], [0.15, 0.15, 0.0, 0.0]]),
        ),
        (general_model(5, 0.5), np.r_[np.full(3, 0.5), np.zeros(2)]),
        # strong gravity: the steps grow to 12 planes (t ~ 3e-3), then shrink to 11 (t ~ 100)
        (Model.monodisperse(12, 0.002, 1.0), np.r_[np.full(9, 0.5), np.zeros(3)]),
    ],
    ids=["mono", "mono-small-x", "bidisperse", "general", "mono-resized"],
)
@pytest.mark.parametrize("stepper", ["default", "eigen", "envelope"])
def test_steps_match_an_independent_kronecker_solution_of_the_same_scheme(
    model, initial, stepper, monkeypatch
):
    """linear_noise against the same discretisation done by brute force (the original
    refinement loop, scipy.linalg.expm of the vectorised system): the same answers to 1e-8
    of each quantity's largest entry, at every observation time from 1e-2 to 1e8; by default
    (the scaling-and-squaring propagator on every step, dense at these sizes), with the
    doublings on envelopes (and the one-pass projection) as large columns take them, and with
    the eigenbasis steps allowed where their estimated round-off is below 1e-9 (these small
    columns are nearly normal)."""
    if stepper == "eigen":
        monkeypatch.setattr(ln_module, "_PRECISION", 1e-9)
    if stepper == "envelope":
        monkeypatch.setattr(ln_module, "_ENVELOPE_MIN", 1)
    capacity = 40
    counts = counts_from_density(model, initial, capacity=capacity)
    times = [1e-2, 0.3, 2.0, 30.0, 1e3, 1e5, 1e8]
    expansion = linear_noise(model, counts=counts, times=times, capacity=capacity)
    low, high = expansion.stats["planes_stepped"]
    assert (low < high) == (model.n_planes == 12), expansion.stats
    if stepper in ("default", "envelope"):
        assert expansion.stats["propagator_steps"] == expansion.stats["steps"]
    elif model.n_species == 1:
        assert expansion.stats["eigen_steps"] > 0
    correction, covariance = _frozen_midpoint_reference(model, counts, times, capacity)
    for got, want in ((expansion.covariance, covariance), (expansion.correction, correction)):
        for t in range(len(times)):
            scale = np.max(np.abs(want[t]))
            assert scale > 0
            np.testing.assert_allclose(got[t], want[t], rtol=0, atol=1e-8 * scale)


@pytest.mark.parametrize("envelope", [False, True], ids=["dense", "envelope"])
@pytest.mark.parametrize("theta", [0.05, 1.0, 2.0, 40.0, 3e3])
def test_propagators_match_matrix_exponentials(theta, envelope):
    """The frozen-Jacobian propagators over a step h with ``h ||J||_1 = theta`` against
    scipy.linalg.expm: ``E = e^{hJ}``, the noise integral for B linear in time (the vectorised
    Lyapunov system augmented with ``(1, t)``) and ``Phi0 c1 - Phi1 (c1 - c0) / h`` (J augmented
    likewise), to 1e-11 of each one's largest entry (the doublings, 11 at theta = 3e3, grow the
    round-off like 2^m).  Short steps take a base series of a few terms summed on its band,
    theta = 2 the full 24, longer ones doublings; dense products or on envelopes (E then an
    envelope, applied to a vector and to a symmetric matrix as the steps do)."""
    model = Model.monodisperse(8, 0.3, 1.0)
    system = ln_module._Expansion(model)
    rho0 = np.array([0.9, 0.8, 0.7, 0.5, 0.3, 0.1, 0.01, 0.0])
    rho1 = np.array([0.9, 0.82, 0.68, 0.52, 0.28, 0.11, 0.02, 0.001])
    y0, y1 = system.pack(rho0[None]), system.pack(rho1[None])
    jac = system.jacobian(0.5 * (y0 + y1))
    h = theta / ln_module._gershgorin(jac)
    b0, b1 = system.noise(y0), system.noise(y1)
    decay, noise, phi_times = ln_module._propagators(jac, h, b0, b1, envelope=envelope)
    dense = jac.toarray()
    n = dense.shape[0]
    want = scipy.linalg.expm(h * dense)
    if envelope:
        rng = np.random.default_rng(3)
        v, x = rng.normal(size=n), rng.normal(size=(n, n))
        x = x + x.T
        np.testing.assert_allclose(decay @ v, want @ v, rtol=0, atol=1e-11 * np.max(np.abs(v)))
        got, sandwich = decay.sandwich(x).toarray(), want @ x @ want.T
        np.testing.assert_allclose(got, sandwich, rtol=0, atol=1e-11 * np.max(np.abs(sandwich)))
        got = decay.sandwich_symmetric(x)
        assert np.array_equal(got, got.T)
        np.testing.assert_allclose(got, sandwich, rtol=0, atol=1e-11 * np.max(np.abs(sandwich)))
        decay, noise = decay.toarray(), noise.toarray()
    np.testing.assert_allclose(decay, want, rtol=0, atol=1e-11 * np.max(np.abs(want)))
    kron = np.kron(np.eye(n), dense) + np.kron(dense, np.eye(n))
    zero = np.zeros(n * n)
    want = _augmented_step(kron, zero, b0.ravel(order="F"), b1.ravel(order="F"), h)
    want = want.reshape(n, n, order="F")
    np.testing.assert_allclose(noise, want, rtol=0, atol=1e-11 * np.max(np.abs(want)))
    rng = np.random.default_rng(5)
    c0, c1 = rng.normal(size=n), rng.normal(size=n)
    p0, p1 = phi_times(np.column_stack([c1, (c1 - c0) / h]))
    want = _augmented_step(dense, np.zeros(n), c0, c1, h)
    got = p0[:, 0] - p1[:, 1]
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-11 * np.max(np.abs(want)))


@pytest.mark.parametrize(
    "model",
    [Model.monodisperse(9, 0.3, 1.0), Model.bidisperse(7, 0.5, 2.0), general_model(8, 0.5)],
    ids=["mono", "bidisperse", "general"],
)
def test_banded_jacobian_is_the_sparse_one_entry_for_entry(model):
    """The steps read J's diagonals straight from the bond derivatives: the same entries as
    the sparse Jacobian of the master equation, and the same column-sum bound, bit for bit
    (the sums in the same order), so the steps are unchanged by skipping the sparse matrix."""
    system = ln_module._Expansion(model)
    rng = np.random.default_rng(3)
    rho = rng.uniform(0.0, 0.9 / model.n_species, size=(model.n_species, model.n_planes))
    rho[..., -2:] = [1e-13, 0.0]
    y = system.pack(rho / np.maximum(model.sizes[:, None], 1.0))
    band = system.banded(y)
    jac = system.jacobian(y)
    want = ln_module._Banded.from_sparse(jac)
    assert band.width == want.width == 2 * model.n_species - 1
    np.testing.assert_array_equal(band.band, want.band)
    np.testing.assert_array_equal(
        jac.toarray()[np.arange(jac.shape[0] - 1), 1 + np.arange(jac.shape[0] - 1)],
        band.band[band.width + 1, :-1],
    )
    columns = np.repeat(np.arange(jac.shape[1]), np.diff(jac.indptr))
    bound = np.max(np.bincount(columns, weights=np.abs(jac.data), minlength=jac.shape[1]))
    assert band.column_norm() == bound > 0


@pytest.mark.parametrize(
    "model",
    [Model.monodisperse(9, 0.3, 1.0), Model.bidisperse(7, 0.5, 2.0)],
    ids=["mono", "bidisperse"],
)
def test_rk4_substeps_are_plain_rk4_of_the_equations(model):
    """The RK4 substeps (a Numba pass per stage on the banded J) against classical RK4 written
    out with dense matrices, on the same re-solved mean field, the noise and the source:
    the same Sigma and eps to 1e-12 of their size after three substeps from a random state."""
    system = ln_module._Expansion(model)
    rho0 = np.zeros((model.n_species, model.n_planes))
    rho0[:, :4] = 0.3 if model.n_species == 1 else [[0.3], [0.1]]
    n = system.size
    rng = np.random.default_rng(11)
    root = rng.normal(size=(n, n)) * 1e-2
    sigma0 = system.project_matrix(root @ root.T)
    eps0 = system.project_vector(rng.normal(size=n) * 1e-2)
    y0 = system.pack(rho0)
    state = ln_module._State(sigma0, eps0, system.noise(y0), system.source(y0, sigma0))
    h, m = 0.6, 3
    sigma, eps, _, _ = ln_module._rk4_substeps(system, state, rho0, h, m, 1e-10, 1e-14)
    dt = h / m
    sub = np.arange(2 * m + 1) * (0.5 * dt)
    traj = solve_master(model, rho0, sub, rtol=1e-10, atol=1e-14, top_tolerance=1.0)
    ys = [system.pack(d) for d in traj.density]
    jacs = [system.jacobian(y).toarray() for y in ys]

    def rhs(j, s, e):
        return (
            jacs[j] @ s + s @ jacs[j].T + system.noise(ys[j]),
            jacs[j] @ e + system.source(ys[j], s),
        )

    want_s, want_e = sigma0, eps0
    for i in range(m):
        a, b, c = 2 * i, 2 * i + 1, 2 * i + 2
        k1 = rhs(a, want_s, want_e)
        k2 = rhs(b, want_s + 0.5 * dt * k1[0], want_e + 0.5 * dt * k1[1])
        k3 = rhs(b, want_s + 0.5 * dt * k2[0], want_e + 0.5 * dt * k2[1])
        k4 = rhs(c, want_s + dt * k3[0], want_e + dt * k3[1])
        want_s = want_s + (dt / 6.0) * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0])
        want_e = want_e + (dt / 6.0) * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1])
        cons = system.constraints
        left = want_s - cons @ (cons.T @ want_s) / system.planes
        want_s = left - (left @ cons) @ cons.T / system.planes
        want_s = 0.5 * (want_s + want_s.T)
    assert np.max(np.abs(want_s - sigma0)) > 1e-3 * np.max(np.abs(sigma0))  # it moved
    np.testing.assert_allclose(sigma, want_s, rtol=0, atol=1e-12 * np.max(np.abs(want_s)))
    np.testing.assert_allclose(eps, want_e, rtol=0, atol=1e-12 * np.max(np.abs(want_e)))


@pytest.mark.parametrize("model", [Model.monodisperse(9, 0.3, 1.0), Model.bidisperse(7, 0.5, 2.0)])
def test_one_pass_projection_is_the_projector_sandwich(model, monkeypatch):
    """The projection of large columns (one Numba pass) equals ``sym(P m P)`` built from the
    constraint matrix, and keeps every species' mass fixed."""
    system = ln_module._Expansion(model)
    m = np.random.default_rng(2).normal(size=(system.size, system.size))
    cons = system.constraints
    p = np.eye(system.size) - cons @ cons.T / system.planes
    want = p @ m @ p.T
    want = 0.5 * (want + want.T)
    monkeypatch.setattr(ln_module, "_ENVELOPE_MIN", 1)
    got = system.project_matrix(m)
    assert np.array_equal(got, got.T)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-14)
    np.testing.assert_allclose(cons.T @ got, 0.0, atol=1e-13)


def test_refined_grid_and_mean_field_match_the_full_re_solves():
    """The refinement with short solves across the halved steps gives the grid of the loop
    that re-solved everything each round, and the same mean field there to the solve's
    tolerance (rtol = 1e-10)."""
    model = Model.monodisperse(12, 0.2, 1.0)
    rho0 = counts_from_density(model, np.r_[np.full(8, 0.5), np.zeros(4)], capacity=100) / 100
    grid0 = ln_module._time_grid(np.array([0.5, 10.0, 1e4]), 24)
    grid, phi, phi_mid = ln_module._refined_mean_field(model, rho0, grid0, 0.01, 1e-10, 1e-14)
    want_grid, want_phi, want_mid = _old_refinement_loop(model, rho0, grid0, rtol=1e-10, atol=1e-14)
    assert grid.size > grid0.size + 10  # some steps were halved
    np.testing.assert_array_equal(grid, want_grid)
    np.testing.assert_allclose(phi, want_phi, rtol=0, atol=1e-9)
    np.testing.assert_allclose(phi_mid, want_mid, rtol=0, atol=1e-9)


# ---------------------------------------------------------------------------- against the KMC
@pytest.mark.parametrize(
    ("model", "initial", "capacity", "replicas"),
    [
        (Model.monodisperse(10, 0.5, 1.0), np.full(10, 0.3), 25, 3000),
        (Model.monodisperse(10, 0.5, 1.0), np.full(10, 0.3), 100, 3000),
        (
            Model.bidisperse(8, 0.5, 2.0),
            np.array([np.r_[np.full(4, 0.3), np.zeros(4)], np.r_[np.full(4, 0.15), np.zeros(4)]]),
            40,
            2000,
        ),
    ],
)
def test_covariance_matches_kmc_replicas(model, initial, capacity, replicas):
    """Variances and neighbour covariances of the replicas within 4.5 of their standard errors
    of the expansion's, on every plane holding at least 2 grains on average."""
    times = [2.0, 20.0]
    initial = counts_from_density(model, initial, capacity=capacity)  # whole grains, for both
    theory = linear_noise(model, counts=initial, times=times, capacity=capacity)
    kmc = simulate_kmc(
        model, counts=initial, times=times, capacity=capacity, replicas=replicas, seed=7
    )
    var, var_se, cov, cov_se = _kmc_moments(kmc)
    busy = theory.mean_field * capacity >= 2.0
    z = (var - theory.var)[busy] / var_se[busy]
    assert np.max(np.abs(z)) < 4.5, z
    pair = busy[..., :-1] & busy[..., 1:]
    z = (cov - theory.neighbour_cov)[pair] / cov_se[pair]
    assert np.max(np.abs(z)) < 4.5, z
    assert np.mean(theory.neighbour_cov[pair] < 0) > 0.5  # anticorrelated neighbours


def _mean_z_scores(model, initial, capacity, replicas, seed):
    times = [20.0]
    theory = linear_noise(model, initial, times, capacity=capacity)
    kmc = simulate_kmc(model, initial, times, capacity=capacity, replicas=replicas, seed=seed)
    busy = kmc.sem > 0
    z_ode = ((kmc.density - theory.mean_field) / np.where(busy, kmc.sem, 1))[busy]
    z_corrected = ((kmc.density - theory.mean) / np.where(busy, kmc.sem, 1))[busy]
    return np.max(np.abs(z_ode)), np.max(np.abs(z_corrected))


def test_corrected_mean_matches_kmc_where_the_ode_does_not():
    z_ode, z_corrected = _mean_z_scores(
        Model.monodisperse(10, 0.5, 1.0), np.full(10, 0.3), 10, 8000, 3
    )
    assert z_ode > 4.5
    assert z_corrected < 4.0


@pytest.mark.slow
@pytest.mark.parametrize(
    "model", [Model.monodisperse(10, 0.5, 1.0), general_model(10, 0.5)], ids=["mono", "general"]
)
def test_corrected_mean_matches_large_kmc_ensembles(model):
    """The issue's case: K = 10, x = 0.5, rho = 0.3, t = 20, L = 20, 40000 replicas."""
    z_ode, z_corrected = _mean_z_scores(model, np.full(10, 0.3), 20, 40000, 11)
    assert z_ode > 8.0
    assert z_corrected < 4.0


# ---------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"counts": np.array([3, 0, 0, 0, 0])}, "capacity = 2 is too small"),
        ({"counts": np.array([-1, 0, 0, 0, 0])}, "counts must be >= 0"),
        ({"capacity": 2.5}, "capacity must be an integer"),
        ({"capacity": 0}, "capacity must be an integer >= 1"),
        ({"times": [2.0, 1.0]}, "times must be strictly increasing"),
        ({"steps_per_decade": 0}, "steps_per_decade must be an integer >= 1"),
        ({"max_change": 0.0}, "max_change must be"),
        ({"initial": np.full(4, 0.1)}, "initial must have shape"),
    ],
)
def test_bad_input_names_the_parameter(kwargs, match):
    args = {"counts": np.array([2, 1, 0, 0, 0]), "times": [1.0], "capacity": 2, **kwargs}
    if "initial" in kwargs:
        del args["counts"]
    model = Model.monodisperse(5, 0.5, 1.0)
    with pytest.raises(ValueError, match=match):
        linear_noise(model, **args)


def test_stationary_bad_input():
    with pytest.raises(ValueError, match="mass"):
        linear_noise_stationary(Model.monodisperse(5, 0.5, 1.0), 6.0, capacity=10)
    with pytest.raises(ValueError, match="capacity"):
        linear_noise_stationary(Model.monodisperse(5, 0.5, 1.0), 2.0, capacity=-1)
    with pytest.raises(ValueError, match="model must be"):
        linear_noise(None, [0.1], [1.0], capacity=3)


def test_general_model_without_derivatives_matches_the_identical_monodisperse_model():
    """Paper Eq. (16) with the monodisperse f and g written out by hand, no derivatives given:
    the same 1/L correction and covariance as the closed-form model to 1e-7 (measured 1.3e-9
    with Function.second_derivative, the same as with exact df, dg: the mean-field solves at
    rtol 1e-10 are the limit; 2.9e-4 with the old in-place difference), on a column with full
    planes."""
    alpha = 1.0
    mono = Model.monodisperse(10, 0.5, alpha)
    general = Model.general(
        10, 0.5, lambda r: r, lambda r: (1 - r) * np.exp(-alpha / np.maximum(1 - r, 1e-300))
    )
    rho = np.r_[np.full(4, 1.0), np.full(3, 0.5), np.zeros(3)]
    tight = {"rtol": 1e-10, "atol": 1e-14}  # at the defaults (1e-8) the solves differ by 1e-7
    expected = linear_noise(mono, rho, [1.0, 10.0, 100.0], capacity=20, **tight)
    got = linear_noise(general, rho, [1.0, 10.0, 100.0], capacity=20, **tight)
    scale = np.abs(expected.correction).max()
    np.testing.assert_allclose(got.correction, expected.correction, rtol=0, atol=1e-7 * scale)
    cov_scale = np.abs(expected.covariance).max()
    np.testing.assert_allclose(got.covariance, expected.covariance, rtol=0, atol=1e-7 * cov_scale)


@pytest.mark.parametrize(
    "model",
    [Model.monodisperse(30, 0.1, 1.0), Model.bidisperse(12, 0.5, 2.0)],
    ids=["mono", "bidisperse"],
)
@pytest.mark.parametrize("theta", [0.01, 1.0, 2.0])
def test_base_series_on_diagonal_storage_are_the_dense_sums(model, theta):
    """The base series summed on diagonal storage against the same sums of dense numpy matrix
    products, term by term, to 1e-14 of each sum's largest entry; 0 outside the envelope it
    reports (the band of its last term)."""
    system = ln_module._Expansion(model)
    k, s = model.n_planes, model.n_species
    rho = np.zeros((s, k))
    rho[:, : 2 * k // 3] = 0.3 / s
    rho[:, 2 * k // 3 :] = 0.02 / s
    band = system.banded(system.pack(rho))
    jac = system.jacobian(system.pack(rho)).toarray()
    b0, b1 = system.noise(system.pack(rho)), system.noise(system.pack(1.02 * rho))
    h = theta / band.column_norm()
    order = ln_module._taylor_order(theta)
    n = system.size
    got = [np.full((n, n), np.nan) for _ in range(3)]
    lo, hi = np.empty(n, np.int64), np.empty(n, np.int64)
    kernels.taylor_base_band(band.band, band.width, h, 1 / h, b0, b1, s, order, *got, lo, hi)
    for a in got:
        assert not np.isnan(a[np.arange(n), np.arange(n)]).any()
        kernels.clear_outside(a, lo, hi)
    power, y1, yd = np.eye(n), b1.copy(), b1 - b0
    want_e, want_q, want_i = np.eye(n), h * b1 - 0.5 * h * yd, h * yd
    factorial = 1.0
    for p in range(1, order + 1):
        factorial *= p
        power = jac @ power
        y1, yd = jac @ y1 + y1 @ jac.T, jac @ yd + yd @ jac.T
        want_e += h**p / factorial * power
        want_q += (
            h ** (p + 1) / (factorial * (p + 1)) * y1 - h ** (p + 1) / (factorial * (p + 2)) * yd
        )
        want_i += h ** (p + 1) / (factorial * (p + 1)) * yd
    for a, want in zip(got, (want_e, want_q, want_i), strict=True):
        np.testing.assert_allclose(a, want, rtol=0, atol=1e-14 * np.max(np.abs(want)))


def test_the_carried_covariance_handles_a_dense_corner_and_empty_rows():
    """``E S E^T`` in one fused pass: exactly symmetric and equal to the dense products for an
    envelope with a band, a dense block at the top, rows reaching past the band, empty rows."""
    rng = np.random.default_rng(7)
    n = 90
    e = np.zeros((n, n))
    for i in range(n):
        e[i, max(0, i - 3) : i + 5] = rng.random(min(n, i + 5) - max(0, i - 3))
    e[-10:, -10:] = rng.random((10, 10))
    e[5, 60] = 0.3  # a row reaching far past the band
    e[20] = 0.0  # an empty row
    x = rng.normal(size=(n, n))
    x = x + x.T
    got = ln_module._Envelope.trimmed(e.copy()).sandwich_symmetric(x)
    assert np.array_equal(got, got.T)
    want = e @ x @ e.T
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-13 * np.max(np.abs(want)))


def test_large_columns_take_the_frozen_jacobian_step_not_rk4():
    """Above 320 variables every step is the scheme's own (the propagator), as at every other
    size: until this revision short steps there were RK4 substeps of the ODEs, whose answers
    differ from the scheme by its second-order error."""
    model = Model.monodisperse(600, 0.1, 1.0)
    rho = np.zeros(600)
    rho[:360] = 0.5
    out = linear_noise(model, rho, [0.5, 2.0], capacity=100)
    assert out.stats.planes_stepped[1] > 320
    assert out.stats.rk4_steps == 0
    assert out.stats.propagator_steps == out.stats.steps
