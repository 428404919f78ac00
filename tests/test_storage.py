"""Results as labelled data and files (issue 21, parts 1-2): ``to_xarray``/``from_xarray``,
``kinetic.save``/``kinetic.load`` bit for bit for every solver, and ``kinetic.load_model``."""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping

import numpy as np
import pytest
import xarray as xr

import kinetic
from kinetic import (
    BondScaling,
    LinearNoise,
    Model,
    StationaryLaw,
    Trajectory,
    continuum_on_planes,
    linear_noise,
    linear_noise_stationary,
    simulate_kmc,
    solve_continuum,
    solve_master,
    stationary_law,
)

MONO = Model.monodisperse(8, 0.5, alpha=1.0)
BI = Model.bidisperse(6, 0.4, alpha=2.0, x_big=0.3)
RHO = np.full(8, 0.5)


def _f(r):
    return r**2


def _g(u):
    return (1.0 - u) ** 2


def _general():
    return Model.general(6, 0.5, _f, _g)


def assert_identical(a, b, where="result"):
    """Same type, same values bit for bit (arrays: dtype, shape and bytes; NaN included)."""
    if isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray), where
        assert a.dtype == b.dtype and a.shape == b.shape, (where, a.dtype, b.dtype)
        assert a.tobytes() == b.tobytes(), where
    elif isinstance(a, Mapping):
        assert isinstance(b, Mapping) and list(a) == list(b), (where, list(a), list(b))
        for key in a:
            assert_identical(a[key], b[key], f"{where}[{key!r}]")
    elif isinstance(a, list | tuple):
        assert type(a) is type(b) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_identical(x, y, f"{where}[{i}]")
    elif isinstance(a, float) and math.isnan(a):
        assert type(b) is type(a) and math.isnan(b), where
    else:
        assert type(a) is type(b) and a == b, (where, a, b)


def assert_same_result(a, b):
    assert type(a) is type(b)
    for name in a.__dataclass_fields__:
        if name == "model":
            assert_same_model(a.model, b.model)
        else:
            if name == "stats":  # a solver's typed statistics come back as that type
                assert type(b.stats) is type(a.stats), (type(a.stats), type(b.stats))
            assert_identical(getattr(a, name), getattr(b, name), name)


def assert_same_model(a, b):
    """A Model compares by identity: the same description, or None for a general model read
    back from a file (its user functions are recorded by name; load_model rebuilds it)."""
    if a is None or a.kind == "general":
        assert b is None, b
    else:
        assert type(b) is Model and b.describe() == a.describe(), b


@pytest.fixture(scope="module")
def kmc_run():
    """KMC with tracers and bond scaling (every optional part of a Trajectory)."""
    return simulate_kmc(
        MONO,
        RHO,
        [0.5, 1.0, 2.0],
        capacity=20,
        replicas=3,
        seed=1,
        track_grains=True,
        acceleration=BondScaling(),
    )


@pytest.fixture(scope="module")
def stopped_run():
    """A budget stop on the way to t = 1e9 (hours of events): the last row (and any other the
    budget did not reach on a busy machine) is NaN, status code STATUS_BUDGET."""
    simulate_kmc(MONO, RHO, [0.1], capacity=8, seed=0)  # compile outside the budget
    run = simulate_kmc(
        MONO, RHO, [0.5, 1.0, 1e9], capacity=50, replicas=2, seed=3, max_wall_time=1.0
    )
    assert run.status_code == Trajectory.STATUS_BUDGET and run.observed < 3
    return run


def _continuum():
    return solve_continuum(MONO, RHO, np.array([0.0, 0.5, 2.0]), eps=0.5, n_cells=8)


BUILDERS = {
    "master": lambda: solve_master(MONO, RHO, [0.0, 0.5, 2.0], top_tolerance=1.0),
    "master_bidisperse": lambda: solve_master(
        BI, np.full((2, 6), 0.2), [0.0, 0.5, 2.0], top_tolerance=1.0
    ),
    "master_general": lambda: solve_master(
        _general(), np.full(6, 0.4), [0.0, 0.5, 2.0], top_tolerance=1.0
    ),
    "continuum": _continuum,
    "continuum_on_planes": lambda: continuum_on_planes(MONO, _continuum()),
    "kmc_bidisperse": lambda: simulate_kmc(
        BI,
        np.full((2, 6), 0.2),
        [0.5, 1.0],
        capacity=10,
        replicas=2,
        seed=np.random.SeedSequence(5),
    ),
    "linear_noise": lambda: linear_noise(MONO, RHO, [0.0, 0.5, 2.0], capacity=40),
    "linear_noise_stationary": lambda: linear_noise_stationary(BI, (0.6, 0.3), capacity=40),
    "stationary_law": lambda: stationary_law(MONO, 30, capacity=10, occupancy=True),
    "stationary_law_grand": lambda: stationary_law(MONO, 30, capacity=10, ensemble="grand"),
}


class _Results(dict):
    """Each result computed once, when a test first asks for it."""

    def __missing__(self, name):
        self[name] = BUILDERS[name]()
        return self[name]


RESULTS = _Results()


@pytest.mark.parametrize("name", sorted(BUILDERS))
def test_every_solver_round_trips_through_a_file_bit_for_bit(tmp_path, name):
    result = RESULTS[name]
    path = kinetic.save(result, tmp_path / f"{name}.nc")
    assert_same_result(result, kinetic.load(path))
    assert_same_result(result, kinetic.labelled.from_xarray(kinetic.labelled.to_xarray(result)))


@pytest.mark.parametrize("which", ["kmc_run", "stopped_run"])
def test_kmc_runs_round_trip_with_replicas_tracers_factors_and_nan_rows(tmp_path, request, which):
    run = request.getfixturevalue(which)
    back = kinetic.load(kinetic.save(run, tmp_path / "run.nc"))
    assert_same_result(run, back)
    assert back.status_code == run.status_code and back.observed == run.observed
    if which == "stopped_run":
        reached = back.observed
        assert np.isnan(back.density[reached:]).all() and np.isnan(back.replicas[:, reached:]).all()
        assert np.isfinite(back.density[:reached]).all() and np.isfinite(back.sem[:reached]).all()
    # the same object also through the Trajectory methods
    assert_same_result(run, Trajectory.from_xarray(run.to_xarray()))


def test_trajectory_dataset_is_labelled(kmc_run):
    ds = kmc_run.to_xarray()
    assert dict(ds.sizes) == {"time": 3, "species": 1, "plane": 8, "replica": 3, "bond": 7}
    np.testing.assert_array_equal(ds["time"].values, kmc_run.times)
    assert list(ds["species"].values) == ["grain"]
    np.testing.assert_array_equal(ds["plane"].values, np.arange(8))
    assert ds["density"].dims == ("time", "species", "plane")
    assert ds["replicas"].dims == ("replica", "time", "species", "plane")
    assert ds["msd"].dims == ("time", "species")
    assert ds["bond_factors"].dims == ("time", "bond")
    np.testing.assert_array_equal(ds["bond_factors"].values, kmc_run.stats["bond_factors"])
    for name in ("density", "sem", "replicas", "msd", "mean_height", "time", "plane"):
        assert ds[name].attrs.get("units"), name
    attrs = ds.attrs
    assert attrs["solver"] == "kmc" and attrs["status"] == "success" and attrs["status_code"] == 0
    assert attrs["seed"] == 1 and attrs["kinetic_version"] == kinetic.__version__
    assert '"kind": "monodisperse"' in attrs["model"] and '"capacity": 20' in attrs["settings"]
    # selecting by label works as a user of xarray expects
    mean = ds["replicas"].mean("replica").sel(time=1.0, plane=0)
    np.testing.assert_array_equal(mean.values, kmc_run.density[1, :, 0])


def test_continuum_dataset_is_indexed_by_position():
    pde = RESULTS["continuum"]
    ds = pde.to_xarray()
    assert ds["density"].dims == ("time", "species", "X")
    np.testing.assert_array_equal(ds["X"].values, pde.coordinates)
    np.testing.assert_array_equal(ds["plane"].values, np.arange(pde.n_planes))
    got = ds["density"].sel(X=pde.coordinates[3]).isel(time=-1, species=0)
    assert float(got) == pde.density[-1, 0, 3]


def test_linear_noise_covariance_is_labelled_by_both_planes():
    theory = RESULTS["linear_noise"]
    ds = kinetic.labelled.to_xarray(theory)
    cov = ds["covariance"].isel(time=-1).sel(species="grain", species_2="grain")
    k, n = 3, theory.mean_field.shape[-1]
    assert float(cov.sel(plane=k, plane_2=k + 1)) == theory.covariance[-1, k, k + 1]
    np.testing.assert_array_equal(np.diagonal(cov.values), theory.var[-1, 0])
    assert n == ds.sizes["plane_2"]


def test_a_written_file_is_plain_netcdf_any_reader_opens(tmp_path, kmc_run):
    path = kinetic.save(kmc_run, tmp_path / "run.nc")
    with xr.open_dataset(path, engine="h5netcdf") as ds:
        np.testing.assert_array_equal(ds["replicas"].values, kmc_run.replicas)
    with open(path, "rb") as handle:
        assert handle.read(8) == b"\x89HDF\r\n\x1a\n"  # netCDF-4 is HDF5


def test_save_is_atomic_a_failed_write_keeps_the_old_file(tmp_path, monkeypatch, kmc_run):
    path = kinetic.save(kmc_run, tmp_path / "run.nc")
    before = path.read_bytes()

    def broken(self, *args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(xr.Dataset, "to_netcdf", broken)
    with pytest.raises(OSError, match="disk full"):
        kinetic.save(RESULTS["master"], path)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.nc"]  # no temporary left


def test_bad_input_names_the_parameter(tmp_path):
    with pytest.raises(ValueError, match=r"result must be a kinetic\.Trajectory"):
        kinetic.save(np.zeros(3), tmp_path / "x.nc")
    with pytest.raises(ValueError, match="path: no file"):
        kinetic.load(tmp_path / "missing.nc")
    (tmp_path / "text.nc").write_text("not netCDF")
    with pytest.raises(ValueError, match="is not a netCDF-4 file"):
        kinetic.load(tmp_path / "text.nc")
    other = xr.Dataset({"a": ("x", np.arange(3.0))})
    other.to_netcdf(tmp_path / "other.nc", engine="h5netcdf")
    with pytest.raises(ValueError, match="kinetic_type"):
        kinetic.load(tmp_path / "other.nc")
    with pytest.raises(ValueError, match=r"holds a StationaryLaw \(Trajectory\.from_xarray"):
        Trajectory.from_xarray(RESULTS["stationary_law"].to_xarray())
    with pytest.raises(ValueError, match=r"dataset must be an xarray\.Dataset"):
        Trajectory.from_xarray({"density": 1})
    bad = Trajectory(np.zeros(1), np.zeros((1, 1, 2)), ("a",), metadata={"x": object()})
    with pytest.raises(ValueError, match="metadata 'x'"):
        kinetic.save(bad, tmp_path / "bad.nc")


def test_metadata_and_stats_keep_their_types(tmp_path):
    """Tuples, NumPy scalars, int and bool arrays, nested dicts, None and NaN come back as
    they were (not as lists, floats or float arrays)."""
    metadata = {
        "solver": "hand",
        "pair": (1, 2.5),
        "none": None,
        "nested": {"a": [1, {"b": 2}]},
        "ints": np.arange(3),
        "nan": float("nan"),
        "inf": -np.inf,
        3: "int key",
    }
    stats = {
        "count": np.int32(7),
        "ratio": np.float64(0.25),
        "flags": np.array([True, False]),
        "per_time": np.array([1.0, np.nan]),
        "deep": {"x": np.ones((2, 2), np.int16)},
    }
    traj = Trajectory(
        np.array([0.0, 1.0]),
        np.full((2, 1, 3), np.nan),
        ("a",),
        "stopped",
        metadata,
        stats=stats,
        status_code=Trajectory.STATUS_FAILED,
    )
    back = kinetic.load(kinetic.save(traj, tmp_path / "t.nc"))
    assert_same_result(traj, back)
    assert type(back.stats["count"]) is np.int32 and back.stats["flags"].dtype == bool


def test_load_model_rebuilds_built_in_models_and_asks_for_user_functions(tmp_path):
    for name, model in (("master", MONO), ("master_bidisperse", BI)):
        path = kinetic.save(RESULTS[name], tmp_path / f"{name}.nc")
        rebuilt = kinetic.load_model(path)
        assert rebuilt.describe() == model.describe()
        np.testing.assert_array_equal(
            rebuilt.rate_of_change(RESULTS[name].final), model.rate_of_change(RESULTS[name].final)
        )
    path = kinetic.save(RESULTS["master_general"], tmp_path / "general.nc")
    with pytest.raises(ValueError, match=r"functions: .*f = '.*_f'.* pass them again"):
        kinetic.load_model(path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        rebuilt = kinetic.load_model(path, functions={"f": _f, "g": _g})
    assert rebuilt.describe() == _general().describe()
    with pytest.warns(UserWarning, match=r"functions\['g'\] differs"):
        kinetic.load_model(path, functions={"f": _f, "g": lambda u: 1.0 - u})
    with pytest.raises(ValueError, match="functions must have the keys"):
        kinetic.load_model(path, functions={"f": _f})
    hand = Model(4, MONO.species, "custom")
    with pytest.raises(ValueError, match="'custom' model cannot be rebuilt"):
        kinetic.load_model({**hand.describe()})


@pytest.mark.parametrize("name", ["linear_noise", "stationary_law"])
def test_results_of_theory_convert_through_their_own_methods(name):
    result = RESULTS[name]
    assert_same_result(result, type(result).from_xarray(result.to_xarray()))
    assert isinstance(result, LinearNoise | StationaryLaw)
