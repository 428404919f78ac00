"""The encoding of every result type as an :class:`xarray.Dataset`, and its decoding.

The layout is documented in :mod:`kinetic.labelled`, the public module.  This one imports no
result type (each decoder is given the class to build), so the result classes' own
``to_xarray``/``from_xarray`` methods can use it without an import cycle.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from ._version import __version__

if TYPE_CHECKING:
    import xarray as xr

    from .theory.exact_law import StationaryLaw
    from .theory.linear_noise import LinearNoise
    from .trajectory import Trajectory

#: the result types a Dataset can hold
KINDS = ("LinearNoise", "StationaryLaw", "Trajectory")

#: attribute naming the result type a Dataset holds
TYPE_ATTR = "kinetic_type"

_DENSITY_UNITS = "1"  # grains per site: the fraction of a plane's capacity filled
_DENSITY_NAME = "density: grains per site of the plane (fraction of its capacity)"
_TIME_NAME = "observation time"
#: the model's time unit (docs/physics.md)
_TIME_UNIT = "one move attempt per grain"


def check_kind(dataset: xr.Dataset, expect: str) -> None:
    """Raise ``ValueError`` unless ``dataset`` is an :class:`xarray.Dataset` made by the
    ``to_xarray`` of result type ``expect`` (its ``attrs["kinetic_type"]``)."""
    import xarray as xr

    if not isinstance(dataset, xr.Dataset):
        raise ValueError(f"dataset must be an xarray.Dataset, got {type(dataset).__name__}")
    kind = dataset.attrs.get(TYPE_ATTR)
    if kind not in KINDS:
        raise ValueError(
            f"dataset: attrs[{TYPE_ATTR!r}] must be one of {sorted(KINDS)} (a Dataset made by "
            f"kinetic.labelled.to_xarray or a result's to_xarray()), got {kind!r}"
        )
    if kind != expect:
        raise ValueError(
            f"dataset holds a {kind} ({expect}.from_xarray needs a Dataset made by "
            f"{expect}.to_xarray); read it with kinetic.labelled.from_xarray"
        )


# ---------------------------------------------------------------------------- Trajectory
def trajectory_to_xarray(traj: Trajectory) -> xr.Dataset:
    import xarray as xr

    density = np.asarray(traj.density)
    n_times, n_species, n_planes = density.shape
    metadata = dict(traj.metadata) if isinstance(traj.metadata, Mapping) else {}
    solver = metadata.get("solver")
    plane_dim = "plane" if traj.coordinates is None else "X"
    grid = ("time", "species", plane_dim)
    coords: dict[str, Any] = {
        "time": ("time", np.asarray(traj.times), _time_attrs(solver)),
        "species": (
            "species",
            np.array(list(traj.species), dtype=object),
            {
                "long_name": "grain species",
            },
        ),
        "plane": (
            plane_dim,
            np.arange(n_planes, dtype=np.int64),
            {
                "long_name": "plane k: its height above the floor (0 = bottom plane)",
                "units": "plane spacings",
            },
        ),
    }
    if traj.coordinates is not None:
        coords["X"] = (
            "X",
            np.asarray(traj.coordinates),
            {
                "long_name": "position X = eps k of the cell or plane centre (0 <= X <= height)",
                "units": "1",
            },
        )
    data: dict[str, Any] = {"density": (grid, density, _density_attrs(solver))}
    if traj.sem is not None:
        data["sem"] = (
            grid,
            np.asarray(traj.sem),
            {
                "long_name": "standard error of the ensemble mean density",
                "units": _DENSITY_UNITS,
            },
        )
    if traj.replicas is not None:
        data["replicas"] = (
            ("replica", *grid),
            np.asarray(traj.replicas),
            {
                "long_name": f"{_DENSITY_NAME}, per replica",
                "units": _DENSITY_UNITS,
            },
        )
    sizes = {"time": n_times, "species": n_species, plane_dim: n_planes}
    sizes["bond"] = n_planes - 1
    if traj.replicas is not None:
        sizes["replica"] = int(np.shape(traj.replicas)[0])
    arrays = _Arrays(data, sizes, plane_dim)
    tracers = None if traj.tracers is None else _encode(dict(traj.tracers), "", arrays, "tracer")
    stats = _encode(dict(traj.stats), "", arrays, "stats")
    meta = _encode(metadata, "metadata.", arrays, "metadata")
    attrs: dict[str, Any] = {
        TYPE_ATTR: "Trajectory",
        "title": f"kinetic {solver or 'solver'} result",
        "solver": str(solver) if solver is not None else "unknown",
        "status": traj.status,
        "status_code": int(traj.status_code),
        "observed": int(traj.observed),
    }
    if "model" in metadata:
        attrs["model"] = _json(_plain(metadata["model"]))
    attrs["settings"] = _json(_plain({k: v for k, v in metadata.items() if k != "model"}))
    attrs.update(_seed_attrs(metadata))
    attrs["kinetic_version"] = __version__
    attrs["kinetic_metadata"] = _json(meta)
    attrs["kinetic_stats"] = _json(stats)
    if tracers is not None:
        attrs["kinetic_tracers"] = _json(tracers)
    used = {dim for dims, *_ in data.values() for dim in dims}
    if "bond" in used:
        coords["bond"] = (
            "bond",
            np.arange(n_planes - 1, dtype=np.int64),
            {
                "long_name": "bond (k, k+1), by its lower plane k",
                "units": "1",
            },
        )
    if "replica" in used and "replica" not in coords:
        coords["replica"] = (
            "replica",
            np.arange(sizes["replica"], dtype=np.int64),
            {"long_name": "replica index r of the ensemble"},
        )
    return xr.Dataset(data, coords=coords, attrs=attrs)


def trajectory_from_xarray(ds: xr.Dataset, Trajectory: type) -> Trajectory:

    plane_dim = "X" if "X" in ds.dims else "plane"
    grid = ("time", "species", plane_dim)
    sem = _values(ds["sem"].transpose(*grid)) if "sem" in ds else None
    replicas = _values(ds["replicas"].transpose("replica", *grid)) if "replicas" in ds else None
    tracers = None
    if "kinetic_tracers" in ds.attrs:
        tracers = _decode(json.loads(ds.attrs["kinetic_tracers"]), ds)
    return Trajectory(
        times=_values(ds["time"]),
        density=_values(ds["density"].transpose(*grid)),
        species=tuple(str(name) for name in ds["species"].values),
        status=str(ds.attrs["status"]),
        metadata=_decode(json.loads(ds.attrs.get("kinetic_metadata", "{}")), ds),
        sem=sem,
        replicas=replicas,
        stats=_decode(json.loads(ds.attrs.get("kinetic_stats", "{}")), ds),
        tracers=tracers,
        coordinates=_values(ds["X"]) if plane_dim == "X" else None,
        status_code=int(ds.attrs["status_code"]),
        observed=int(ds.attrs["observed"]) if "observed" in ds.attrs else None,
    )


# ---------------------------------------------------------------------------- LinearNoise
def linear_noise_to_xarray(theory: LinearNoise) -> xr.Dataset:
    import xarray as xr

    n_times, n_species, n_planes = np.shape(theory.mean_field)
    grid = ("time", "species", "plane")
    cov = np.asarray(theory.covariance).reshape(n_times, n_species, n_planes, n_species, n_planes)
    species = np.array(list(theory.species), dtype=object)
    coords = {
        "time": ("time", np.asarray(theory.times), _time_attrs("master")),
        "species": ("species", species, {"long_name": "grain species"}),
        "plane": (
            "plane",
            np.arange(n_planes, dtype=np.int64),
            {
                "long_name": "plane k: its height above the floor (0 = bottom plane)",
                "units": "plane spacings",
            },
        ),
        "species_2": (
            "species_2",
            species,
            {"long_name": "grain species j of Cov(rho^i_k, rho^j_l)"},
        ),
        "plane_2": (
            "plane_2",
            np.arange(n_planes, dtype=np.int64),
            {
                "long_name": "plane l of Cov(rho^i_k, rho^j_l)",
                "units": "plane spacings",
            },
        ),
    }
    data: dict[str, Any] = {
        "mean_field": (
            grid,
            np.asarray(theory.mean_field),
            {
                "long_name": "mean-field density phi (the L -> infinity mean)",
                "units": "1",
            },
        ),
        "correction": (
            grid,
            np.asarray(theory.correction),
            {
                "long_name": "1/L correction of the mean, eps / L",
                "units": "1",
            },
        ),
        "covariance": (
            ("time", "species", "plane", "species_2", "plane_2"),
            cov,
            {
                "long_name": "covariance of the densities Sigma / L, Cov(rho^i_k, rho^j_l)",
                "units": "1",
            },
        ),
    }
    arrays = _Arrays(data, {"time": n_times, "species": n_species, "plane": n_planes}, "plane")
    stats = _encode(dict(theory.stats), "", arrays, "stats")
    attrs = {
        TYPE_ATTR: "LinearNoise",
        "title": "kinetic linear-noise (system-size) expansion",
        "capacity": int(theory.capacity),
        "kinetic_version": __version__,
        "kinetic_stats": _json(stats),
    }
    return xr.Dataset(data, coords=coords, attrs=attrs)


def linear_noise_from_xarray(ds: xr.Dataset, LinearNoise: type) -> LinearNoise:

    grid = ("time", "species", "plane")
    cov = _values(ds["covariance"].transpose("time", "species", "plane", "species_2", "plane_2"))
    n_times, n_species, n_planes = cov.shape[:3]
    return LinearNoise(
        times=_values(ds["time"]),
        mean_field=_values(ds["mean_field"].transpose(*grid)),
        correction=_values(ds["correction"].transpose(*grid)),
        covariance=cov.reshape(n_times, n_species * n_planes, n_species * n_planes),
        capacity=int(ds.attrs["capacity"]),
        species=tuple(str(name) for name in ds["species"].values),
        stats=_decode(json.loads(ds.attrs.get("kinetic_stats", "{}")), ds),
    )


# ---------------------------------------------------------------------------- StationaryLaw
def stationary_law_to_xarray(law: StationaryLaw) -> xr.Dataset:
    import xarray as xr

    n_planes = np.shape(law.mean)[1]
    coords: dict[str, Any] = {
        "plane": (
            "plane",
            np.arange(n_planes, dtype=np.int64),
            {
                "long_name": "plane k: its height above the floor (0 = bottom plane)",
                "units": "plane spacings",
            },
        ),
        "bond": (
            "bond",
            np.arange(n_planes - 1, dtype=np.int64),
            {
                "long_name": "bond (k, k+1), by its lower plane k",
                "units": "1",
            },
        ),
    }
    data: dict[str, Any] = {
        "mean": (
            ("species", "plane"),
            np.asarray(law.mean),
            {
                "long_name": "mean density E[n_k] / L",
                "units": "1",
            },
        ),
        "var": (
            ("species", "plane"),
            np.asarray(law.var),
            {
                "long_name": "variance of the density Var[n_k] / L^2",
                "units": "1",
            },
        ),
        "neighbour_cov": (
            ("species", "bond"),
            np.asarray(law.neighbour_cov),
            {
                "long_name": "covariance of neighbouring planes Cov[n_k, n_k+1] / L^2",
                "units": "1",
            },
        ),
    }
    if law.occupancy is not None:
        occupancy = np.asarray(law.occupancy)
        data["occupancy"] = (
            ("species", "plane", "grains_in_plane"),
            occupancy,
            {
                "long_name": "probability P(n_k = n) of n grains in plane k",
                "units": "1",
            },
        )
        coords["grains_in_plane"] = (
            "grains_in_plane",
            np.arange(occupancy.shape[-1], dtype=np.int64),
            {"long_name": "grains n in the plane", "units": "grains"},
        )
    attrs = {
        TYPE_ATTR: "StationaryLaw",
        "title": f"kinetic stationary law of the chain ({law.ensemble})",
        "grains": int(law.grains),
        "capacity": int(law.capacity),
        "ensemble": str(law.ensemble),
        "log_fugacity": float(law.log_fugacity),
        "kinetic_version": __version__,
    }
    return xr.Dataset(data, coords=coords, attrs=attrs)


def stationary_law_from_xarray(ds: xr.Dataset, StationaryLaw: type) -> StationaryLaw:

    occupancy = None
    if "occupancy" in ds:
        occupancy = _values(ds["occupancy"].transpose("species", "plane", "grains_in_plane"))
    return StationaryLaw(
        mean=_values(ds["mean"].transpose("species", "plane")),
        var=_values(ds["var"].transpose("species", "plane")),
        neighbour_cov=_values(ds["neighbour_cov"].transpose("species", "bond")),
        occupancy=occupancy,
        grains=int(ds.attrs["grains"]),
        capacity=int(ds.attrs["capacity"]),
        ensemble=str(ds.attrs["ensemble"]),
        log_fugacity=float(ds.attrs["log_fugacity"]),
    )


# ---------------------------------------------------------------------------- helpers
def _time_attrs(solver: str | None) -> dict:
    if solver == "continuum":
        units = "the PDE's time tau = eps^2 t / 2, or t with eps given (metadata tau_scale)"
    else:
        units = _TIME_UNIT
    return {"long_name": _TIME_NAME, "units": units}


def _density_attrs(solver: str | None) -> dict:
    name = _DENSITY_NAME
    if solver == "kmc":
        name = f"{name}, ensemble mean"
    elif solver == "continuum":
        name = "continuum density u(X) (fraction of a plane's capacity)"
    return {"long_name": name, "units": _DENSITY_UNITS}


def _values(variable) -> np.ndarray:
    """A variable's values as a fresh, writable NumPy array."""
    return np.array(variable.values)


def _json(value) -> str:
    return json.dumps(value, allow_nan=True)


def _plain(value):
    """``value`` in JSON types, for the human-readable attributes (arrays as lists)."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if value is None or isinstance(value, bool | int | float | str):
        return value
    return repr(value)


def _seed_attrs(metadata: Mapping) -> dict:
    out = {}
    seed = metadata.get("seed")
    if isinstance(seed, int | np.integer) and not isinstance(seed, bool):
        out["seed"] = int(seed) if -(2**63) <= int(seed) < 2**63 else str(seed)
    if metadata.get("seed_entropy") is not None:
        out["seed_entropy"] = str(metadata["seed_entropy"])
    return out


class _Arrays:
    """Collects the arrays of a nested record as data variables with labelled dimensions."""

    #: dimensions of the arrays the solvers put in ``stats`` (others are matched by shape)
    KNOWN: ClassVar[dict[str, tuple[str, ...]]] = {
        "bond_factors": ("time", "bond"),
        "scaling_min": ("time",),
        "scaling_median": ("time",),
        "scaled_bonds": ("time",),
    }
    #: layouts tried in turn for an array whose dimensions are not known
    LAYOUTS = (
        ("time",),
        ("time", "species"),
        ("time", "species", "PLANE"),
        ("time", "bond"),
        ("replica", "time"),
        ("replica", "time", "species"),
        ("replica", "time", "species", "PLANE"),
    )

    def __init__(self, data: dict, sizes: dict, plane_dim: str):
        self.data, self.sizes, self.plane_dim = data, sizes, plane_dim

    def add(self, path: str, array: np.ndarray, role: str) -> str:
        name = path
        if name in self.data or name in self.sizes or name in ("time", "species", "plane", "X"):
            name = f"{role}.{path}"
        if name in self.data:
            raise ValueError(f"{role}: two arrays would be stored as {name!r}")
        dims = self._dims(path, array.shape)
        attrs = {"long_name": f"{role} {path}", "kinetic_role": role}
        attrs.update(_KNOWN_ATTRS.get(path, {}))
        self.data[name] = (dims, array, attrs)
        return name

    def _dims(self, path: str, shape: tuple) -> tuple[str, ...]:
        leaf = path.rsplit(".", 1)[-1]
        candidates = []
        if leaf in self.KNOWN:
            candidates.append(self.KNOWN[leaf])
        candidates += [
            tuple(self.plane_dim if d == "PLANE" else d for d in layout) for layout in self.LAYOUTS
        ]
        for dims in candidates:
            if len(dims) == len(shape) and all(
                self.sizes.get(d, n if d == "replica" else -1) == n
                for d, n in zip(dims, shape, strict=True)
            ):
                if "replica" in dims:
                    self.sizes.setdefault("replica", shape[dims.index("replica")])
                return dims
        return tuple(f"{path}_dim{i}" for i in range(len(shape)))


_KNOWN_ATTRS = {
    "bond_factors": {
        "long_name": "bond-scaling factor of each bond (ensemble median)",
        "units": "1",
    },
    "scaling_min": {"long_name": "smallest bond-scaling factor", "units": "1"},
    "scaling_median": {"long_name": "median bond-scaling factor", "units": "1"},
    "scaled_bonds": {"long_name": "bonds scaled (factor < 1), replica mean", "units": "bonds"},
    "replica_observables.bulk_density": {"long_name": "bulk density per replica", "units": "1"},
    "replica_observables.centre_of_mass": {
        "long_name": "centre of mass per replica and species",
        "units": "planes",
    },
    "replica_observables.segregation_index": {
        "long_name": "segregation index per replica",
        "units": "1",
    },
    "msd": {"long_name": "mean square displacement of the tracked grains", "units": "planes^2"},
    "msd_sem": {"long_name": "standard error of msd", "units": "planes^2"},
    "mean_height": {"long_name": "mean plane index of the tracked grains", "units": "planes"},
    "mean_height_sem": {"long_name": "standard error of mean_height", "units": "planes"},
}

# tags of the exact JSON records: an array stored as a data variable, a NumPy scalar, a tuple
_ARRAY, _SCALAR, _TUPLE, _DICT = "__array__", "__numpy_scalar__", "__tuple__", "__dict__"


def _encode(value, path: str, arrays: _Arrays, role: str):
    """``value`` as JSON with its arrays moved into ``arrays`` (exactly invertible)."""
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in "biuf":
            raise ValueError(
                f"{role} {path.removeprefix(f'{role}.')!r}: arrays of dtype {value.dtype} cannot "
                "be saved (numeric and bool arrays can)"
            )
        return {_ARRAY: arrays.add(path, value, role)}
    if isinstance(value, np.generic):
        if value.dtype.kind not in "biuf":
            raise ValueError(f"{role} {path!r}: a {value.dtype} scalar cannot be saved")
        return {_SCALAR: [value.dtype.str, value.item()]}
    if isinstance(value, Mapping):
        keys = list(value)
        if all(isinstance(k, str) for k in keys) and not any(k.startswith("__") for k in keys):
            sep = "." if path and not path.endswith(".") else ""
            return {k: _encode(v, f"{path}{sep}{k}", arrays, role) for k, v in value.items()}
        return {
            _DICT: [
                [_encode(k, f"{path}[key]", arrays, role), _encode(v, f"{path}.{k}", arrays, role)]
                for k, v in value.items()
            ]
        }
    if isinstance(value, tuple):
        return {_TUPLE: [_encode(v, f"{path}.{i}", arrays, role) for i, v in enumerate(value)]}
    if isinstance(value, list):
        return [_encode(v, f"{path}.{i}", arrays, role) for i, v in enumerate(value)]
    if value is None or isinstance(value, bool | int | float | str):
        return value  # JSON keeps floats exactly (repr), NaN and infinities as tokens
    raise ValueError(
        f"{role} {path.removeprefix(f'{role}.')!r}: a value of type {type(value).__name__} "
        "cannot be saved (allowed: numbers, strings, None, lists, tuples, dicts and numeric "
        "NumPy arrays)"
    )


def _decode(value, ds: xr.Dataset):
    if isinstance(value, dict):
        if set(value) == {_ARRAY}:
            return _values(ds[value[_ARRAY]])
        if set(value) == {_SCALAR}:
            dtype, number = value[_SCALAR]
            return np.array(number, dtype=np.dtype(dtype))[()]
        if set(value) == {_TUPLE}:
            return tuple(_decode(v, ds) for v in value[_TUPLE])
        if set(value) == {_DICT}:
            return {_decode(k, ds): _decode(v, ds) for k, v in value[_DICT]}
        return {k: _decode(v, ds) for k, v in value.items()}
    if isinstance(value, list):
        return [_decode(v, ds) for v in value]
    return value
