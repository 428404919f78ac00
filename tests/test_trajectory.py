"""Trajectory.observables: one tidy frame of every observable per time (and replica)."""

import numpy as np
import pandas as pd
import pytest
from helpers import general_model, loose

import kinetic
from kinetic import Model, Trajectory, simulate_kmc, solve_master

MONO_COLUMNS = [
    "time",
    "mass_grain",
    "energy",
    "centre_of_mass_grain",
    "bottom_density",
    "lowest_planes_density",
    "bulk_density",
    "free_energy",
]


def _master(model, rho0, times):
    """The master equation with the lid as part of the model (small columns)."""
    return solve_master(model, rho0, times, top_tolerance=1.0)


def _bidisperse_start(n_planes, filled):
    rho = np.zeros((2, n_planes))
    rho[0, :filled], rho[1, :filled] = 0.3, 0.15
    return rho


def test_frame_of_a_master_run_holds_every_observable_per_time():
    model = Model.monodisperse(20, 0.5)
    traj = _master(model, loose(20, 8), [0.0, 1.0, 10.0, 1e3])
    frame = traj.observables(model, lowest=3)
    assert list(frame.columns) == MONO_COLUMNS
    assert len(frame) == 4
    np.testing.assert_array_equal(frame["time"], traj.times)
    d = traj.density
    expected = {
        "mass_grain": kinetic.mass(model, d)[:, 0],
        "energy": kinetic.energy(model, d),
        "centre_of_mass_grain": kinetic.centre_of_mass(model, d)[:, 0],
        "bottom_density": kinetic.bottom_density(model, d),
        "lowest_planes_density": kinetic.lowest_planes_density(model, d, 3),
        "bulk_density": kinetic.bulk_density(model, d),
        "free_energy": kinetic.free_energy(model, d),
    }
    for name, values in expected.items():
        np.testing.assert_array_equal(frame[name].to_numpy(), values, err_msg=name)
    # hand values at t = 0: 0.5 on planes 0..7
    start = frame.iloc[0]
    assert start["mass_grain"] == pytest.approx(4.0)
    assert start["bulk_density"] == pytest.approx(0.5)
    assert start["centre_of_mass_grain"] == pytest.approx(3.5)
    assert start["energy"] == pytest.approx(0.5 * 28)
    # the model the metadata describes is rebuilt when none is passed
    pd.testing.assert_frame_equal(traj.observables(lowest=3), frame)
    assert traj.observables()["lowest_planes_density"].iloc[0] == pytest.approx(0.4)  # 10 planes


def test_bidisperse_frame_has_both_species_and_the_segregation_index():
    model = Model.bidisperse(20, 0.5, alpha=2.0)
    traj = _master(model, _bidisperse_start(20, 6), [0.0, 1e4])
    frame = traj.observables()
    assert list(frame.columns) == [
        "time", "mass_small", "mass_big", "energy", "centre_of_mass_small", "centre_of_mass_big",
        "bottom_density", "lowest_planes_density", "bulk_density", "segregation_index",
        "free_energy",
    ]  # fmt: skip
    np.testing.assert_allclose(frame["mass_small"], 1.8, rtol=1e-12)
    np.testing.assert_allclose(frame["mass_big"], 0.9, rtol=1e-12)
    # volume: 0.3 + 2 * 0.15 on planes 0..5
    assert frame["bottom_density"].iloc[0] == pytest.approx(0.6)
    assert frame["bulk_density"].iloc[0] == pytest.approx(0.6)
    assert frame["segregation_index"].iloc[0] == pytest.approx(0.0, abs=1e-15)
    assert frame["segregation_index"].iloc[-1] > 0  # big grains end on top
    np.testing.assert_array_equal(
        frame["segregation_index"], kinetic.segregation_index(model, traj.density)
    )


def test_kmc_frame_has_one_row_per_replica_and_time():
    model = Model.monodisperse(12, 0.5)
    kmc = simulate_kmc(model, loose(12, 5), [1.0, 5.0, 20.0], capacity=50, replicas=4, seed=3)
    frame = kmc.observables()
    assert list(frame.columns) == [MONO_COLUMNS[0], "replica", *MONO_COLUMNS[1:]]
    assert len(frame) == 4 * 3
    for r in range(4):
        rows = frame[frame["replica"] == r]
        np.testing.assert_array_equal(rows["time"], kmc.times)
        np.testing.assert_array_equal(
            rows["bulk_density"], kinetic.bulk_density(model, kmc.replicas[r])
        )
        np.testing.assert_array_equal(
            rows["free_energy"], kinetic.free_energy(model, kmc.replicas[r])
        )
    # replicas differ once grains moved, so the rows are not copies of the mean
    assert frame.groupby("time")["bulk_density"].std().iloc[-1] > 0
    # ensemble means of an observable are averages of these rows
    mean = frame.groupby("time")["energy"].mean().to_numpy()
    np.testing.assert_allclose(mean, kinetic.energy(model, kmc.replicas).mean(axis=0))
    # replicas=False reads the ensemble-mean density instead
    of_mean = kmc.observables(replicas=False)
    assert "replica" not in of_mean and len(of_mean) == 3
    np.testing.assert_array_equal(of_mean["bulk_density"], kinetic.bulk_density(model, kmc))


def test_free_energy_is_nan_where_x_is_zero():
    model = Model.monodisperse(10, 0.0)
    frame = _master(model, loose(10, 4), [1.0, 2.0]).observables()
    assert frame["free_energy"].isna().all()
    assert frame["bulk_density"].notna().all()


def test_a_general_model_must_be_passed():
    model = general_model(12)
    computed = _master(model, loose(12, 4, 0.4), [1.0, 1e4])
    assert computed.model is model  # the solver's trajectory holds its model: nothing to pass
    np.testing.assert_array_equal(
        computed.observables()["free_energy"], kinetic.free_energy(model, computed.density)
    )
    traj = Trajectory.from_xarray(computed.to_xarray())  # a file records f and g by name only
    assert traj.model is None
    with pytest.raises(ValueError, match=r"^model: pass the model .* a general model"):
        traj.observables()
    frame = traj.observables(model)
    np.testing.assert_array_equal(frame["free_energy"], kinetic.free_energy(model, traj.density))
    bare = Trajectory(traj.times, traj.density, traj.species)
    with pytest.raises(ValueError, match=r"describes no model"):
        bare.observables()


def test_a_model_that_does_not_match_the_trajectory_is_refused():
    model = Model.monodisperse(15, 0.5, alpha=1.0)
    traj = _master(model, loose(15, 5), [1.0])
    with pytest.raises(ValueError, match=r"\(n_times, 1, 16\)"):
        traj.observables(Model.monodisperse(16, 0.5))
    with pytest.raises(ValueError, match=r"alpha: 1\.0 vs 0\.5"):
        traj.observables(Model.monodisperse(15, 0.5, alpha=0.5))
    with pytest.raises(ValueError, match=r"\(n_times, 2, 15\)"):
        traj.observables(Model.bidisperse(15, 0.5))
    with pytest.raises(ValueError, match=r"^n must .*\[1, n_planes = 15\]"):
        traj.observables(lowest=16)
    # F at another x is a legitimate question (a protocol run, or a quench)
    other = traj.observables(model.with_x(0.25))
    assert other["free_energy"].iloc[0] != traj.observables()["free_energy"].iloc[0]
    assert other["bulk_density"].iloc[0] == traj.observables()["bulk_density"].iloc[0]


def test_repr_is_short_and_says_what_the_result_is():
    """print(traj) gives solver, model, shapes, status and time range, not the arrays."""
    import kinetic

    model = kinetic.Model.monodisperse(12, 0.3)
    rho = np.zeros(12)
    rho[:6] = 0.5
    run = kinetic.simulate_kmc(model, rho, np.logspace(0, 3, 40), capacity=50, replicas=3, seed=2)
    text = repr(run)
    assert len(text) < 400 and text.count("\n") <= 4
    expected = ["'kmc'", "monodisperse(n_planes=12, x=0.3", "density (40, 1, 12)"]
    expected += ["replicas (3, 40, 1, 12)", "t = 1 .. 1e+03", "observed 40/40", "'success'"]
    for part in expected:
        assert part in text, part
    stopped = Trajectory(np.array([1.0, 2.0]), np.full((2, 1, 3), np.nan), ("grain",),
                         status="budget ran out", status_code=Trajectory.STATUS_BUDGET)  # fmt: skip
    assert "observed 0/2" in repr(stopped) and "(code 1)" in repr(stopped)


def test_the_compaction_fits_are_exported_at_the_top_level():
    import kinetic
    from kinetic import fits

    for name in fits.__all__:
        assert getattr(kinetic, name) is getattr(fits, name)
        assert name in kinetic.__all__


# ------------------------------------------------------------------ the typed status
def test_status_is_an_enum_and_its_text_is_derived():
    from kinetic import Status

    made = Trajectory(np.arange(3.0), np.zeros((3, 1, 2)), ("g",), status_code=1)
    assert made.status_code is Status.BUDGET and made.status_code == 1
    assert made.status == "budget" and not made.success
    assert Trajectory.STATUS_BUDGET is Status.BUDGET
    plain = Trajectory(np.arange(3.0), np.zeros((3, 1, 2)), ("g",))
    assert plain.status == "success" and plain.status_code is Status.SUCCESS
    message = Trajectory(np.arange(3.0), np.zeros((3, 1, 2)), ("g",), "diverged")
    assert message.status_code is Status.FAILED
    with pytest.raises(ValueError, match=r"status_code must be one of 0 \(SUCCESS\)"):
        Trajectory(np.arange(3.0), np.zeros((3, 1, 2)), ("g",), status_code=7)
    with pytest.raises(ValueError, match="does not match"):
        Trajectory(np.arange(3.0), np.zeros((3, 1, 2)), ("g",), "success", status_code=3)


def test_observed_is_stored_and_checked():
    rows = np.zeros((4, 1, 2))
    rows[2:] = np.nan
    counted = Trajectory(np.arange(4.0), rows, ("g",), "stopped", status_code=1)
    assert counted.observed == 2  # counted once from the NaN rows
    given = Trajectory(np.arange(4.0), rows, ("g",), "stopped", status_code=1, observed=1)
    assert given.observed == 1  # what the solver recorded wins
    with pytest.raises(ValueError, match=r"observed must be in \[0, 4\]"):
        Trajectory(np.arange(4.0), rows, ("g",), "stopped", status_code=1, observed=5)
    with pytest.raises(ValueError, match="a successful run observed every time"):
        Trajectory(np.arange(4.0), np.zeros((4, 1, 2)), ("g",), observed=3)


def test_a_trajectory_pickled_before_status_and_observed_were_typed_loads():
    import pickle

    from kinetic import Status

    new = Trajectory(np.arange(3.0), np.zeros((3, 1, 2)), ("g",), "stopped", status_code=1)
    assert pickle.loads(pickle.dumps(new)).status_code is Status.BUDGET
    old = object.__new__(Trajectory)
    state = dict(vars(new))
    del state["observed"]
    state["status_code"] = 1  # a plain int, as earlier versions stored it
    old.__setstate__(state)
    assert old.observed == 3 and old.status_code is Status.BUDGET
