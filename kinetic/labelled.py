"""Results as labelled data: :class:`xarray.Dataset` views of every result type, and back.

:func:`to_xarray` turns a :class:`~kinetic.Trajectory` (any solver), a
:class:`~kinetic.LinearNoise` or a :class:`~kinetic.StationaryLaw` into a Dataset with named
dimensions, coordinates, data variables (each with ``attrs["units"]`` and ``long_name``) and
attributes; :func:`from_xarray` rebuilds the result from it exactly (the arrays with their
dtypes and NaN rows, the status, the metadata, the statistics as the solver's type, e.g.
:class:`~kinetic.KMCStats`; the model from its description where no user function is
needed).  :func:`kinetic.save` writes
such a Dataset to netCDF-4 and :func:`kinetic.load` reads it back.

Trajectory layout
-----------------
Dimensions ``time``, ``species``, ``plane`` (the discrete solvers; coordinate ``plane`` =
k = 0 at the bottom) or ``X`` (a trajectory with ``coordinates``: the continuum solver's cell
centres, or :func:`kinetic.continuum_on_planes`' plane positions, with the plane index as the
non-index coordinate ``plane``), ``replica`` (KMC), ``bond`` (the K - 1 bonds (k, k+1) of
the bond-scaling factors).

Data variables: ``density`` (time, species, plane), ``sem`` and ``replicas`` (replica, time,
species, plane) where present, the tracers (``msd``, ``mean_height`` and their ``*_sem``:
time, species), and every array of ``stats`` (``bond_factors`` (time, bond),
``scaling_min``, ..., a sweep's ``replica_observables.<name>``).  Attributes: ``solver``,
``status``, ``status_code``, ``model`` (the model's description, JSON), ``settings`` (the
rest of the metadata, JSON), ``seed``/``seed_entropy`` (KMC), ``kinetic_version``, and the
exact records the round trip reads (``kinetic_metadata``, ``kinetic_stats``,
``kinetic_tracers``: JSON in which every array is the name of its data variable).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ._labelled_codec import KINDS, TYPE_ATTR
from .theory.exact_law import StationaryLaw
from .theory.linear_noise import LinearNoise
from .trajectory import Trajectory

if TYPE_CHECKING:
    import xarray as xr

__all__ = ["from_xarray", "to_xarray"]

_TYPES = {cls.__name__: cls for cls in (LinearNoise, StationaryLaw, Trajectory)}
assert tuple(sorted(_TYPES)) == KINDS


def to_xarray(result: Trajectory | LinearNoise | StationaryLaw) -> xr.Dataset:
    """``result`` as an :class:`xarray.Dataset` (layout in the module docstring).

    Parameters
    ----------
    result : Trajectory, LinearNoise or StationaryLaw

    Returns
    -------
    xarray.Dataset
        :func:`from_xarray` of it is ``result`` again, bit for bit.
    """
    if not isinstance(result, tuple(_TYPES.values())):
        raise ValueError(
            "result must be a kinetic.Trajectory, LinearNoise or StationaryLaw, got "
            f"{type(result).__name__}"
        )
    return result.to_xarray()


def from_xarray(
    dataset: xr.Dataset, *, expect: type | None = None
) -> Trajectory | LinearNoise | StationaryLaw:
    """The result a Dataset of :func:`to_xarray` holds (its ``attrs["kinetic_type"]``).

    Parameters
    ----------
    dataset : xarray.Dataset
    expect : type, optional
        The result type the caller needs: a Dataset of another type raises ``ValueError``.
    """
    kind = getattr(dataset, "attrs", {}).get(TYPE_ATTR)
    cls = expect if expect is not None else _TYPES.get(kind, Trajectory)
    return cls.from_xarray(dataset)  # each checks the Dataset's type
