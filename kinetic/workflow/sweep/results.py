"""What a sweep's tasks return and how the blocks of a point are combined, in block order."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from ...comparison import standard_error_of_moments
from ...solver_stats import SweepPointStats
from ...trajectory import Trajectory
from .grid import SweepPoint

__all__ = ["BlockResult", "Moments", "PointResult", "replica_observables"]


@dataclass(frozen=True)
class Moments:
    """Count, mean and sum of squared deviations of samples, combined exactly in a fixed order.

    Chan, Golub & LeVeque's pairwise update; combining the same blocks in the same order gives
    the same bits, whoever computed them.
    """

    n: int
    mean: np.ndarray
    m2: np.ndarray

    @classmethod
    def of(cls, samples: np.ndarray) -> Moments:
        """Moments over axis 0 of ``samples``."""
        mean = samples.mean(axis=0)
        return cls(int(samples.shape[0]), mean, ((samples - mean) ** 2).sum(axis=0))

    def combine(self, other: Moments) -> Moments:
        n = self.n + other.n
        delta = other.mean - self.mean
        mean = self.mean + delta * (other.n / n)
        m2 = self.m2 + other.m2 + delta**2 * (self.n * other.n / n)
        return Moments(n, mean, m2)

    @property
    def sem(self) -> np.ndarray:
        """Standard error of the mean (NaN for a single sample; 0 below round-off)."""
        return standard_error_of_moments(self.n, self.m2, self.mean)


def replica_observables(model, replicas: np.ndarray) -> dict[str, np.ndarray]:
    """Per-replica observables of densities (R, T, S, K): arrays (R, T) or (R, T, S).

    ``bulk_density`` (occupied volume, physics notes "Compaction"), ``centre_of_mass`` per
    species and, for two species, ``segregation_index``.
    """
    from ...observables import bulk_density, centre_of_mass, segregation_index

    out = {
        "bulk_density": bulk_density(model, replicas),
        "centre_of_mass": centre_of_mass(model, replicas),
    }
    if model.n_species == 2:
        out["segregation_index"] = segregation_index(model, replicas)
    return out


@dataclass(frozen=True)
class BlockResult:
    """What a task returns: the block's density moments, its per-replica observables, and
    where and how it was computed.  Small: O(T S K), not O(replicas T S K)."""

    key: str
    fingerprint: str
    density: Moments  # over the block's replicas, arrays (n_times, n_species, n_planes)
    observables: Mapping[str, np.ndarray]  # per replica: (n_replicas, n_times[, n_species])
    events: int
    wall_time: float
    host: str
    pid: int
    worker: str
    compiled: int  # Numba compilations that happened inside this task

    def provenance(self) -> dict:
        return {
            "host": self.host, "pid": self.pid, "worker": self.worker,
            "compiled": self.compiled, "replicas": self.density.n,
            "events": self.events, "wall_time": self.wall_time,
        }  # fmt: skip


@dataclass(frozen=True)
class PointResult:
    """All blocks of one point, combined in block order.

    Attributes
    ----------
    density : Moments
        Of the per-replica densities: ``density.mean``, ``density.sem``, shape
        (n_times, n_species, n_planes).
    observables : mapping
        Per-replica observables of all blocks, concatenated in block order.
    """

    point: SweepPoint
    times: np.ndarray
    density: Moments
    observables: Mapping[str, np.ndarray]
    events: int
    blocks: Mapping[str, dict] = field(default_factory=dict)

    @property
    def replicas(self) -> int:
        return self.density.n

    def trajectory(self) -> Trajectory:
        """The point as a :class:`kinetic.Trajectory`, like :func:`kinetic.simulate_kmc`'s.

        ``times`` the point's observation times, ``density`` and ``sem`` the ensemble mean
        and its standard error over all replicas (bit for bit ``density.mean`` and
        ``density.sem``), ``status`` ``"success"``; ``replicas`` is None (the blocks keep
        moments, not per-replica densities).  ``metadata`` holds the model, protocol and KMC
        settings as ``simulate_kmc``'s does (``replicas`` the number of replicas) and
        ``metadata["sweep"]`` the point: ``values`` (dotted key -> value), ``slug``,
        ``config`` (the point's full config) and ``blocks`` (their number).  ``model`` is the
        point's model; ``stats`` a :class:`kinetic.SweepPointStats`: ``events``,
        ``capacity``, ``replicas`` and ``replica_observables``, the per-replica observables
        of every block in block order (:func:`replica_observables`: arrays (n_replicas,
        n_times[, n_species])).
        """
        from ...protocol import Protocol

        settings = self.point.settings
        model = settings.model.build()
        protocol = None if settings.protocol is None else settings.protocol.build()
        acceleration = settings.kmc.acceleration_settings()
        metadata = {
            "solver": "kmc",
            "model": model.describe(),
            "protocol": Protocol.resolve(protocol, model.x, model.n_species).describe(),
            "capacity": settings.kmc.capacity,
            "replicas": self.replicas,
            "algorithm": settings.kmc.algorithm,
            "acceleration": None if acceleration is None else acceleration.describe(),
            "sweep": {
                "values": dict(self.point.values),
                "slug": self.point.slug,
                "config": dict(self.point.config),
                "blocks": len(self.blocks),
            },
        }
        stats = SweepPointStats(
            events=self.events,
            capacity=settings.kmc.capacity,
            replicas=self.replicas,
            replica_observables=dict(self.observables),
        )
        return Trajectory(
            self.times,
            self.density.mean,
            model.species_names,
            "success",
            metadata,
            sem=self.density.sem,
            stats=stats,
            model=model,
        )

    @classmethod
    def from_blocks(cls, point: SweepPoint, blocks: Sequence[BlockResult]) -> PointResult:
        density = blocks[0].density
        for block in blocks[1:]:
            density = density.combine(block.density)
        names = blocks[0].observables
        return cls(
            point,
            point.times,
            density,
            {name: np.concatenate([b.observables[name] for b in blocks]) for name in names},
            sum(b.events for b in blocks),
            {b.key: b.provenance() for b in blocks},
        )
