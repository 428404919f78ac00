"""Entropy densities S of one plane (paper Eqs. (4), (11), (17)).

``S'(rho) = log(g(rho)/f(rho))`` fixes S up to a constant; we take S(0) = 0.

* Identity activity with frustrated mobility ``g = d0 (1-u)^p exp(-a/(1-u))``:
  ``S = rho log d0 - p((1-rho) log(1-rho) + rho) + a log(1-rho) - rho log rho + rho``;
  for p = 1 this is ``rho log((1-rho)/rho) + (a-1) log(1-rho) + rho log d0`` (physics notes).
* Several species with identity activities and mobilities ``g_i = g_i(0) h(u)^{s_i}``:
  ``S = sum_i [rho_i log g_i(0) - rho_i (log rho_i - 1)] + int_0^u log h``; for the bidisperse
  model (paper Eq. (11)) ``u = rho^s + alpha rho^b`` and this is
  ``S = sum_i [-rho_i (log rho_i - 1)] - (1-u) log(1-u) - u + log(1-u)`` (see
  :meth:`kinetic.Model.entropy`).
* Any other single-species model: ``S(rho) = int_0^rho log(g/f)`` by a cached quadrature table.
"""

from __future__ import annotations

import numpy as np
from scipy.special import expit, logit, xlogy

_GAUSS_NODES, _GAUSS_WEIGHTS = np.polynomial.legendre.leggauss(10)


def frustrated_entropy(rho: np.ndarray, d0: float, alpha: float, power: float) -> np.ndarray:
    """Closed-form S for ``f = rho`` and ``g = d0 (1-rho)^power exp(-alpha/(1-rho))``."""
    rho = np.clip(np.asarray(rho, dtype=float), 0.0, 1.0)
    hole = 1.0 - rho
    with np.errstate(divide="ignore"):
        log_hole = np.where(hole > 0, np.log(np.where(hole > 0, hole, 1.0)), -np.inf)
    out = rho * np.log(d0) - power * (xlogy(hole, hole) + rho) - xlogy(rho, rho) + rho
    if alpha != 0.0:
        out = out + alpha * log_hole
    return out


def frustrated_volume_entropy(u: np.ndarray, power: float, alpha: float) -> np.ndarray:
    """``int_0^u log h`` for ``h(v) = (1-v)^power exp(-alpha v/(1-v))``, i.e.
    ``-power((1-u) log(1-u) + u) + alpha log(1-u) + alpha u``: the volume part of the entropy
    of species with frustrated mobilities ``g_i = g_i(0) h^{s_i}``."""
    u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
    hole = 1.0 - u
    with np.errstate(divide="ignore"):
        log_hole = np.where(hole > 0, np.log(np.where(hole > 0, hole, 1.0)), -np.inf)
    out = -power * (xlogy(hole, hole) + u) + alpha * u
    if alpha != 0.0:
        out = out + alpha * log_hole
    return out


class QuadratureEntropy:
    """``S(rho) = int_0^rho log(g/f)(s) ds`` for user-supplied f, g.

    The integrand is smooth in the logit variable ``z = log(s/(1-s))``, where the integrable
    singularities at both ends of [0, 1] become gentle.  S is tabulated once at nodes spaced 0.05
    in z on [-40, 36] by 10-point Gauss-Legendre per interval; a value is the table entry at the
    node below plus a 10-point rule from that node.  Below ``expit(-40)`` a rule with the
    substitution ``s = rho t^2`` is used; above ``expit(36) = 1 - 2.3e-16`` (the last two doubles
    below 1) the value at z = 36 is returned.  Relative accuracy is ~1e-12 for smooth f, g.
    """

    _Z_MIN, _Z_MAX, _STEP = -40.0, 36.0, 0.05

    def __init__(self, log_ratio):
        self._log_ratio = log_ratio
        self._nodes = np.arange(self._Z_MIN, self._Z_MAX + 0.5 * self._STEP, self._STEP)
        pieces = self._integrate_z(self._nodes[:-1], self._nodes[1:])
        head = self._integrate_near_zero(expit(self._Z_MIN))
        self._table = head + np.concatenate([[0.0], np.cumsum(pieces)])

    def _integrand_z(self, z):
        s = expit(z)
        return self._log_ratio(s) * s * (1.0 - s)

    def _integrate_z(self, a, b):
        half = 0.5 * (b - a)
        mid = 0.5 * (b + a)
        z = mid[..., None] + half[..., None] * _GAUSS_NODES
        return half * np.sum(_GAUSS_WEIGHTS * self._integrand_z(z), axis=-1)

    def _integrate_near_zero(self, rho):
        rho = np.asarray(rho, dtype=float)
        t = 0.5 * (_GAUSS_NODES + 1.0)
        s = rho[..., None] * t**2
        with np.errstate(divide="ignore", invalid="ignore"):
            vals = self._log_ratio(s) * 2.0 * t
        vals = np.where(s > 0, vals, 0.0)
        return rho * 0.5 * np.sum(_GAUSS_WEIGHTS * vals, axis=-1)

    def __call__(self, rho: np.ndarray) -> np.ndarray:
        rho = np.clip(np.asarray(rho, dtype=float), 0.0, 1.0)
        with np.errstate(divide="ignore"):
            z = logit(rho)
        low = z < self._Z_MIN
        zc = np.clip(z, self._Z_MIN, self._Z_MAX)
        index = np.minimum(((zc - self._Z_MIN) // self._STEP).astype(int), self._nodes.size - 2)
        out = self._table[index] + self._integrate_z(self._nodes[index], zc)
        return np.where(low, self._integrate_near_zero(np.where(low, rho, 0.0)), out)
