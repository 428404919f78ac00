"""The plane-major packing of a (species, plane) state into one vector.

The master-equation solvers (:mod:`kinetic.master`, its compiled RODAS4 kernel) and the
linear-noise expansion (:mod:`kinetic.theory.linear_noise`) work on ``y[k * S + i] =
rho^i_k`` (S species, plane k, species i): the Jacobian of the master equation is then block
tridiagonal with S x S blocks.  Results are returned species-major, ``(S, K)`` per time.  This
module is the one place that knows the layout.
"""

from __future__ import annotations

import numpy as np


def pack(density: np.ndarray, planes: int | None = None) -> np.ndarray:
    """``(S, K)`` densities -> the plane-major vector ``y[k * S + i] = rho^i_k`` (a copy), on
    the lowest ``planes`` planes (default all)."""
    if planes is not None:
        density = density[:, :planes]
    return np.ascontiguousarray(density.T).ravel()


def unpack(y: np.ndarray, n_species: int) -> np.ndarray:
    """The plane-major vector -> ``(S, K)`` densities (a view when y is contiguous)."""
    return by_plane(y, n_species).T


def by_plane(y: np.ndarray, n_species: int) -> np.ndarray:
    """The plane-major vector as ``(K, S)``, row k holding plane k (a view when y is
    contiguous): the layout of :mod:`kinetic._kernels.master_rodas`."""
    return y.reshape(-1, n_species)


def index(species, plane, n_species: int):
    """The position of ``rho^species_plane`` in the packed vector (broadcasts)."""
    return np.asarray(plane) * n_species + np.asarray(species)


def matrix_by_plane(m: np.ndarray, n_species: int) -> np.ndarray:
    """A plane-major ``(K S, K S)`` matrix as ``(K, S, K, S)``: entry ``[k, i, l, j]`` is that
    of row ``(k, i)`` and column ``(l, j)`` (a view when m is contiguous)."""
    k = m.shape[0] // n_species
    return m.reshape(k, n_species, k, n_species)


def vectors_species_major(y: np.ndarray, n_species: int) -> np.ndarray:
    """``(T, K S)`` plane-major vectors (or ``(T, K, S)``, rows by plane) -> ``(T, S, K)``."""
    k = int(np.prod(y.shape[1:])) // n_species
    return np.transpose(y.reshape(y.shape[0], k, n_species), (0, 2, 1))


def matrices_species_major(m: np.ndarray, n_species: int) -> np.ndarray:
    """``(T, K S, K S)`` plane-major matrices -> ``(T, S, K, S, K)``: entry ``[t, i, k, j, l]``
    is that of rows ``(k, i)`` and columns ``(l, j)``."""
    n_times, n = m.shape[0], m.shape[1]
    k = n // n_species
    return np.transpose(m.reshape(n_times, k, n_species, k, n_species), (0, 2, 1, 4, 3))
