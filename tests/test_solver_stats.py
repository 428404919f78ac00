"""The typed result contract (issue 22, parts 3 and 6): each solver's ``stats`` is a
documented frozen dataclass that also reads as a mapping, and a Trajectory holds (and pickles)
its model."""

from __future__ import annotations

import dataclasses
import pickle

import numpy as np
import pytest
from helpers import loose

import kinetic
from kinetic import (
    BondScaling,
    ContinuumStats,
    KMCStats,
    LinearNoise,
    LinearNoiseStats,
    MasterStats,
    Model,
    Trajectory,
    continuum_on_planes,
    linear_noise,
    linear_noise_stationary,
    simulate_kmc,
    solve_continuum,
    solve_master,
)
from kinetic import scaling_error as scaling_error_module

MONO = Model.monodisperse(8, 0.5, alpha=1.0)
RHO = loose(8, 4)


def _f(r):
    return r


def _g(u):
    return (1.0 - u) ** 2


@pytest.fixture(scope="module")
def runs():
    pde = solve_continuum(MONO, RHO, np.array([0.0, 0.5]), eps=0.5, n_cells=8)
    return {
        "kmc": simulate_kmc(MONO, RHO, [0.5, 1.0], capacity=10, replicas=2, seed=1),
        "accelerated": simulate_kmc(
            MONO, RHO, [0.5, 1.0], capacity=10, replicas=2, seed=1, acceleration=BondScaling()
        ),
        "master": solve_master(MONO, RHO, [0.0, 0.5], top_tolerance=1.0),
        "continuum": pde,
        "continuum_on_planes": continuum_on_planes(MONO, pde),
    }


TYPES = {
    "kmc": KMCStats,
    "accelerated": KMCStats,
    "master": MasterStats,
    "continuum": ContinuumStats,
    "continuum_on_planes": ContinuumStats,
}


@pytest.mark.parametrize("name", sorted(TYPES))
def test_each_solver_returns_its_documented_stats_type(runs, name):
    run = runs[name]
    stats = run.stats
    assert type(stats) is TYPES[name]
    assert run.model is MONO  # the trajectory holds the model it was computed with
    for key in stats:  # attribute and key access agree; every key is a documented field
        assert getattr(stats, key) is stats[key]
        assert f"{key} :" in type(stats).__doc__, key
    with pytest.raises(dataclasses.FrozenInstanceError):
        stats.wall_time = 0.0
    with pytest.raises(TypeError):
        stats["wall_time"] = 0.0  # read-only mapping
    with pytest.raises(KeyError):
        stats["no_such_key"]


def test_an_exact_kmc_run_has_no_acceleration_keys_an_accelerated_one_has_them_all(runs):
    exact, accelerated = runs["kmc"].stats, runs["accelerated"].stats
    optional = [f.name for f in dataclasses.fields(KMCStats) if f.metadata.get("optional")]
    assert not exact.accelerated and not set(optional) & set(exact)
    assert exact.bond_factors is None
    assert accelerated.accelerated and list(accelerated) == [
        f.name for f in dataclasses.fields(KMCStats)
    ]
    assert accelerated.bond_factors.shape == (2, MONO.n_planes - 1)
    # every observable the scaling-error estimate reports has its field
    for name in scaling_error_module.OBSERVABLES:
        assert f"scaling_error_{name}" in accelerated


def test_a_plain_mapping_of_a_solvers_keys_becomes_its_type_and_others_stay_as_they_are(runs):
    run = runs["master"]
    plain = dict(run.stats)
    again = Trajectory(run.times, run.density, run.species, metadata=run.metadata, stats=plain)
    assert type(again.stats) is MasterStats and again.stats == run.stats
    odd = Trajectory(run.times, run.density, run.species, metadata=run.metadata, stats={"steps": 3})
    assert odd.stats == {"steps": 3}  # a hand-made (or older) record is kept, not refused
    with pytest.raises(ValueError, match=r"missing \['clipped'.*unknown \['extra'\]"):
        MasterStats.from_mapping({**{k: v for k, v in plain.items() if k != "clipped"},
                                  "extra": 1})  # fmt: skip


def test_a_kmc_runs_stats_hold_its_capacity_and_replicas(runs):
    for name in ("kmc", "accelerated"):
        stats = runs[name].stats
        assert (stats.capacity, stats.replicas) == (10, 2)
        assert stats.replicas == runs[name].replicas.shape[0] == len(stats.replicas_observed)


def test_stats_print_their_arrays_by_shape(runs):
    text = repr(runs["accelerated"].stats)
    assert text.startswith("KMCStats(events=")
    assert f"bond_factors=<array (2, {MONO.n_planes - 1})>" in text and "array([" not in text
    assert "stages=" in text and "stages=" not in repr(runs["kmc"].stats)  # keys, not fields


def test_stats_compare_by_value_nan_equal_to_nan(runs):
    stats = runs["accelerated"].stats
    copy = dataclasses.replace(stats, scaling_min=stats.scaling_min.copy())
    assert copy == stats
    changed = stats.scaling_min.copy()
    changed[0] += 1.0
    assert dataclasses.replace(stats, scaling_min=changed) != stats
    assert dataclasses.replace(stats, events_per_second=float("nan")) == dataclasses.replace(
        stats, events_per_second=float("nan")
    )


@pytest.mark.parametrize(
    "model",
    [MONO, Model.bidisperse(6, 0.4, alpha=2.0, x_big=0.3), Model.general(6, 0.5, _f, _g)],
    ids=["monodisperse", "bidisperse", "general"],
)
def test_a_model_pickles_also_after_its_entropy_was_cached(model):
    rho = np.full((model.n_species, model.n_planes), 0.1)
    entropy = model.entropy(rho)  # caches the entropy callable
    back = pickle.loads(pickle.dumps(model))
    assert back.describe() == model.describe()
    assert type(back.parameters) is type(model.parameters)
    np.testing.assert_array_equal(back.entropy(rho), entropy)
    np.testing.assert_array_equal(back.rate_of_change(rho), model.rate_of_change(rho))


def test_a_trajectory_pickles_with_its_model_and_stats(runs):
    run = runs["accelerated"]
    back = pickle.loads(pickle.dumps(run))
    assert back.model.describe() == run.model.describe()
    assert type(back.stats) is KMCStats and back.stats == run.stats
    np.testing.assert_array_equal(back.replicas, run.replicas)


def test_a_trajectory_pickled_before_it_held_its_model_loads_with_it_rebuilt(runs):
    run = runs["kmc"]
    state = dict(run.__dict__)
    del state["model"]
    # free keys, as before the typed stats, and before they held capacity and replicas
    state["stats"] = {k: v for k, v in run.stats.items() if k not in ("capacity", "replicas")}
    old = Trajectory.__new__(Trajectory)
    old.__setstate__(state)
    assert old.model.describe() == MONO.describe()
    assert type(old.stats) is KMCStats and old.stats == run.stats
    pd_frame = old.observables(lowest=4)  # the rebuilt model serves the observables
    assert pd_frame.shape[0] == run.replicas.shape[0] * run.times.size


def test_a_general_models_trajectory_uses_its_model_and_a_file_asks_for_it(tmp_path):
    model = Model.general(6, 0.5, _f, _g)
    run = solve_master(model, np.full(6, 0.4), [0.0, 0.5], top_tolerance=1.0)
    assert run.model is model
    assert kinetic.load_model(run) is model
    back = kinetic.load(kinetic.save(run, tmp_path / "general.nc"))
    assert back.model is None and type(back.stats) is MasterStats
    rebuilt = kinetic.load_model(back, functions={"f": _f, "g": _g})
    assert rebuilt.describe() == model.describe()


def test_a_trajectory_refuses_a_model_that_is_not_one(runs):
    run = runs["master"]
    with pytest.raises(ValueError, match=r"model must be a kinetic\.Model or None"):
        Trajectory(run.times, run.density, run.species, model=MONO.describe())


# ---------------------------------------------------------------------------- linear noise
@pytest.fixture(scope="module")
def expansions():
    return {
        "linear_noise": linear_noise(MONO, RHO, [0.5, 2.0], capacity=40),
        "stationary": linear_noise_stationary(MONO, 4.0, capacity=40),
    }


def test_linear_noise_returns_its_documented_stats_type(expansions):
    run, stationary = expansions["linear_noise"], expansions["stationary"]
    for theory in (run, stationary):
        stats = theory.stats
        assert type(stats) is LinearNoiseStats
        for key in stats:
            assert getattr(stats, key) is stats[key]
            assert f"{key} :" in LinearNoiseStats.__doc__, key
        assert 2 <= stats.planes_kept <= MONO.n_planes
    every = [f.name for f in dataclasses.fields(LinearNoiseStats)]
    assert list(run.stats) == every  # a time-dependent run fills every field
    assert list(stationary.stats) == ["planes_kept"] and stationary.stats.steps is None
    lo, hi = run.stats.planes_stepped
    assert lo <= hi <= run.stats.planes_kept
    kinds = run.stats.eigen_steps + run.stats.propagator_steps + run.stats.rk4_steps
    assert run.stats.steps == kinds > 0 and run.stats.wall_time > 0.0


@pytest.mark.parametrize("name", ["linear_noise", "stationary"])
def test_linear_noise_stats_round_trip_through_xarray_a_file_and_a_pickle(
    expansions, name, tmp_path
):
    theory = expansions[name]
    for back in (
        LinearNoise.from_xarray(theory.to_xarray()),
        kinetic.load(kinetic.save(theory, tmp_path / f"{name}.nc")),
        pickle.loads(pickle.dumps(theory)),
    ):
        assert type(back.stats) is LinearNoiseStats and back.stats == theory.stats


def test_linear_noise_stats_of_an_earlier_version_become_typed_and_odd_ones_stay(expansions):
    theory = expansions["linear_noise"]
    plain = dataclasses.replace(theory, stats=dict(theory.stats))  # a file of an earlier version
    assert type(plain.stats) is LinearNoiseStats and plain.stats == theory.stats
    odd = dataclasses.replace(theory, stats={"steps": 3})  # no planes_kept: not the type's keys
    assert odd.stats == {"steps": 3}
