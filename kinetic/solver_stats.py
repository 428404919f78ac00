"""What each solver reports about its own run: one documented type per solver.

:attr:`kinetic.Trajectory.stats` holds a :class:`KMCStats` (:func:`kinetic.simulate_kmc`), a
:class:`SweepPointStats` (a point of a parameter sweep, the ``sweep`` study), a
:class:`MasterStats` (:func:`kinetic.solve_master`) or a :class:`ContinuumStats`
(:func:`kinetic.solve_continuum`, :func:`kinetic.continuum_on_planes`);
:attr:`kinetic.LinearNoise.stats` a :class:`LinearNoiseStats` (:func:`kinetic.linear_noise`,
:func:`kinetic.linear_noise_stationary`).  Each is a frozen
dataclass whose fields are documented with their meaning, unit and shape; read them as
attributes (``traj.stats.events``).  Each is also a read-only mapping of its field names
(``traj.stats["events"]``, ``dict(traj.stats)``), in which the optional fields a run did not
fill (``None``: the acceleration fields of an exact KMC run) are left out, so that
``"bond_factors" in traj.stats`` says whether the run was accelerated.

Per-time arrays have one row per requested time; the rows a run did not reach (an early
stop) hold NaN, as in :attr:`kinetic.Trajectory.density`.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar

import numpy as np

__all__ = [
    "ContinuumStats",
    "KMCStats",
    "LinearNoiseStats",
    "MasterStats",
    "SolverStats",
    "SweepPointStats",
]

_OPTIONAL = {"optional": True}
#: fields that records of an earlier version kept in the metadata only (``metadata["capacity"]``,
#: ``metadata["replicas"]``): read from there once, when such a record is loaded
_FROM_METADATA = ("capacity", "replicas")


@dataclass(frozen=True, eq=False)
class SolverStats(Mapping):
    """Base of the solvers' statistics: a frozen dataclass that is also a read-only mapping
    of its fields (optional fields that are ``None`` left out).

    Two statistics are equal when they are of the same type and hold the same keys and
    values (arrays compared element by element, NaN equal to NaN).
    """

    #: the ``metadata["solver"]`` values whose trajectories carry this type (``"linear_noise"``
    #: for the stats of a :class:`kinetic.LinearNoise`, which has no metadata)
    SOLVERS: ClassVar[tuple[str, ...]] = ()

    def _keys(self) -> list[str]:
        return [
            f.name
            for f in fields(self)
            if not (f.metadata.get("optional") and getattr(self, f.name) is None)
        ]

    def __getitem__(self, key: str) -> Any:
        if isinstance(key, str) and key in self._keys():
            return getattr(self, key)
        raise KeyError(key)

    def __iter__(self) -> Iterator[str]:
        return iter(self._keys())

    def __len__(self) -> int:
        return len(self._keys())

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        if list(self) != list(other):
            return False
        return all(_same(self[key], other[key]) for key in self)

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        shown = ", ".join(f"{key}={_short(value)}" for key, value in self.items())
        return f"{type(self).__name__}({shown})"

    @classmethod
    def from_mapping(cls, values: Mapping) -> SolverStats:
        """The statistics a mapping of field names holds (a file's record, an old pickle).

        Raises ``ValueError`` naming the keys that are missing or unknown."""
        known = {f.name: f for f in fields(cls)}
        required = {name for name, f in known.items() if not f.metadata.get("optional")}
        missing = sorted(required - set(values))
        unknown = sorted(set(values) - set(known))
        if missing or unknown:
            raise ValueError(
                f"stats: a {cls.__name__} needs the keys {sorted(required)} (optional: "
                f"{sorted(set(known) - required)}); missing {missing}, unknown {unknown}"
            )
        return cls(**values)


def from_record(solver: object, values: Mapping, metadata: Mapping | None = None) -> Mapping:
    """``values`` as the statistics type of ``solver`` (``metadata["solver"]``, or
    ``"linear_noise"``): the first of that solver's types whose fields the keys fit, or
    ``values`` unchanged when none does (a hand-made trajectory, a file of an earlier
    version whose keys fit no type: it still loads, with its statistics as a plain dict).

    A record of an earlier version that lacks ``capacity`` or ``replicas`` takes them from
    ``metadata``, where that version kept them."""
    if isinstance(values, SolverStats) or not isinstance(values, Mapping):
        return values
    for cls in _TYPES:
        if solver not in cls.SOLVERS:
            continue
        record = dict(values)
        names = {f.name for f in fields(cls)}
        for key in _FROM_METADATA:
            if key in names and key not in record and isinstance(metadata, Mapping):
                if key in metadata:
                    record[key] = metadata[key]
        try:
            return cls.from_mapping(record)
        except (ValueError, TypeError):
            continue
    return values


@dataclass(frozen=True, eq=False, repr=False)
class KMCStats(SolverStats):
    """Statistics of :func:`kinetic.simulate_kmc`.

    The acceleration fields (from ``bond_factors`` on) are ``None`` for the exact chain
    (``acceleration=None``), and then not among the mapping's keys.

    Attributes
    ----------
    events : int
        Grain moves executed, summed over replicas and over every session of a checkpointed
        run (events).
    attempts : int
        Move attempts, accepted or not, of ``algorithm="rejection"`` (0 for the
        rejection-free algorithms), summed over replicas.
    session_events : int
        Grain moves executed in this call (events).
    wall_time : float
        Wall-clock time of this call (seconds).
    wall_time_total : float
        Wall-clock time of every session of a checkpointed run (seconds; ``wall_time``
        without a checkpoint).
    events_per_second : float
        ``session_events / wall_time`` (events per second; NaN for a zero wall time).
    workers : int
        Threads that ran the replicas.
    replicas_observed : list of int
        For each replica (length n_replicas), how many leading observation times it reached.
    capacity : int
        Sites per plane L of the run (``simulate_kmc(capacity=...)``): one grain moves a
        replica's density by 1/L (grains per site).
    replicas : int
        Replicas of the ensemble (``simulate_kmc(replicas=...)``; the first dimension of
        :attr:`kinetic.Trajectory.replicas`): with ``capacity``, the resolution
        ``1 / (capacity * replicas)`` of the mean density (:func:`kinetic.z_score`).
    bond_factors : ndarray, shape (n_times, n_planes - 1), optional
        Median over replicas of each bond's scaling factor (dimensionless, in (0, 1]) at each
        observation time.
    scaling_min : ndarray, shape (n_times,), optional
        Smallest factor of any bond of any replica (dimensionless).
    scaling_median : ndarray, shape (n_times,), optional
        Median over replicas of each replica's median bond factor (dimensionless).
    scaled_bonds : ndarray, shape (n_times,), optional
        Mean over replicas of the number of bonds with a factor < 1 (bonds).
    stages : int, optional
        Stages of the scaling clock, summed over replicas.
    guard_trips : int, optional
        Times the guard restarted the clock, summed over replicas (0 in a run that followed
        its schedule).
    scaling_error : ndarray, shape (n_times,), optional
        Estimated scaling error: the largest occupied-volume difference of any plane between
        the master equation with the run's bond factors and without (dimensionless,
        occupied volume fraction; :func:`kinetic.estimate_scaling_error`).
    scaling_error_density : ndarray, shape (n_times, n_species, n_planes), optional
        The signed density difference of that estimate (grains per site).
    scaling_error_lowest_planes_density : ndarray, shape (n_times,), optional
        Signed difference of ``lowest_planes_density`` (occupied volume fraction).
    scaling_error_bulk_density : ndarray, shape (n_times,), optional
        Signed difference of ``bulk_density`` (occupied volume fraction).
    scaling_error_energy : ndarray, shape (n_times,), optional
        Signed difference of ``energy`` (plane spacings x planes' worth).
    scaling_error_centre_of_mass : ndarray, shape (n_times, n_species), optional
        Signed difference of each species' ``centre_of_mass`` (planes).
    scaling_error_tolerance : float, optional
        ``BondScaling.tolerance`` the estimate was compared with (dimensionless).
    scaling_error_margin : float, optional
        The margin that met the tolerance: the run's own when it did, a doubled one when the
        search found it, ``inf`` when none did, NaN when the estimate failed.
    scaling_error_wall_time : float, optional
        Wall-clock time of the estimate (seconds).
    """

    SOLVERS: ClassVar[tuple[str, ...]] = ("kmc",)

    events: int
    attempts: int
    session_events: int
    wall_time: float
    wall_time_total: float
    events_per_second: float
    workers: int
    replicas_observed: list[int]
    capacity: int
    replicas: int
    bond_factors: np.ndarray | None = field(default=None, metadata=_OPTIONAL)
    scaling_min: np.ndarray | None = field(default=None, metadata=_OPTIONAL)
    scaling_median: np.ndarray | None = field(default=None, metadata=_OPTIONAL)
    scaled_bonds: np.ndarray | None = field(default=None, metadata=_OPTIONAL)
    stages: int | None = field(default=None, metadata=_OPTIONAL)
    guard_trips: int | None = field(default=None, metadata=_OPTIONAL)
    scaling_error: np.ndarray | None = field(default=None, metadata=_OPTIONAL)
    scaling_error_density: np.ndarray | None = field(default=None, metadata=_OPTIONAL)
    scaling_error_lowest_planes_density: np.ndarray | None = field(default=None, metadata=_OPTIONAL)
    scaling_error_bulk_density: np.ndarray | None = field(default=None, metadata=_OPTIONAL)
    scaling_error_energy: np.ndarray | None = field(default=None, metadata=_OPTIONAL)
    scaling_error_centre_of_mass: np.ndarray | None = field(default=None, metadata=_OPTIONAL)
    scaling_error_tolerance: float | None = field(default=None, metadata=_OPTIONAL)
    scaling_error_margin: float | None = field(default=None, metadata=_OPTIONAL)
    scaling_error_wall_time: float | None = field(default=None, metadata=_OPTIONAL)

    @property
    def accelerated(self) -> bool:
        """True for a run with ``acceleration`` (the optional fields are filled)."""
        return self.stages is not None


@dataclass(frozen=True, eq=False, repr=False)
class SweepPointStats(SolverStats):
    """Statistics of a point of a parameter sweep (the ``sweep`` study: the KMC ensemble of
    one grid point, run in blocks of replicas and combined in block order).

    The blocks keep moments of the densities, not per-replica densities, so the trajectory
    has no ``replicas`` array: ``replicas`` here counts them, and ``replica_observables``
    holds the observables of each one.  Timings and which worker ran which block are not
    statistics of the result (they differ between executors) and are not kept here.

    Attributes
    ----------
    events : int
        Grain moves executed, summed over every replica of every block (events).
    capacity : int
        Sites per plane L of the point's runs (the point's ``kmc.capacity``).
    replicas : int
        Replicas of the point, summed over its blocks: with ``capacity``, the resolution
        ``1 / (capacity * replicas)`` of the mean density (:func:`kinetic.z_score`).
    replica_observables : dict of str to ndarray
        Per-replica observables of every block, concatenated in block order:
        ``bulk_density`` (occupied volume fraction, dimensionless), shape (replicas,
        n_times); ``centre_of_mass`` (planes), shape (replicas, n_times, n_species); and, for
        two species, ``segregation_index`` (dimensionless), shape (replicas, n_times).
    """

    SOLVERS: ClassVar[tuple[str, ...]] = ("kmc",)

    events: int
    capacity: int
    replicas: int
    replica_observables: dict[str, np.ndarray]


@dataclass(frozen=True, eq=False, repr=False)
class MasterStats(SolverStats):
    """Statistics of :func:`kinetic.solve_master`.

    Attributes
    ----------
    nfev : int
        Right-hand-side evaluations.
    njev : int
        Jacobian evaluations.
    steps : int
        Accepted integrator steps (every method).
    rejected : int or None
        Rejected steps: counted by ``"rodas4"``, ``None`` for the scipy methods, which do not
        expose them.
    wall_time : float
        Wall-clock time of the call (seconds).
    mass_error : float
        Largest relative deviation of any species' mass from its initial value over the rows
        reached (dimensionless).
    clipped : float
        Largest round-off excursion below 0 removed from ``density`` (grains per site).
    method : str
        The integrator used (``"rodas4"``, ``"BDF"``, ``"Radau"`` or ``"LSODA"``; what
        ``method="auto"`` chose).
    """

    SOLVERS: ClassVar[tuple[str, ...]] = ("master",)

    nfev: int
    njev: int
    steps: int
    rejected: int | None
    wall_time: float
    mass_error: float
    clipped: float
    method: str


@dataclass(frozen=True, eq=False, repr=False)
class ContinuumStats(SolverStats):
    """Statistics of :func:`kinetic.solve_continuum` (and of :func:`kinetic.continuum_on_planes`,
    which keeps those of the PDE it samples).

    Attributes
    ----------
    nfev : int
        Right-hand-side evaluations.
    njev : int
        Jacobian evaluations.
    nlu : int
        LU decompositions.
    wall_time : float
        Wall-clock time of the call (seconds).
    mass_error : float
        Largest relative deviation of ``h sum_j u_j`` from its initial value over the rows
        reached (dimensionless).
    clipped : float
        Largest excursion outside [0, 1] removed from ``density``: ``max(clipped_below,
        clipped_above)`` (dimensionless, density).
    clipped_below : float
        Largest excursion below 0 removed.
    clipped_above : float
        Largest excursion above 1 removed.
    """

    SOLVERS: ClassVar[tuple[str, ...]] = ("continuum", "continuum_on_planes")

    nfev: int
    njev: int
    nlu: int
    wall_time: float
    mass_error: float
    clipped: float
    clipped_below: float
    clipped_above: float


@dataclass(frozen=True, eq=False, repr=False)
class LinearNoiseStats(SolverStats):
    """Statistics of :func:`kinetic.linear_noise` (and of :func:`kinetic.linear_noise_stationary`,
    which fills ``planes_kept`` only: the stepping fields are ``None`` there, and then not
    among the mapping's keys).

    Attributes
    ----------
    planes_kept : int
        Planes the expansion works on: the lowest ones up to one empty plane above the last
        plane that holds a volume fraction >= 1e-12 at some time (the planes above it have
        zero correction and covariance).
    steps : int, optional
        Integration steps of the time grid (steps).
    eigen_steps : int, optional
        Steps taken with the exact frozen-Jacobian exponential in the eigenbasis (steps).
    propagator_steps : int, optional
        Steps taken with the same exact step by scaling and squaring (steps).
    rk4_steps : int, optional
        Steps taken with classical Runge-Kutta substeps of the ODEs themselves (steps): 0 by
        default, where every step is the frozen-Jacobian scheme's (they remain as a check of
        that scheme in the test suite).
    rk4_substeps : int, optional
        Runge-Kutta substeps, summed over those steps (substeps).
    planes_stepped : list of int, optional
        ``[fewest, most]``: the fewest and most planes a step worked on (planes).
    wall_time : float, optional
        Wall-clock time of the call (seconds).
    """

    SOLVERS: ClassVar[tuple[str, ...]] = ("linear_noise",)

    planes_kept: int
    steps: int | None = field(default=None, metadata=_OPTIONAL)
    eigen_steps: int | None = field(default=None, metadata=_OPTIONAL)
    propagator_steps: int | None = field(default=None, metadata=_OPTIONAL)
    rk4_steps: int | None = field(default=None, metadata=_OPTIONAL)
    rk4_substeps: int | None = field(default=None, metadata=_OPTIONAL)
    planes_stepped: list[int] | None = field(default=None, metadata=_OPTIONAL)
    wall_time: float | None = field(default=None, metadata=_OPTIONAL)


#: the types :func:`from_record` tries, in turn, for a record of their solver
_TYPES: tuple[type[SolverStats], ...] = (
    KMCStats,
    SweepPointStats,
    MasterStats,
    ContinuumStats,
    LinearNoiseStats,
)


def _same(a: object, b: object) -> bool:
    if isinstance(a, Mapping) and isinstance(b, Mapping):
        return list(a) == list(b) and all(_same(a[key], b[key]) for key in a)
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        if a.shape != b.shape:
            return False
        return bool(np.array_equal(a, b, equal_nan=a.dtype.kind in "fc"))
    if isinstance(a, float) and isinstance(b, float) and a != a and b != b:
        return True
    return bool(a == b)


def _short(value: object) -> str:
    if isinstance(value, np.ndarray):
        return f"<array {value.shape}>"
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{key!r}: {_short(item)}" for key, item in value.items()) + "}"
    return repr(value)
