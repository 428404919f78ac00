"""The schema of a sweep study's config: a point's tables plus ``[sweep]``.

See :mod:`kinetic.workflow.sweep` for the grid, the tasks and the seeds.
"""

from __future__ import annotations

import functools
import itertools
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from ..config import (
    AccelerationKeys,
    Algorithm,
    ConfigError,
    EnsembleConfig,
    ProtocolTable,
    merge,
)
from ..runs import jsonable
from ..schema import parse, setting, to_dict

__all__ = [
    "PointConfig", "SweepConfig", "SweepKmcTable", "SweepTable", "kmc_inputs", "point_slug",
]  # fmt: skip


@dataclass(frozen=True, kw_only=True)
class _KmcKeys:
    capacity: int = setting(doc="plane capacity L (sites per plane)", ge=1)
    algorithm: Algorithm = setting("tree", "KMC event selection (same law, different speed)")


@dataclass(frozen=True, kw_only=True)
class SweepKmcTable(AccelerationKeys, _KmcKeys):
    """``[kmc]`` of a sweep: one KMC ensemble per point (``acceleration`` and
    ``[kmc.bond_scaling]``: :class:`~kinetic.workflow.config.AccelerationKeys`).

    The keys run capacity, algorithm, acceleration (the base listed last comes first): the
    order of the point's plain data, and so of its tasks' fingerprints, as before."""


@dataclass(frozen=True, kw_only=True)
class PointConfig(EnsembleConfig):
    """One point of a sweep: a KMC ensemble (and its master equation)."""

    protocol: ProtocolTable | None = setting(None, "gravity changing in time")
    kmc: SweepKmcTable = setting(doc="the KMC ensemble of each point")

    def validate(self) -> None:
        from ...whole_grains import counts_from_density

        super().validate()
        model = self.model.build()
        counts_from_density(model, self.initial.build(model), capacity=self.kmc.capacity)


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
        super().validate()
        _ = self.grid_points  # every grid key and every point checked before any work

    @functools.cached_property
    def grid_points(self) -> tuple[tuple[dict[str, Any], PointConfig], ...]:
        """Every point of the grid: its swept values (dotted key -> value) and its config,
        checked as a :class:`PointConfig` (computed once, when the config is checked)."""
        base = to_dict(self)
        del base["sweep"]
        for key, values in self.sweep.grid.items():
            _check_grid_key(key, values)
            if len({json.dumps(jsonable(v), sort_keys=True) for v in values}) != len(values):
                raise ConfigError(f'[sweep.grid] "{key}" lists a value twice')
        points = []
        for combo in itertools.product(*self.sweep.grid.values()):
            values = dict(zip(self.sweep.grid, combo, strict=True))
            try:
                settings = parse(PointConfig, _with_overrides(base, values))
            except ConfigError as exc:
                raise ConfigError(f"sweep point {point_slug(values)}: {exc}") from None
            points.append((values, settings))
        slugs = [point_slug(values) for values, _ in points]
        if len(set(slugs)) != len(slugs):
            raise ConfigError(
                "[sweep.grid] values give two points the same name; make them distinct"
            )
        return tuple(points)


def point_slug(values: Mapping[str, Any]) -> str:
    """A file-name-safe, human-readable name of a point, e.g. ``model.x=0.3_kmc.capacity=100``."""
    return "_".join(f"{key}={_format_value(v)}" for key, v in values.items())


def _check_grid_key(key: str, values: Sequence) -> None:
    """Refuse a grid key that names no key of a point's tables, or values that do not suit
    it (each value is checked as the key's own value would be)."""
    parts = key.split(".")
    if len(parts) < 2 or not all(parts):
        raise ConfigError(
            f'[sweep.grid] key "{key}" must be "table.key" naming a key of a config table; '
            "the seed and study cannot be swept"
        )
    for value in values:
        try:
            parse(PointConfig, _with_overrides({}, {key: value}), partial=True)
        except ConfigError as exc:
            raise ConfigError(f'[sweep.grid] "{key}": {exc}') from None


def _with_overrides(base: Mapping, values: Mapping[str, Any]) -> dict:
    overrides: dict = {}
    for key, value in values.items():
        *path, leaf = key.split(".")
        node = overrides
        for part in path:
            node = node.setdefault(part, {})
        node[leaf] = value
    return merge(base, overrides)


def _format_value(value) -> str:
    if isinstance(value, list):
        return ",".join(_format_value(v) for v in value)
    text = repr(value) if isinstance(value, float) else str(value)
    return "".join(c if c.isalnum() or c in "-+.,e" else "-" for c in text)


def kmc_inputs(config: PointConfig | Mapping):
    """(model, initial densities, times, protocol, KMC keyword arguments) of a point's config.

    The sweep passes the point's :class:`PointConfig`, parsed once with the sweep's config;
    a mapping (plain TOML data, e.g. a point's config read back from a file) is checked
    against :class:`PointConfig` first.

    The initial densities are the KMC's whole-grain state, ``counts_from_density(model,
    [initial], capacity=capacity) / capacity``, so the KMC and its master equation start alike.
    """
    from ...whole_grains import counts_from_density

    if isinstance(config, Mapping):
        config = parse(PointConfig, config)
    model = config.model.build()
    capacity = config.kmc.capacity
    start = counts_from_density(model, config.initial.build(model), capacity=capacity) / capacity
    kwargs = {
        "capacity": config.kmc.capacity,
        "algorithm": config.kmc.algorithm,
        "acceleration": config.kmc.acceleration_settings(),
    }
    protocol = None if config.protocol is None else config.protocol.build()
    return model, start, config.times.build(), protocol, kwargs
