"""The bridge from a model to the KMC kernels: every rate tabulated over integer occupancies.

Plane occupancies are integers 0..L, so the activity ``L f_i(n/L)`` and the mobility
``g_i(u/L)`` of every species - built-in or user-supplied - are tabulated once, outside the
kernels, which then never call Python (see :mod:`kinetic._kernels.kmc` for how they are used).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .activity_mobility import Identity
from .model import Model

__all__ = ["RateTables", "rate_tables"]


@dataclass(frozen=True)
class RateTables:
    """The KMC's rate tables of a model at plane capacity L (read by every kernel)."""

    act: np.ndarray  # (S, L+1): L f_i(n/L)
    mob: np.ndarray  # (S, L+1): g_i(u/L), zero where size_i + u > L
    sizes: np.ndarray  # (S,) int64


def rate_tables(model: Model, capacity: int) -> RateTables:
    """Tabulate activities and mobilities of ``model`` over occupancies 0..``capacity``.

    Raises ``ValueError`` for grain sizes that are not whole sites, activities that are not
    finite rates >= 0, and mobilities that are not acceptance probabilities <= 1.
    """
    occupancy = np.arange(capacity + 1)
    frac = occupancy / capacity
    sizes = model.sizes
    if np.any(sizes != np.round(sizes)) or np.any(sizes < 1):
        raise ValueError(f"the KMC needs whole-site grain sizes (alpha integer), got {sizes}")
    sizes = sizes.astype(np.int64)
    act = np.empty((model.n_species, capacity + 1))
    mob = np.empty((model.n_species, capacity + 1))
    for i, sp in enumerate(model.species):
        if isinstance(sp.activity, Identity):
            act[i] = occupancy.astype(float)  # exactly n: one clock per grain
        else:
            act[i] = capacity * sp.activity(frac)
        mob[i] = sp.mobility(frac)
        mob[i, occupancy + sizes[i] > capacity] = 0.0
    if not np.all(np.isfinite(act)) or np.any(act < 0):
        raise ValueError("f must give finite rates L f(n/L) >= 0 on the occupancy grid")
    worst = float(np.max(mob))
    if not np.isfinite(worst) or worst > 1.0 + 1e-12:
        raise ValueError(
            f"mobility g(u) must be an acceptance probability <= 1 on [0, 1], max is {worst:.6g}"
            " (for Model.monodisperse this needs d0 <= exp(alpha))"
        )
    return RateTables(act, np.minimum(mob, 1.0), sizes)
