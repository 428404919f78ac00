"""Observables of a density profile: plain functions of arrays (docs/physics.md "Compaction").

Every function takes densities of shape (..., n_species, n_planes) (or (..., n_planes) for one
species where stated) and reduces the last axis.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "bottom_density",
    "bulk_density",
    "centre_of_mass",
    "energy",
    "lowest_planes_density",
    "mass",
    "segregation_index",
]


def _volume(density: np.ndarray, sizes) -> np.ndarray:
    density = np.asarray(density, dtype=float)
    if sizes is None:
        return density.sum(axis=-2) if density.ndim >= 2 else density
    return np.tensordot(np.asarray(sizes, float), density, axes=([0], [density.ndim - 2]))


def mass(density: np.ndarray) -> np.ndarray:
    """``M = sum_k rho_k`` per species, shape (..., n_species)."""
    return np.asarray(density, dtype=float).sum(axis=-1)


def bottom_density(density: np.ndarray, sizes=None) -> np.ndarray:
    """Occupied volume fraction of plane 0 (``rho_0``); ``sizes`` weights species (default 1)."""
    return _volume(density, sizes)[..., 0]


def lowest_planes_density(density: np.ndarray, n: int = 10, sizes=None) -> np.ndarray:
    """Mean occupied volume fraction of the lowest ``n`` planes."""
    if n < 1:
        raise ValueError(f"n must be an integer >= 1, got {n}")
    return _volume(density, sizes)[..., :n].mean(axis=-1)


def energy(density: np.ndarray) -> np.ndarray:
    """``E = sum_k k rho_k`` summed over species (grains, not volume), shape (...)."""
    density = np.asarray(density, dtype=float)
    k = np.arange(density.shape[-1])
    total = density @ k
    return total.sum(axis=-1) if density.ndim >= 2 else total


def centre_of_mass(density: np.ndarray) -> np.ndarray:
    """``<k>_i = sum_k k rho^i_k / M_i`` per species, shape (..., n_species)."""
    density = np.asarray(density, dtype=float)
    k = np.arange(density.shape[-1])
    with np.errstate(invalid="ignore", divide="ignore"):
        return (density @ k) / density.sum(axis=-1)


def bulk_density(density: np.ndarray, sizes=None) -> np.ndarray:
    """``rho_bulk = M / (2<k> + 1)`` of the occupied volume (docs/physics.md, "Compaction").

    A uniform block of density rho filling planes 0..h-1 has <k> = (h-1)/2, so the formula
    returns rho exactly: the height of the packing is ``2<k> + 1``.
    """
    volume = _volume(density, sizes)
    k = np.arange(volume.shape[-1])
    total = volume.sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_height = (volume @ k) / total
    return total / (2.0 * mean_height + 1.0)


def segregation_index(density: np.ndarray) -> np.ndarray:
    """``(<k>_big - <k>_small) / (<k>_big + <k>_small + 1)`` for (small, big) densities.

    Positive when big grains sit above small ones (the Brazil-nut effect of the paper's
    figure), 0 for a mixed column, bounded by 1 in magnitude.
    """
    density = np.asarray(density, dtype=float)
    if density.ndim < 2 or density.shape[-2] != 2:
        raise ValueError("density must have two species (small, big) on axis -2")
    centre = centre_of_mass(density)
    small, big = centre[..., 0], centre[..., 1]
    return (big - small) / (big + small + 1.0)
