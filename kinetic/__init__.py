"""kinetic: the N-planes model of granular compaction and segregation (Caglioti & Loreto).

Three solvers over one model description: the master equation (:func:`solve_master`), the
kinetic Monte Carlo of individual grains (:func:`simulate_kmc`) and the continuum PDE
(:func:`solve_continuum`), all returning a :class:`Trajectory`.  At finite plane capacity L the
chain's exact stationary law (:func:`stationary_law`) and its system-size expansion
(:func:`linear_noise`: covariances and the 1/L correction of the mean) say what the KMC
should find.  Every result converts to an :class:`xarray.Dataset` (``to_xarray``) and saves to
netCDF-4 (:func:`save`, :func:`load`); :func:`open_run` reads a study's output folder.
"""

from ._ensemble import Cancelled, Interrupted
from ._version import __version__
from .acceleration import BondScaling
from .activity_mobility import FrustratedMobility, Identity, UserFunction
from .comparison import compare, standard_error, z_score
from .continuum import (
    cell_centres,
    continuum_dissipation,
    continuum_free_energy,
    continuum_on_planes,
    continuum_stationary,
    solve_continuum,
)
from .fits import ei_law, fit_compaction_laws, inverse_ei, knight_law, kww_law, loglog_slope
from .kmc import simulate_kmc
from .lyapunov import entropy_slope, free_energy, free_energy_rate
from .master import ColumnTooShortWarning, NegativeDensityWarning, solve_master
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
from .scaling_error import ScalingErrorWarning, estimate_scaling_error
from .solver_stats import (
    ContinuumStats,
    KMCStats,
    LinearNoiseStats,
    MasterStats,
    SolverStats,
    SweepPointStats,
)
from .storage import Run, load, load_model, open_run, save
from .theory.exact_law import StationaryLaw, stationary_law
from .theory.linear_noise import LinearNoise, linear_noise, linear_noise_stationary
from .theory.mean_field import stationary_profile, step_profile
from .trajectory import Status, Trajectory
from .whole_grains import FractionalGrainsWarning, counts_from_density

__all__ = [
    "BondScaling",
    "Cancelled",
    "ColumnTooShortWarning",
    "ContinuumStats",
    "FractionalGrainsWarning",
    "FrustratedMobility",
    "Identity",
    "Interrupted",
    "KMCStats",
    "LinearNoise",
    "LinearNoiseStats",
    "MasterStats",
    "Model",
    "NegativeDensityWarning",
    "Protocol",
    "Run",
    "ScalingErrorWarning",
    "SolverStats",
    "Species",
    "StationaryLaw",
    "Status",
    "SweepPointStats",
    "Trajectory",
    "UserFunction",
    "__version__",
    "bottom_density",
    "bulk_density",
    "cell_centres",
    "centre_of_mass",
    "compare",
    "continuum_dissipation",
    "continuum_free_energy",
    "continuum_on_planes",
    "continuum_stationary",
    "counts_from_density",
    "ei_law",
    "energy",
    "entropy_slope",
    "estimate_scaling_error",
    "fit_compaction_laws",
    "free_energy",
    "free_energy_rate",
    "inverse_ei",
    "knight_law",
    "kww_law",
    "linear_noise",
    "linear_noise_stationary",
    "load",
    "load_model",
    "loglog_slope",
    "lowest_planes_density",
    "mass",
    "open_run",
    "save",
    "segregation_index",
    "simulate_kmc",
    "solve_continuum",
    "solve_master",
    "standard_error",
    "stationary_law",
    "stationary_profile",
    "step_profile",
    "z_score",
]
