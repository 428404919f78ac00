"""The KMC engine against the master equation, and its contracts (reproducibility, errors).

Tolerances come from the replicas' standard errors; seeds are fixed.  The comparison with the
slow reference chain lives in test_kmc_oracle.py.
"""

import numpy as np
import pytest

import kinetic
from kinetic import Model, Protocol, simulate_kmc, solve_master


def _loose_start(n_planes, filled, density=0.5):
    rho = np.zeros(n_planes)
    rho[:filled] = density
    return rho


def _ode(model, rho0, times, **kwargs):
    """The master equation on the same finite column: the lid is part of the model here."""
    return solve_master(model, rho0, times, rtol=1e-10, atol=1e-14, top_tolerance=1.0, **kwargs)


def _z_scores(kmc, ode):
    sem = kmc.sem
    mask = sem > 0
    z = np.zeros_like(sem)
    z[mask] = (kmc.density[mask] - ode.density[mask]) / sem[mask]
    # A plane with zero sem must match exactly (e.g. empty in every replica and in the ODE).
    assert np.all(np.abs(kmc.density[~mask] - ode.density[~mask]) < 1e-3)
    return z


@pytest.mark.parametrize("algorithm", ["tree", "rejection"])
def test_ensemble_mean_matches_master_equation(algorithm):
    model = Model.monodisperse(12, 0.5, alpha=1.0)
    rho0 = _loose_start(12, 6)
    times = np.array([0.5, 5.0, 50.0])
    ode = _ode(model, rho0, times)
    kmc = simulate_kmc(model, rho0, times, capacity=2000, replicas=48, seed=11, algorithm=algorithm)
    z = _z_scores(kmc, ode)
    # 36 correlated z-scores; |z| < 4.5 has a false-alarm rate below 1e-3 even if independent.
    assert np.max(np.abs(z)) < 4.5, np.max(np.abs(z))
    # and collectively they are not too large: mean z^2 ~ 1 (allowing the 1/L bias)
    assert np.mean(z**2) < 2.5


def test_bidisperse_ensemble_matches_bidisperse_master_equation():
    model = Model.bidisperse(10, 0.4, alpha=2.0)
    rho0 = np.zeros((2, 10))
    rho0[0, :5] = 0.3
    rho0[1, :5] = 0.15
    times = np.array([1.0, 20.0])
    ode = _ode(model, rho0, times)
    kmc = simulate_kmc(model, rho0, times, capacity=2000, replicas=48, seed=5)
    z = _z_scores(kmc, ode)
    assert np.max(np.abs(z)) < 4.5, np.max(np.abs(z))


def test_tap_protocol_matches_master_equation():
    model = Model.monodisperse(10, 0.5, alpha=1.0)
    rho0 = _loose_start(10, 5)
    taps = Protocol.taps(x0=0.6, tau0=2.0, rest=3.0, n_taps=3)
    rest_ends = taps.rest_ends()
    assert rest_ends.size == 3
    times = np.sort(np.concatenate([rest_ends - 3.0, rest_ends]))  # each rest's start and end
    ode = _ode(model, rho0, times, protocol=taps)
    kmc = simulate_kmc(model, rho0, times, capacity=2000, replicas=48, seed=8, protocol=taps)
    z = _z_scores(kmc, ode)
    assert np.max(np.abs(z)) < 4.5, np.max(np.abs(z))
    # the x = 0 rests really are rests: in every replica grains only move down during them
    energy = kinetic.energy(model, kmc.replicas)  # (replicas, times)
    assert np.all(energy[:, 1::2] < energy[:, 0::2])


def test_discrepancy_with_master_equation_shrinks_with_capacity():
    model = Model.monodisperse(8, 0.5, alpha=1.0)
    rho0 = _loose_start(8, 4, density=0.6)
    times = np.array([2.0, 10.0])
    ode = _ode(model, rho0, times)
    capacities = np.array([10, 40, 160, 640])
    discrepancy = []
    for capacity in capacities:
        kmc = simulate_kmc(model, rho0, times, capacity=int(capacity), replicas=200, seed=3)
        discrepancy.append(np.sqrt(np.mean((kmc.density - ode.density) ** 2)))
    discrepancy = np.array(discrepancy)
    slope = np.polyfit(np.log(capacities), np.log(discrepancy), 1)[0]
    # noise alone scales as L^{-1/2}, the bias as L^{-1}
    assert slope < -0.4, (slope, discrepancy)
    assert discrepancy[-1] < discrepancy[0] / 3


def test_fluctuations_scale_as_inverse_square_root_of_capacity():
    model = Model.monodisperse(8, 0.5, alpha=1.0)
    rho0 = _loose_start(8, 4, density=0.6)
    scaled = []
    for capacity in (50, 200, 800):
        kmc = simulate_kmc(model, rho0, [5.0], capacity=capacity, replicas=300, seed=4)
        std = kmc.replicas[:, 0, 0, :3].std(axis=0, ddof=1)
        scaled.append(np.sqrt(capacity) * std)
    scaled = np.array(scaled)
    # with 300 replicas the std is known to ~4%; allow 20% between capacities
    assert np.all(np.abs(scaled / scaled.mean(axis=0) - 1) < 0.2), scaled


def test_long_time_average_approaches_stationary_profile():
    model = Model.monodisperse(8, 0.5, alpha=0.5)
    rho0 = _loose_start(8, 4, density=0.6)
    mass = rho0.sum()
    stationary = kinetic.stationary_profile(model, mass)[0]
    times = np.linspace(200.0, 400.0, 41)
    errors = []
    for capacity in (10, 80):
        kmc = simulate_kmc(model, rho0, times, capacity=capacity, replicas=24, seed=9)
        average = kmc.replicas[:, :, 0, :].mean(axis=(0, 1))
        errors.append(np.max(np.abs(average - stationary)))
    assert errors[1] < errors[0]
    assert errors[1] < 0.01, errors


@pytest.mark.parametrize("algorithm", ["tree", "rejection"])
def test_integer_conservation_in_every_replica(algorithm):
    model = Model.bidisperse(6, 0.7, alpha=2.0)
    counts = np.array([[5, 4, 3, 0, 0, 0], [2, 2, 1, 1, 0, 0]])
    kmc = simulate_kmc(
        model,
        counts=counts,
        times=np.linspace(0.1, 30, 7),
        capacity=12,
        replicas=5,
        seed=1,
        algorithm=algorithm,
    )
    grains = np.rint(kmc.replicas * 12).astype(int)
    np.testing.assert_allclose(kmc.replicas * 12, grains, atol=1e-9)
    assert np.all(grains.sum(axis=-1) == counts.sum(axis=-1))
    occupied = grains[:, :, 0, :] + 2 * grains[:, :, 1, :]
    assert np.all(occupied <= 12)
    assert np.all(grains >= 0)


def test_tree_and_rejection_are_equal_in_distribution():
    model = Model.monodisperse(6, 0.6, alpha=1.0)
    rho0 = _loose_start(6, 3, density=0.6)
    kwargs = {"capacity": 30, "replicas": 1500}
    tree = simulate_kmc(model, rho0, [3.0], seed=21, algorithm="tree", **kwargs)
    rej = simulate_kmc(model, rho0, [3.0], seed=22, algorithm="rejection", **kwargs)
    diff = tree.density - rej.density
    se = np.sqrt(tree.sem**2 + rej.sem**2)
    assert np.max(np.abs(diff / se)) < 4.0
    var_ratio = tree.replicas.var(axis=0) / rej.replicas.var(axis=0)
    # F-test scale: var ratio of 1500 samples has relative sd ~ 0.05
    assert np.all(np.abs(var_ratio[0, 0, :4] - 1) < 0.25), var_ratio


def test_same_seed_same_numbers_any_worker_count():
    model = Model.monodisperse(10, 0.5)
    rho0 = _loose_start(10, 5)
    times = [0.5, 3.0]
    one = simulate_kmc(model, rho0, times, capacity=50, replicas=6, seed=42, workers=1)
    two = simulate_kmc(model, rho0, times, capacity=50, replicas=6, seed=42, workers=2)
    again = simulate_kmc(model, rho0, times, capacity=50, replicas=6, seed=42, workers=2)
    other = simulate_kmc(model, rho0, times, capacity=50, replicas=6, seed=43, workers=2)
    assert np.array_equal(one.replicas, two.replicas)
    assert np.array_equal(two.replicas, again.replicas)
    assert one.stats["events"] == two.stats["events"]
    assert not np.array_equal(one.replicas, other.replicas)
    seq = np.random.SeedSequence(42)
    from_sequence = simulate_kmc(model, rho0, times, capacity=50, replicas=6, seed=seq)
    assert np.array_equal(one.replicas, from_sequence.replicas)


def test_tracking_does_not_change_the_trajectory_law_and_reports_tracers():
    model = Model.monodisperse(10, 0.5)
    rho0 = _loose_start(10, 5)
    times = [1.0, 4.0]
    kmc = simulate_kmc(model, rho0, times, capacity=40, replicas=4, seed=2, track_grains=True)
    # the mean height of the tracers is exactly the centre of mass of the counts
    com = kinetic.centre_of_mass(model, kmc.replicas).mean(axis=0)
    np.testing.assert_allclose(kmc.tracers["mean_height"], com, rtol=1e-12)
    assert np.all(kmc.tracers["msd"] >= 0)
    assert kmc.tracers["msd"][1, 0] > kmc.tracers["msd"][0, 0]


def test_dilute_tracer_msd_is_a_biased_random_walk():
    # Grains far apart in a tall column: each hops at rate g(0) = e^{-alpha}, up with p_up.
    n_planes, x, alpha = 400, 0.6, 1.0
    model = Model.monodisperse(n_planes, x, alpha=alpha)
    counts = np.zeros(n_planes, dtype=np.int64)
    counts[180:220] = 1
    t = 20.0
    kmc = simulate_kmc(
        model, counts=counts, times=[t], capacity=1000, replicas=100, seed=6, track_grains=True
    )
    # a lone grain lands on an empty plane: g(0) = e^{-alpha} (density 1/L after the move
    # does not enter: the target's occupancy is read before the move)
    hop = np.exp(-alpha)
    p_up, p_down = x / (1 + x), 1 / (1 + x)
    drift = hop * (p_up - p_down)
    expected = hop * t + (drift * t) ** 2
    measured, sem = kmc.tracers["msd"][0, 0], kmc.tracers["msd_sem"][0, 0]
    assert abs(measured - expected) < 4 * sem + 0.01 * expected, (measured, expected, sem)


def test_counts_from_density_preserves_totals():
    model = Model.bidisperse(5, 0.5)
    rho = np.array([[0.33, 0.33, 0.34, 0.0, 0.0], [0.1, 0.05, 0.05, 0.0, 0.0]])
    counts = kinetic.counts_from_density(model, rho, capacity=10)
    assert counts.sum(axis=1).tolist() == [10, 2]
    assert counts.dtype.kind == "i"
    assert np.all(np.abs(counts - rho * 10) < 1)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"capacity": 0}, "capacity"),
        ({"capacity": 2.5}, "capacity"),
        ({"replicas": 0}, "replicas"),
        ({"workers": 0}, "workers"),
        ({"algorithm": "gillespie"}, "algorithm"),
        ({"seed": "abc"}, "seed"),
        ({"seed": 1.5}, "seed"),
        ({"times": [1.0, 0.5]}, "times"),
        ({"times": [-1.0]}, "times"),
        ({"initial": np.full(6, np.nan)}, "initial"),
        ({"initial": np.full(6, -0.1)}, "initial"),
        ({"initial": np.full(5, 0.5)}, "initial"),
        ({"counts": np.array([9, 0, 0, 0, 0, 0])}, "capacity"),
        ({"counts": np.array([-1, 0, 0, 0, 0, 0])}, "counts"),
        ({"protocol": "taps"}, "protocol"),
    ],
)
def test_bad_input_names_the_parameter(kwargs, match):
    model = Model.monodisperse(6, 0.5)
    args = {"initial": np.array([1.0, 1.0, 0.5, 0, 0, 0]), "times": [1.0], "capacity": 8}
    args.update(kwargs)
    if "counts" in args:
        del args["initial"]
    with pytest.raises(ValueError, match=match):
        simulate_kmc(model, **args)


def test_acceptance_probability_above_one_is_refused():
    model = Model.monodisperse(6, 0.5, alpha=1.0, d0=3.0)  # g(0) = 3/e > 1
    with pytest.raises(ValueError, match="mobility"):
        simulate_kmc(model, np.full(6, 0.2), [1.0], capacity=10)


def test_rejection_needs_identity_activity():
    model = Model.general(6, 0.5, lambda r: r**2, lambda r: 1 - r)
    with pytest.raises(ValueError, match="algorithm"):
        simulate_kmc(model, np.full(6, 0.2), [1.0], capacity=10, algorithm="rejection")


def test_non_integer_big_grains_are_refused():
    model = Model.bidisperse(6, 0.5, alpha=1.5)
    with pytest.raises(ValueError, match="alpha"):
        simulate_kmc(model, np.full((2, 6), 0.1), [1.0], capacity=10)


def test_to_frame_has_sem_and_replica_rows():
    model = Model.monodisperse(4, 0.5)
    kmc = simulate_kmc(
        model, np.array([1.0, 0.5, 0, 0]), [0.5, 1.0], capacity=10, replicas=3, seed=1
    )
    frame = kmc.to_frame(replicas=True)
    assert {"time", "plane", "species", "density", "sem", "replica"} <= set(frame.columns)
    assert len(frame) == 2 * 4 * (1 + 3)
    assert kmc.stats["events"] > 0 and kmc.stats["wall_time"] > 0
