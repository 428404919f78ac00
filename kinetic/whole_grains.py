"""Whole grains: the KMC's state is integer grain counts per plane, the solvers' densities.

:func:`counts_from_density` turns densities into the counts the KMC starts from (so the
deterministic solvers can start from the same state), and the KMC's start is checked here:
counts that fit the planes, densities that are whole grains at the capacity.
"""

from __future__ import annotations

import warnings

import numpy as np

from . import _validate
from ._moved import keyword_only
from .model import Model

__all__ = [
    "FractionalGrainsWarning", "check_capacity", "check_whole_grains", "counts_from_density",
    "initial_counts",
]  # fmt: skip


@keyword_only("capacity")
def counts_from_density(model: Model, density, *, capacity: int) -> np.ndarray:
    """Integer grain counts per plane from densities, preserving each species' total.

    Cumulative rounding, plane by plane from the bottom: ``n_k = R(C_k) - R(C_{k-1})`` with
    ``C_k = L sum_{j<=k} rho_j`` and ``R(c) = floor(c + 1/2)``.  Every count is within one grain
    of ``L rho_k``, each species keeps ``R(L sum_k rho_k)`` grains, and the leftover grains of a
    uniform block are spread evenly through it instead of piling up at one end.

    Parameters
    ----------
    model : Model
    density : array_like, shape (n_species, n_planes) or (n_planes,)
        Densities (grains per site).
    capacity : int
        Sites per plane L >= 1, keyword-only (by position it still works, with a
        ``DeprecationWarning``, for one release).

    Returns
    -------
    ndarray of int64, shape (n_species, n_planes)
        The counts; pass them to the KMC as ``counts=``.

    Raises
    ------
    ValueError
        If a plane then holds more occupied sites than ``capacity``.
    """
    rho = model.as_density(density)
    capacity = _validate.integer("capacity", capacity, minimum=1)
    cumulative = np.floor(np.cumsum(rho * capacity, axis=1) + 0.5 + 1e-9).astype(np.int64)
    counts = np.diff(cumulative, axis=1, prepend=0)
    check_capacity(model, counts, capacity)
    return counts


def check_capacity(model: Model, counts: np.ndarray, capacity: int) -> None:
    """Raise ``ValueError`` if a plane's grains need more than ``capacity`` sites."""
    occupied = model.sizes.astype(np.int64) @ counts
    if np.any(occupied > capacity):
        k = int(np.argmax(occupied))
        raise ValueError(
            f"capacity = {capacity} is too small for the initial state: plane {k} needs "
            f"{int(occupied[k])} sites"
        )


def initial_counts(model: Model, initial, capacity: int, counts=None) -> np.ndarray:
    """The grain counts, shape (n_species, n_planes), a run starts from: ``counts`` as given
    (whole numbers, checked against the model's shape and the capacity), or densities
    ``initial`` through :func:`counts_from_density`; exactly one of the two.  The KMC, the
    linear-noise expansion and the scaling-error estimate all start from these counts.

    An integer-dtype ``initial`` (the old spelling of counts) is still read as counts, with a
    ``DeprecationWarning``: write ``counts=initial``."""
    if initial is not None and counts is not None:
        raise ValueError(
            "initial and counts are exclusive: give densities as initial or grain counts as "
            "counts=, not both"
        )
    if initial is None and counts is None:
        raise ValueError("give the initial state: densities as initial, or grain counts as counts=")
    if counts is None:
        arr = np.asarray(initial)
        if arr.dtype.kind not in "iu":
            return counts_from_density(model, initial, capacity=capacity)
        warnings.warn(
            "an integer-dtype initial is read as grain counts, which is deprecated and stops "
            "working in the next release: pass counts=initial for grain counts, or densities "
            "(counts / capacity) as initial",
            DeprecationWarning,
            stacklevel=3,
        )
        counts = arr
    return _checked_counts(model, counts, capacity)


def _checked_counts(model: Model, counts, capacity: int) -> np.ndarray:
    """``counts`` as int64 of shape (n_species, n_planes), refused unless whole grains that fit."""
    arr = np.asarray(counts)
    if arr.dtype.kind not in "iuf":
        raise ValueError(f"counts must be whole numbers of grains >= 0, got dtype {arr.dtype}")
    bad = ~np.isfinite(arr) | (arr != np.round(arr))
    if np.any(bad):
        raise ValueError(
            f"counts must be whole numbers of grains >= 0, got {float(arr[bad].flat[0]):g} (and "
            f"{int(bad.sum()) - 1} more)"
        )
    out = model.column_shaped(arr.astype(np.int64), "counts")
    if np.any(out < 0):
        raise ValueError("counts must be >= 0")
    check_capacity(model, out, capacity)
    return out


class FractionalGrainsWarning(UserWarning):
    """Initial densities were not whole grains at the capacity: the KMC started from the
    rounded counts (:func:`counts_from_density`), not from the densities given."""


def check_whole_grains(model: Model, initial, counts: np.ndarray, capacity: int, strict: bool):
    """Warn (or, ``strict``, refuse) when ``initial`` densities are not whole grains (counts,
    given as ``counts=`` with ``initial`` None, are whole grains)."""
    if initial is None:
        return
    arr = np.asarray(initial)
    if arr.dtype.kind in "iu":
        return
    wanted = model.as_density(arr) * capacity
    off = np.abs(wanted - counts)
    if np.all(off <= 1e-9 * np.maximum(1.0, wanted)):
        return
    planes = int(np.count_nonzero(np.any(off > 1e-9 * np.maximum(1.0, wanted), axis=0)))
    names = [""] if model.n_species == 1 else [f"{name} " for name in model.species_names]
    used = " and ".join(
        f"{int(n)} {name}grains (capacity x density: {w:.6g})"
        for name, n, w in zip(names, counts.sum(axis=1), wanted.sum(axis=1), strict=True)
    )
    message = (
        f"initial densities are not whole grains at capacity {capacity} on {planes} plane(s): "
        f"the KMC starts from {used}, rounded plane by plane by counts_from_density; start "
        "references from counts_from_density(model, initial, capacity=capacity) / capacity, "
        "or pass whole grains as counts="
    )
    if strict:
        raise ValueError(f"initial: {message} (strict_grains=True)")
    warnings.warn(message, FractionalGrainsWarning, stacklevel=3)
