"""The Lyapunov functional of the N-planes model (paper Eqs. (3), (10), (14)).

    F = sum_k [ sum_i gamma_i k rho^i_k - S(rho_k) ],   gamma_i = log(1/x_i),
    dF/dt = - sum_{i,k} (A^i_k - B^i_k) log(A^i_k / B^i_k) <= 0     (term by term).

The energy counts grains, not volume (physics notes "Lyapunov functional": the paper's
``gamma n rho_k`` with ``rho = rho^s + alpha rho^b`` is a typo).  At stationarity every bond has
``dS/dE = S'_i(k+1) - S'_i(k) = gamma_i`` (paper Eqs. (14), (15)).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from .model import Model
from .observables import profiles as _density
from .observables import with_density_parameters

if TYPE_CHECKING:
    from .trajectory import Trajectory

__all__ = ["entropy_slope", "free_energy", "free_energy_rate"]


def _gamma(model: Model) -> np.ndarray:
    if np.any(model.x == 0.0):
        raise ValueError("x must be > 0: at x = 0 gamma = log(1/x) is infinite (use the energy)")
    return model.gamma


@with_density_parameters
def free_energy(model: Model, density: ArrayLike | Trajectory) -> np.ndarray:
    """F of paper Eqs. (3), (10): dimensionless, per site of a plane.

    {parameters}

    Returns
    -------
    ndarray or float
        Dimensionless F per site of a plane, of the leading shape (a float for one
        profile).
    """
    rho = _density(model, density)
    gamma = _gamma(model)
    k = np.arange(model.n_planes)
    energy = np.einsum("i,...ik,k->...", gamma, rho, k)
    out = energy - model.entropy(rho).sum(axis=-1)
    return out[()] if np.ndim(out) == 0 else out


@with_density_parameters
def free_energy_rate(model: Model, density: ArrayLike | Trajectory) -> np.ndarray:
    """The exact dF/dt = -sum (A - B) log(A/B) <= 0 along the master equation.

    {parameters}

    Returns
    -------
    ndarray or float
        dF/dt <= 0 per unit time t, of the leading shape (a float for one profile);
        -inf where a bond carries a current one way only.
    """
    rho = _density(model, density)
    _gamma(model)
    up, down = model.currents(np.clip(rho, 0.0, None))
    # (A - B)(log A - log B) >= 0 term by term (not the expanded A log A - ... form, whose
    # O(A log A) pieces cancel to round-off noise of either sign near equilibrium); a bond
    # with exactly one zero current produces entropy at an infinite rate.
    both = (up > 0) & (down > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        term = np.where(
            both,
            (up - down) * (np.log(np.where(both, up, 1.0)) - np.log(np.where(both, down, 1.0))),
            np.where((up == 0) & (down == 0), 0.0, np.inf),
        )
    out = -term.sum(axis=(-2, -1))
    return out[()] if np.ndim(out) == 0 else out


@with_density_parameters
def entropy_slope(model: Model, density: ArrayLike | Trajectory) -> np.ndarray:
    """dS/dE of paper Eq. (14) for every bond and species: ``S'_i(k+1) - S'_i(k)``.

    Returns shape (..., n_species, n_planes - 1); equals ``log(1/x_i)`` at stationarity
    (paper Eq. (15)).  Bonds touching an empty plane give +inf.

    {parameters}

    Returns
    -------
    ndarray
        Shape (..., n_species, n_planes - 1); +inf on bonds touching an empty plane.
    """
    rho = _density(model, density)
    slope = model.log_ratio(rho)
    with np.errstate(invalid="ignore"):
        return np.diff(slope, axis=-1)
