"""kinetic: the N-planes model of granular compaction and segregation (Caglioti & Loreto).

Three solvers over one model description: the master equation (:func:`solve_master`), the
kinetic Monte Carlo of individual grains (:func:`simulate_kmc`) and the continuum PDE
(:func:`solve_continuum`), all returning a :class:`Trajectory`.
"""

from .functions import FrustratedMobility, Identity, UserFunction
from .lyapunov import entropy_slope, free_energy, free_energy_rate
from .master import ColumnTooShortWarning, solve_master
from .model import Model, Species
from .observables import (
    bottom_density,
    bulk_density,
    centre_of_mass,
    energy,
    lowest_planes_density,
    mass,
    segregation_index,
)
from .protocol import Protocol
from .stationary import stationary_profile, step_profile
from .trajectory import Trajectory

__version__ = "0.1.0"

__all__ = [
    "ColumnTooShortWarning",
    "FrustratedMobility",
    "Identity",
    "Model",
    "Protocol",
    "Species",
    "Trajectory",
    "UserFunction",
    "__version__",
    "bottom_density",
    "bulk_density",
    "centre_of_mass",
    "energy",
    "entropy_slope",
    "free_energy",
    "free_energy_rate",
    "lowest_planes_density",
    "mass",
    "segregation_index",
    "solve_master",
    "stationary_profile",
    "step_profile",
]
