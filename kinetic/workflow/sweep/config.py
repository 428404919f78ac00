"""The schema of a sweep study's config: a point's tables plus ``[sweep]``.

See :mod:`kinetic.workflow.sweep` for the grid, the tasks and the seeds.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

from ...acceleration import BondScaling
from ..config import Algorithm, BondScalingTable, EnsembleConfig, ProtocolTable
from ..schema import parse, setting

__all__ = ["PointConfig", "SweepConfig", "SweepKmcTable", "SweepTable", "kmc_inputs"]


@dataclass(frozen=True, kw_only=True)
class SweepKmcTable:
    """``[kmc]`` of a sweep: one KMC ensemble per point."""

    capacity: int = setting(doc="plane capacity L (sites per plane)", ge=1)
    algorithm: Algorithm = setting("tree", "KMC event selection (same law, different speed)")
    acceleration: Literal["none", "bond-scaling"] = setting(
        "none", "'none': the exact chain; 'bond-scaling': bond-symmetric rate scaling"
    )
    bond_scaling: BondScalingTable | None = setting(
        None, "settings of the bond scaling (with acceleration = 'bond-scaling')"
    )

    def validate(self) -> None:
        if self.acceleration == "none" and self.bond_scaling is not None:
            raise ValueError("[kmc.bond_scaling] is given but acceleration = 'none'")
        if self.acceleration != "none" and self.algorithm == "rejection":
            raise ValueError(
                "acceleration 'bond-scaling' needs algorithm 'tree' or 'composition', "
                "not 'rejection'"
            )

    def acceleration_settings(self) -> BondScaling | None:
        """The ``acceleration`` argument of :func:`kinetic.simulate_kmc`."""
        if self.acceleration == "none":
            return None
        return (self.bond_scaling or BondScalingTable()).build()


@dataclass(frozen=True, kw_only=True)
class PointConfig(EnsembleConfig):
    """One point of a sweep: a KMC ensemble (and its master equation)."""

    protocol: ProtocolTable | None = setting(None, "gravity changing in time")
    kmc: SweepKmcTable = setting(doc="the KMC ensemble of each point")

    def validate(self) -> None:
        from ...kmc import counts_from_density

        super().validate()
        model = self.model.build()
        counts_from_density(model, self.initial.build(model), self.kmc.capacity)


@dataclass(frozen=True, kw_only=True)
class SweepTable:
    """``[sweep]``: the grid and how the replicas are split into tasks."""

    replicas: int = setting(doc="replicas per parameter point", ge=1)
    block: int | None = setting(
        None, "replicas per task (default: all replicas of a point in one task)", ge=1
    )
    grid: dict[str, tuple] = setting(
        factory=dict, doc='cartesian product over dotted config keys: "table.key" = [values]'
    )


@dataclass(frozen=True, kw_only=True)
class SweepConfig(PointConfig):
    """A sweep study's config: a point's tables plus ``[sweep]``."""

    sweep: SweepTable = setting(doc="the parameter grid")

    def validate(self) -> None:
        from .grid import Sweep

        super().validate()
        Sweep(self)  # every grid key and every point checked before any work


def kmc_inputs(config: PointConfig | Mapping):
    """(model, initial densities, times, protocol, KMC keyword arguments) of a point's config
    (a mapping is checked against :class:`PointConfig`).

    The initial densities are the KMC's whole-grain state, ``counts_from_density(model,
    [initial], capacity) / capacity``, so the KMC and its master equation start alike.
    """
    from ...kmc import counts_from_density

    if isinstance(config, Mapping):
        config = parse(PointConfig, config)
    model = config.model.build()
    capacity = config.kmc.capacity
    start = counts_from_density(model, config.initial.build(model), capacity) / capacity
    kwargs = {
        "capacity": config.kmc.capacity,
        "algorithm": config.kmc.algorithm,
        "acceleration": config.kmc.acceleration_settings(),
    }
    protocol = None if config.protocol is None else config.protocol.build()
    return model, start, config.times.build(), protocol, kwargs
