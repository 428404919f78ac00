"""Observables of density profiles, read against their model (physics notes "Compaction").

Every function takes the :class:`~kinetic.Model` first, then the densities: an array whose
trailing axes are exactly ``(n_species, n_planes)`` -- one profile ``(S, K)``, a trajectory
``(n_times, S, K)``, KMC replicas ``(n_replicas, n_times, S, K)`` -- or a
:class:`~kinetic.Trajectory` (its ``density``, shape ``(n_times, S, K)``).  A 1-D array
``(n_planes,)`` is one profile of a one-species model.  Any other shape raises ``ValueError``
naming the expected one: in particular a stack of one-species profiles ``(n_times, n_planes)``
must carry its species axis (``density[:, None, :]``), because ``(n, K)`` is also the shape of
one profile of an n-species model, and a wrong model must not give numbers.

Units: densities are fractions of a plane's capacity; ``mass`` counts planes' worth of grains
(grains per site); heights (``centre_of_mass``) are plane indices, 0 at the bottom; the
volume observables (``bottom_density``, ``lowest_planes_density``, ``bulk_density``) are
occupied volume fractions ``u_k = sum_i s_i rho^i_k`` (big grains fill ``alpha`` sites).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from . import _validate
from .model import Model

if TYPE_CHECKING:  # at run time a Trajectory is recognised by its fields (no import cycle)
    from .trajectory import Trajectory

__all__ = [
    "bottom_density",
    "bulk_density",
    "centre_of_mass",
    "energy",
    "lowest_planes_density",
    "mass",
    "segregation_index",
]

#: model parameters a trajectory may differ in from the model it is read with (a protocol
#: run is computed at other x; F may be wanted at another x)
_FREE_PARAMETERS = ("x", "x_big")


_DENSITY_PARAMETERS = """Parameters
    ----------
    model : Model
    density : array_like or Trajectory
        Trailing axes ``(n_species, n_planes)``, or ``(n_planes,)`` for one species (the
        shape rule of :mod:`kinetic.observables`; any other shape raises ``ValueError``)."""


def with_density_parameters(func):
    """Write the Parameters section every ``f(model, density)`` shares into ``func``'s
    docstring, at its ``{parameters}`` line."""
    if func.__doc__:  # None under python -OO
        func.__doc__ = func.__doc__.replace("{parameters}", _DENSITY_PARAMETERS)
    return func


def profiles(model: Model, density: object) -> np.ndarray:
    """``density`` as a float array of trailing shape ``(n_species, n_planes)``.

    A :class:`Trajectory` is checked against ``model`` (species, and the model parameters its
    metadata records, except x) and gives its ``density``; a 1-D ``(n_planes,)`` array is one
    profile of a one-species model.  Anything else raises ``ValueError``.
    """
    if not isinstance(model, Model):
        raise ValueError(f"model must be a kinetic.Model, got {type(model).__name__}")
    if is_trajectory(density):
        check_trajectory(model, density)
        return np.asarray(density.density, dtype=float)
    arr = np.asarray(density, dtype=float)
    expected = (model.n_species, model.n_planes)
    if arr.ndim == 1 and model.n_species == 1 and arr.shape[0] == model.n_planes:
        return arr[None, :]
    if arr.ndim < 2 or arr.shape[-2:] != expected:
        s, k = expected
        one = f" or ({k},) for one species" if s == 1 else ""
        hint = ""
        if s == 1 and arr.ndim >= 2 and arr.shape[-1] == k:
            hint = (
                f": a stack of one-species profiles needs its species axis, density[..., None, :] "
                f"of shape {arr.shape[:-1] + expected}"
            )
        raise ValueError(
            f"density must have shape (..., n_species, n_planes) = (..., {s}, {k}) (a profile "
            f"({s}, {k}), a trajectory (n_times, {s}, {k}), replicas (n_replicas, n_times, {s}, "
            f"{k})){one}; got {arr.shape}{hint}"
        )
    return arr


def is_trajectory(value: object) -> bool:
    """True for a :class:`~kinetic.Trajectory` (or anything with its ``density``, ``times``,
    ``species`` and ``metadata``): recognised by its fields, so that this module, which the
    Trajectory's :meth:`~kinetic.Trajectory.frame` uses, need not import it."""
    return all(hasattr(value, name) for name in ("density", "times", "species", "metadata"))


def check_trajectory(model: Model, traj: Trajectory) -> None:
    """Raise ``ValueError`` unless ``traj`` can have been computed with ``model`` (up to x)."""
    shape = np.shape(traj.density)
    expected = (model.n_species, model.n_planes)
    if len(shape) != 3 or shape[1:] != expected:
        raise ValueError(
            f"trajectory density must have shape (n_times, n_species, n_planes) = "
            f"(n_times, {expected[0]}, {expected[1]}) for this model, got {shape}"
        )
    if tuple(traj.species) != model.species_names:
        raise ValueError(
            f"trajectory species {tuple(traj.species)} differ from the model's "
            f"{model.species_names}"
        )
    own = getattr(traj, "model", None)  # the Trajectory's model, else the file's description
    if own is not None:
        recorded = own.describe()
    else:
        recorded = traj.metadata.get("model") if isinstance(traj.metadata, Mapping) else None
    if isinstance(recorded, Mapping):
        described = model.describe()
        differ = sorted(
            key
            for key in set(recorded) | set(described)
            if key not in _FREE_PARAMETERS and recorded.get(key) != described.get(key)
        )
        if differ:
            detail = ", ".join(
                f"{key}: {recorded.get(key)!r} vs {described.get(key)!r}" for key in differ
            )
            raise ValueError(
                f"model differs from the one the trajectory was computed with ({detail})"
            )


@with_density_parameters
def mass(model: Model, density: ArrayLike | Trajectory) -> np.ndarray:
    """``M_i = sum_k rho^i_k`` per species (planes' worth of grains), shape (..., n_species).

    {parameters}

    Returns
    -------
    ndarray
        Planes' worth of grains per species, shape (..., n_species).
    """
    return profiles(model, density).sum(axis=-1)


@with_density_parameters
def bottom_density(model: Model, density: ArrayLike | Trajectory) -> np.ndarray:
    """Occupied volume fraction of plane 0, ``u_0``, shape (...).

    {parameters}

    Returns
    -------
    ndarray
        Occupied volume fraction of plane 0, shape (...).
    """
    return model.volume_fraction(profiles(model, density))[..., 0]


@with_density_parameters
def lowest_planes_density(model: Model, density: ArrayLike | Trajectory, n: int = 10) -> np.ndarray:
    """Mean occupied volume fraction of the lowest ``n`` planes (1 <= n <= n_planes).

    {parameters}
    n : int
        Number of planes, 1 <= n <= n_planes.

    Returns
    -------
    ndarray
        Mean occupied volume fraction of the lowest ``n`` planes, shape (...).
    """
    if _validate.integer("n", n, minimum=1) > model.n_planes:
        raise ValueError(f"n must be an integer in [1, n_planes = {model.n_planes}], got {n}")
    return model.volume_fraction(profiles(model, density))[..., :n].mean(axis=-1)


@with_density_parameters
def energy(model: Model, density: ArrayLike | Trajectory) -> np.ndarray:
    """``E = sum_i sum_k k rho^i_k`` (grains, not volume; physics notes "Lyapunov functional"),
    shape (...).

    {parameters}

    Returns
    -------
    ndarray
        Grains x plane index summed over species, shape (...).
    """
    rho = profiles(model, density)
    return (rho @ np.arange(model.n_planes)).sum(axis=-1)


@with_density_parameters
def centre_of_mass(model: Model, density: ArrayLike | Trajectory) -> np.ndarray:
    """``<k>_i = sum_k k rho^i_k / M_i`` per species (a plane index), shape (..., n_species).

    NaN for a species with no grains.

    {parameters}

    Returns
    -------
    ndarray
        Mean plane index per species, shape (..., n_species); NaN with no grains.
    """
    rho = profiles(model, density)
    with np.errstate(invalid="ignore", divide="ignore"):
        return (rho @ np.arange(model.n_planes)) / rho.sum(axis=-1)


@with_density_parameters
def bulk_density(model: Model, density: ArrayLike | Trajectory) -> np.ndarray:
    """``rho_bulk = V / (2<k>_V + 1)`` of the occupied volume (physics notes "Compaction").

    ``V = sum_k u_k`` and ``<k>_V = sum_k k u_k / V``.  A uniform block of volume fraction u
    filling planes 0..h-1 has ``<k>_V = (h-1)/2``, so the formula returns u exactly: the height
    of the packing is ``2<k> + 1``.  Shape (...); NaN for an empty column.

    {parameters}

    Returns
    -------
    ndarray
        Occupied volume fraction of the packing, shape (...); NaN for an empty column.
    """
    volume = model.volume_fraction(profiles(model, density))
    total = volume.sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_height = (volume @ np.arange(model.n_planes)) / total
        return total / (2.0 * mean_height + 1.0)


@with_density_parameters
def segregation_index(model: Model, density: ArrayLike | Trajectory) -> np.ndarray:
    """``(<k>_big - <k>_small) / (<k>_big + <k>_small + 1)`` of a two-species model, shape (...).

    Positive when big grains sit above small ones (the Brazil-nut effect of the paper's
    figure), 0 for a mixed column, bounded by 1 in magnitude.

    {parameters}

    Returns
    -------
    ndarray
        Dimensionless, in [-1, 1], shape (...).
    """
    if model.n_species != 2:
        raise ValueError(
            f"segregation_index needs a two-species (small, big) model, got {model.n_species} "
            "species"
        )
    centre = centre_of_mass(model, density)
    small, big = centre[..., 0], centre[..., 1]
    return (big - small) / (big + small + 1.0)
