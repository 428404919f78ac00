"""Observables of a profile (docs/physics.md "Compaction") and the tidy frame of a Trajectory."""

import numpy as np
import pandas as pd
import pytest

import kinetic
from kinetic import (
    Model,
    Trajectory,
    bottom_density,
    bulk_density,
    centre_of_mass,
    energy,
    lowest_planes_density,
    mass,
    segregation_index,
    solve_master,
    stationary_profile,
)

MONO = Model.monodisperse(30, 0.5)


def _block(n_planes, height, density):
    rho = np.zeros((1, n_planes))
    rho[0, :height] = density
    return rho


# --------------------------------------------------------------------------- uniform block
@pytest.mark.parametrize(("height", "density"), [(1, 0.3), (5, 0.8), (17, 0.55), (30, 1.0)])
def test_uniform_block(height, density):
    rho = _block(30, height, density)
    assert bulk_density(MONO, rho) == pytest.approx(density, rel=1e-14)
    assert bottom_density(MONO, rho) == pytest.approx(density)
    expected_energy = density * height * (height - 1) / 2
    assert energy(MONO, rho) == pytest.approx(expected_energy, rel=1e-14, abs=1e-14)
    assert centre_of_mass(MONO, rho)[0] == pytest.approx((height - 1) / 2, abs=1e-14)
    assert mass(MONO, rho)[0] == pytest.approx(density * height, rel=1e-14)
    n = min(height, 10)
    assert lowest_planes_density(MONO, rho, n=n) == pytest.approx(density)
    if height < 30:
        assert lowest_planes_density(MONO, rho, n=height + 1) < density


def test_bulk_density_of_a_block_floating_above_the_floor_is_lower():
    """rho_bulk = M/(2<k>+1) counts the empty planes below as part of the packing height."""
    rho = np.zeros((1, 20))
    rho[0, 4:8] = 0.8
    assert bulk_density(Model.monodisperse(20, 0.5), rho) == pytest.approx(0.8 * 4 / (2 * 5.5 + 1))


def test_energy_and_centre_of_mass_hand_values():
    model = Model.monodisperse(4, 0.5)
    rho = np.array([[0.5, 0.25, 0.0, 0.125]])
    assert energy(model, rho) == pytest.approx(0.25 + 3 * 0.125)
    assert centre_of_mass(model, rho)[0] == pytest.approx((0.25 + 0.375) / 0.875)
    assert lowest_planes_density(model, rho, n=2) == pytest.approx(0.375)
    assert bottom_density(model, rho) == 0.5
    assert energy(model, rho[0]) == pytest.approx(energy(model, rho))  # 1-D: one species


def test_bidisperse_observables_count_grains_or_volume():
    alpha = 2.0
    model = Model.bidisperse(3, 0.5, alpha)
    rho = np.array([[0.4, 0.2, 0.0], [0.1, 0.2, 0.3]])
    np.testing.assert_allclose(mass(model, rho), [0.6, 0.6])
    assert energy(model, rho) == pytest.approx(0.2 + 0.2 + 2 * 0.3)  # grains, not volume
    np.testing.assert_allclose(centre_of_mass(model, rho), [0.2 / 0.6, (0.2 + 0.6) / 0.6])
    # the density observables are occupied volume: big grains fill alpha sites
    assert bottom_density(model, rho) == pytest.approx(0.4 + alpha * 0.1)
    assert lowest_planes_density(model, rho, n=2) == pytest.approx((0.6 + 0.6) / 2)
    volume = np.array([0.6, 0.6, 0.6])
    assert bulk_density(model, rho) == pytest.approx(volume.sum() / (2 * 1.0 + 1))
    # the sizes come from the model: alpha = 3 weighs the same grains differently
    assert bottom_density(Model.bidisperse(3, 0.5, 3.0), rho) == pytest.approx(0.4 + 3 * 0.1)


def test_observables_broadcast_over_a_trajectory():
    model = Model.bidisperse(30, 0.5)
    rho0 = np.zeros((2, 30))
    rho0[:, :6] = [[0.3], [0.15]]
    traj = solve_master(model, rho0, [0.0, 1.0, 10.0, 100.0])
    d = traj.density
    assert mass(model, d).shape == (4, 2)
    assert energy(model, d).shape == (4,)
    assert centre_of_mass(model, d).shape == (4, 2)
    assert bulk_density(model, d).shape == (4,)
    assert lowest_planes_density(model, d, n=3).shape == (4,)
    assert segregation_index(model, d).shape == (4,)
    for j in range(4):
        assert energy(model, d)[j] == pytest.approx(energy(model, d[j]))
        np.testing.assert_allclose(centre_of_mass(model, d)[j], centre_of_mass(model, d[j]))
    np.testing.assert_allclose(mass(model, d), np.broadcast_to(rho0.sum(-1), (4, 2)), rtol=1e-12)
    # a Trajectory reads as its density
    np.testing.assert_array_equal(bulk_density(model, traj), bulk_density(model, d))
    np.testing.assert_array_equal(kinetic.free_energy(model, traj), kinetic.free_energy(model, d))


# --------------------------------------------------------------------------- shapes (issue 13)
def test_a_stack_of_one_species_profiles_is_refused_not_misread(rng):
    """Five one-species profiles stacked as (5, 40): was read as five species, summed into
    one 'bulk density' of 2.70; now every observable refuses it and names the shape."""
    model = Model.monodisperse(40, 0.5)
    stack = rng.uniform(0.3, 0.7, (5, 40))
    functions = (
        mass, energy, centre_of_mass, bottom_density, bulk_density, lowest_planes_density,
        kinetic.free_energy, kinetic.free_energy_rate, kinetic.entropy_slope,
    )  # fmt: skip
    for function in functions:
        with pytest.raises(ValueError, match=r"\(5, 40\).*\(5, 1, 40\)") as info:
            function(model, stack)
        assert "(..., n_species, n_planes) = (..., 1, 40)" in str(info.value), function
    # with its species axis the stack reads as five profiles, each as on its own
    bulk = bulk_density(model, stack[:, None, :])
    assert bulk.shape == (5,)
    for j in range(5):
        assert bulk[j] == pytest.approx(bulk_density(model, stack[j]), rel=1e-14)
        assert 0.3 < bulk[j] < 0.7


@pytest.mark.parametrize(
    ("model", "shape"),
    [
        (Model.monodisperse(40, 0.5), (2, 40)),  # a bidisperse profile, read with a mono model
        (Model.monodisperse(40, 0.5), (41,)),
        (Model.monodisperse(40, 0.5), (3, 1, 41)),
        (Model.bidisperse(40, 0.5), (40,)),
        (Model.bidisperse(40, 0.5), (1, 40)),
        (Model.bidisperse(40, 0.5), (3, 40)),
        (Model.bidisperse(40, 0.5), (6, 1, 40)),
    ],
)
def test_shapes_that_do_not_match_the_model_raise(model, shape):
    s, k = model.n_species, model.n_planes
    for function in (mass, energy, bulk_density, kinetic.free_energy):
        with pytest.raises(ValueError, match=rf"^density must have shape .*\(\.\.\., {s}, {k}\)"):
            function(model, np.full(shape, 0.1))


def test_a_trajectory_of_another_model_is_refused():
    mono = Model.monodisperse(20, 0.5, alpha=1.0)
    traj = solve_master(mono, _block(20, 8, 0.5), [1.0])
    with pytest.raises(ValueError, match=r"alpha: 1\.0 vs 2\.0"):
        bulk_density(Model.monodisperse(20, 0.5, alpha=2.0), traj)
    with pytest.raises(ValueError, match=r"shape \(n_times, n_species, n_planes\)"):
        bulk_density(Model.monodisperse(21, 0.5), traj)
    renamed = Trajectory(traj.times, traj.density, ("sand",))
    with pytest.raises(ValueError, match=r"species \('sand',\) differ"):
        bulk_density(mono, renamed)
    # another x is allowed (F of a protocol run at the x one asks for)
    assert np.isfinite(kinetic.free_energy(mono.with_x(0.2), traj)).all()


# --------------------------------------------------------------------------- segregation
def test_segregation_index_sign_and_bounds():
    model = Model.bidisperse(4, 0.5)
    small_low = np.array([[0.5, 0.5, 0.0, 0.0], [0.0, 0.0, 0.2, 0.2]])
    assert segregation_index(model, small_low) > 0
    big_low = small_low[::-1]
    assert segregation_index(model, big_low) < 0
    assert segregation_index(model, big_low) == pytest.approx(-segregation_index(model, small_low))
    mixed = np.array([[0.3, 0.2, 0.1, 0.0], [0.15, 0.1, 0.05, 0.0]])
    assert segregation_index(model, mixed) == pytest.approx(0.0, abs=1e-15)
    # (<k>_b - <k>_s) / (<k>_b + <k>_s + 1): here <k>_s = 0.5, <k>_b = 2.5
    assert segregation_index(model, small_low) == pytest.approx(2.0 / 4.0)
    extreme = np.zeros((2, 1000))
    extreme[0, 0] = 1.0
    extreme[1, -1] = 0.5
    assert 0.99 < segregation_index(Model.bidisperse(1000, 0.5), extreme) < 1.0


def test_segregation_of_the_stationary_state_follows_relative_weight():
    """Big grains on top for equal x; heavier big grains (x_big << x) sink."""
    up_model = Model.bidisperse(40, 0.5, 2.0)
    up = stationary_profile(up_model, (3.0, 1.0))
    assert segregation_index(up_model, up) > 0.2
    sink_model = Model.bidisperse(40, 0.5, 2.0, x_big=0.1)
    sink = stationary_profile(sink_model, (3.0, 1.0))
    assert segregation_index(sink_model, sink) < 0


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: segregation_index(MONO, np.zeros(30)), r"^segregation_index needs a two-species"),
        (lambda: lowest_planes_density(MONO, np.zeros((1, 30)), n=0), r"^n must"),
        (
            lambda: lowest_planes_density(MONO, np.zeros((1, 30)), n=31),
            r"^n must .*\[1, n_planes = 30\]",
        ),
        (lambda: lowest_planes_density(MONO, np.zeros((1, 30)), n=2.0), r"^n must be an integer"),
        (lambda: mass("model", np.zeros(30)), r"^model must be a kinetic.Model"),
    ],
)
def test_observables_refuse_bad_input(call, match):
    with pytest.raises(ValueError, match=match):
        call()


# --------------------------------------------------------------------------- Trajectory
def test_to_frame_layout_and_round_trip(rng):
    times = np.array([0.0, 0.5, 2.0])
    density = rng.uniform(0, 1, (3, 2, 4))
    traj = Trajectory(times, density, ("small", "big"))
    frame = traj.to_frame()
    assert list(frame.columns) == ["time", "plane", "species", "density"]
    assert len(frame) == 3 * 2 * 4
    assert frame["plane"].dtype.kind == "i"
    cube = frame.pivot_table(index=["time", "species"], columns="plane", values="density")
    for i, name in enumerate(("small", "big")):
        for j, t in enumerate(times):
            np.testing.assert_array_equal(cube.loc[(t, name)].to_numpy(), density[j, i])
    assert set(frame["species"]) == {"small", "big"}
    np.testing.assert_array_equal(traj.final, density[-1])
    assert traj.n_planes == 4 and traj.success


def test_to_frame_of_a_master_run():
    model = Model.monodisperse(15, 0.5, 1.0)
    rho0 = np.zeros(15)
    rho0[:5] = 0.6
    traj = solve_master(model, rho0, [0.0, 1.0, 10.0])
    frame = traj.to_frame()
    assert len(frame) == 3 * 15
    rows = frame[(frame.time == 10.0) & (frame.species == "grain")].sort_values("plane")
    np.testing.assert_array_equal(rows["density"].to_numpy(), traj.density[2, 0])
    np.testing.assert_array_equal(rows["plane"].to_numpy(), np.arange(15))
    # mass per time from the frame equals the conserved mass
    per_time = frame.groupby("time")["density"].sum()
    np.testing.assert_allclose(per_time.to_numpy(), 3.0, rtol=1e-12)


def test_to_frame_with_sem_and_replicas(rng):
    times = np.array([1.0, 2.0])
    density = rng.uniform(0, 1, (2, 1, 3))
    sem = rng.uniform(0, 0.1, (2, 1, 3))
    replicas = rng.uniform(0, 1, (4, 2, 1, 3))
    traj = Trajectory(times, density, ("grain",), sem=sem, replicas=replicas)
    frame = traj.to_frame()
    assert list(frame.columns) == ["time", "plane", "species", "density", "sem"]
    np.testing.assert_array_equal(frame["sem"].to_numpy(), sem[:, 0, :].ravel())
    full = traj.to_frame(replicas=True)
    assert len(full) == 6 + 4 * 6
    assert set(full["replica"]) == {-1, 0, 1, 2, 3}
    third = full[full.replica == 2].sort_values(["time", "plane"])
    np.testing.assert_array_equal(third["density"].to_numpy(), replicas[2, :, 0, :].ravel())
    assert isinstance(full, pd.DataFrame)


def test_status_and_success():
    traj = Trajectory(np.array([1.0]), np.zeros((1, 1, 2)), ("grain",), status="failed: x")
    assert not traj.success
    assert kinetic.Trajectory(np.array([1.0]), np.zeros((1, 1, 2)), ("grain",)).success


@pytest.mark.parametrize(
    "function",
    [getattr(kinetic.observables, name) for name in kinetic.observables.__all__]
    + [getattr(kinetic.lyapunov, name) for name in kinetic.lyapunov.__all__],
    ids=lambda f: f.__name__,
)
def test_every_observable_documents_its_model_and_density(function):
    doc = function.__doc__
    assert "{parameters}" not in doc
    assert "    model : Model\n    density : array_like or Trajectory\n" in doc
