"""Results on disk: :func:`save` and :func:`load` (netCDF-4), and :func:`open_run` for a
study's output directory.

A saved file is the :class:`xarray.Dataset` of :func:`kinetic.labelled.to_xarray`, written
with the h5netcdf engine (netCDF-4 is HDF5): any netCDF reader opens it
(``xarray.open_dataset(path)``), and :func:`load` gives back the result it was made from, bit
for bit.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from ._atomic import atomic_path
from .labelled import from_xarray, to_xarray

if TYPE_CHECKING:
    import pandas as pd
    import xarray as xr

    from .model import Model
    from .theory.exact_law import StationaryLaw
    from .theory.linear_noise import LinearNoise
    from .trajectory import Trajectory

__all__ = ["Run", "load", "load_model", "open_run", "save"]

ENGINE = "h5netcdf"
#: zlib level of the data variables (lossless: the values are kept bit for bit)
COMPRESSION_LEVEL = 1


def save(result: Trajectory | LinearNoise | StationaryLaw, path: str | Path) -> Path:
    """Write ``result`` to ``path`` as netCDF-4 (HDF5), atomically.

    Parameters
    ----------
    result : Trajectory, LinearNoise or StationaryLaw
        Any solver's result, finished or stopped early (its NaN rows are kept).
    path : str or Path
        The file (conventionally ``*.nc``); its directory is created.  Readers see the old
        file or the new one, never half of one.

    Returns
    -------
    Path
        ``path``.
    """
    dataset = to_xarray(result)
    return write_dataset(dataset, path)


def write_dataset(dataset: xr.Dataset, path: str | Path) -> Path:
    """Write a Dataset of :func:`kinetic.labelled.to_xarray` to ``path`` atomically: floats
    without a fill value (NaN stays NaN, no masking), data compressed losslessly."""
    path = Path(path)
    encoding = {}
    for name, variable in dataset.variables.items():
        settings: dict = {}
        if variable.dtype.kind == "f":
            settings["_FillValue"] = None
        if variable.ndim and variable.dtype.kind in "biuf" and variable.size > 16:
            settings.update(zlib=True, complevel=COMPRESSION_LEVEL)
        encoding[name] = settings
    with atomic_path(path) as tmp:
        dataset.to_netcdf(tmp, engine=ENGINE, encoding=encoding, invalid_netcdf=False)
    return path


def load(path: str | Path) -> Trajectory | LinearNoise | StationaryLaw:
    """The result :func:`save` wrote to ``path``, bit for bit.

    The model is recorded by its description (``metadata["model"]``): a loaded Trajectory's
    :attr:`~kinetic.Trajectory.model` is rebuilt from it for the built-in models, and is
    ``None`` for a general model, whose user functions :func:`load_model` needs again.  Its
    ``stats`` are the solver's type again (:class:`kinetic.KMCStats`, ...).

    Raises
    ------
    ValueError
        ``path`` is not a file written by :func:`save`.
    """
    return from_xarray(read_dataset(path))


def read_dataset(path: str | Path) -> xr.Dataset:
    """The Dataset in ``path``, read into memory (the file is closed again)."""
    import xarray as xr

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"path: no file {path}")
    try:
        return xr.load_dataset(path, engine=ENGINE)
    except (OSError, ValueError) as exc:
        raise ValueError(f"path: {path} is not a netCDF-4 file kinetic can read: {exc}") from exc


def load_model(
    source: str | Path | Trajectory | Mapping,
    *,
    functions: Mapping[str, Callable] | None = None,
) -> Model:
    """The model a saved result (a file of :func:`save`), a Trajectory or a model
    description was computed with (:meth:`kinetic.Model.from_description`).

    Parameters
    ----------
    source : path, Trajectory or mapping
        A file of :func:`save` holding a Trajectory, a Trajectory (its
        :attr:`~kinetic.Trajectory.model` when it holds one), or ``metadata["model"]``.
    functions : mapping, optional
        A general model's user functions, which files record by name and digest only:
        ``{"f": f, "g": g}`` (with ``"df"``, ``"dg"``, ``"log_f"``, ``"log_g"`` where the
        original had them).  Without them such a model raises ``ValueError`` saying so.
    """
    from .model import Model
    from .trajectory import Trajectory

    if isinstance(source, str | Path):
        source = load(source)
    if isinstance(source, Trajectory):
        if source.model is not None and functions is None:
            return source.model  # the model it holds (built in, or computed in this process)
        described = source.metadata.get("model") if isinstance(source.metadata, Mapping) else None
        if described is None:
            raise ValueError("source: the result records no model (metadata['model'])")
        source = described
    return Model.from_description(source, functions=functions)


# ---------------------------------------------------------------------------- runs
class _Lazy(Mapping):
    """A read-only mapping whose values are read from files on first access."""

    def __init__(self, files: Mapping[str, Path], reader: Callable[[Path], object]):
        self._files, self._reader, self._cache = dict(files), reader, {}

    def __getitem__(self, key: str):
        if key not in self._files:
            raise KeyError(f"{key!r}: no such file in the run; it has {', '.join(self._files)}")
        if key not in self._cache:
            self._cache[key] = self._reader(self._files[key])
        return self._cache[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._files)

    def __len__(self) -> int:
        return len(self._files)

    def __repr__(self) -> str:
        return f"<{len(self)} files: {', '.join(self._files)}>"

    def path(self, key: str) -> Path:
        """The file behind ``key``."""
        return self._files[key]


@dataclass(frozen=True, eq=False)
class Run:
    """What a study's output directory holds (:func:`open_run`).

    Attributes
    ----------
    path : Path
        The output directory.
    frames : mapping of str to DataFrame
        Every CSV file, keyed by its path relative to the directory without ``.csv``
        (``"observables"``, ``"parts/kmc_fixed_x"``); read on first access.
    datasets : mapping of str to xarray.Dataset
        Every netCDF file (the KMC ensembles: ``"ensembles/<task>"``, a sweep's
        ``"points/<slug>"``), keyed likewise without ``.nc``; read on first access.
    meta : dict or None
        ``meta.json`` (None when the run was killed before writing it).
    progress : dict or None
        ``progress.json``: the tasks done (None for a run that finished none).
    """

    path: Path
    frames: Mapping[str, pd.DataFrame]
    datasets: Mapping[str, xr.Dataset]
    meta: dict | None
    progress: dict | None

    @property
    def complete(self) -> bool:
        """True when ``meta.json`` says the run completed."""
        return bool(self.meta and self.meta.get("complete"))

    def trajectory(self, name: str) -> Trajectory:
        """The :class:`kinetic.Trajectory` of dataset ``name`` (e.g. ``"ensembles/kmc_L50"``)."""
        return from_xarray(self.datasets[name])

    def __repr__(self) -> str:
        state = "complete" if self.complete else "not complete"
        return (
            f"Run({str(self.path)!r}, {self.meta.get('study') if self.meta else 'unknown'}, "
            f"{state}: {len(self.frames)} CSV files, {len(self.datasets)} datasets)"
        )


def open_run(path: str | Path) -> Run:
    """The outputs of a study run in ``path``: its CSV files as pandas frames, ``meta.json``,
    ``progress.json`` and its netCDF datasets, for a finished or an interrupted run (what
    exists; files are read when first used).

    Parameters
    ----------
    path : str or Path
        The output directory of ``kinetic run`` (``-o``).

    Examples
    --------
    >>> run = kinetic.open_run("out/kmc_vs_ode")                     # doctest: +SKIP
    >>> ens = run.datasets["ensembles/kmc_L50"]                      # doctest: +SKIP
    >>> ens.replicas.std("replica").sel(species="grain").plot()       # doctest: +SKIP
    """
    import pandas as pd

    root = Path(path)
    if not root.is_dir():
        raise ValueError(f"path: no directory {root}")

    def found(suffix: str) -> dict[str, Path]:
        files = sorted(p for p in root.rglob(f"*{suffix}") if p.is_file())
        skip = {"checkpoints"}
        return {
            str(p.relative_to(root).with_suffix("")): p
            for p in files
            if not p.name.startswith(".") and not skip & set(p.relative_to(root).parts)
        }

    return Run(
        path=root,
        frames=_Lazy(found(".csv"), pd.read_csv),
        datasets=_Lazy(found(".nc"), read_dataset),
        meta=_read_json(root / "meta.json"),
        progress=_read_json(root / "progress.json"),
    )


def _read_json(path: Path) -> dict | None:
    if not path.is_file():
        return None
    return json.loads(path.read_text())
