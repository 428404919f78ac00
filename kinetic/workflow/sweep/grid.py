"""The grid of a sweep: its parameter points and the tasks (blocks of replicas) of each."""

from __future__ import annotations

import functools
import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..runs import jsonable as _plain
from ..schema import parse, to_dict
from .config import PointConfig, SweepConfig, point_slug

__all__ = ["Sweep", "SweepPoint", "SweepTask"]


@dataclass(frozen=True)
class SweepPoint:
    """One parameter point: its swept values (dotted key -> value) and its full config,
    checked once (when the sweep's config was parsed) and kept typed."""

    values: Mapping[str, Any]
    settings: PointConfig

    @property
    def config(self) -> dict[str, Any]:
        """The point's config as plain TOML data (for files and fingerprints)."""
        return to_dict(self.settings)

    @functools.cached_property
    def times(self) -> np.ndarray:
        """The point's observation times (``[times]``)."""
        return self.settings.times.build()

    @property
    def slug(self) -> str:
        """A file-name-safe, human-readable name, e.g. ``model.x=0.3_kmc.capacity=100``."""
        return point_slug(self.values)

    def seed_words(self) -> tuple[int, ...]:
        """Four 32-bit words hashed from the point's values (key order does not matter)."""
        canonical = json.dumps(_plain(dict(self.values)), sort_keys=True)
        digest = hashlib.sha256(canonical.encode()).digest()
        return tuple(int.from_bytes(digest[i : i + 4], "little") for i in range(0, 16, 4))


@dataclass(frozen=True)
class SweepTask:
    """One block of replicas of one point: everything a worker needs (it pickles: the
    point's typed config, plain numbers)."""

    key: str  # "<slug>/b<block>"
    settings: PointConfig
    block: int
    replicas: int
    entropy: int
    spawn_key: tuple[int, ...]

    @property
    def config(self) -> dict[str, Any]:
        """The point's config as plain TOML data."""
        return to_dict(self.settings)

    @property
    def seed(self) -> np.random.SeedSequence:
        return np.random.SeedSequence(self.entropy, spawn_key=self.spawn_key)

    def fingerprint(self) -> str:
        parts = [_plain(dict(self.config)), self.block, self.replicas, self.entropy]
        return hashlib.sha256(repr([*parts, list(self.spawn_key)]).encode()).hexdigest()


class Sweep:
    """The grid, replicas and blocks a config's ``[sweep]`` table declares.

    Parameters
    ----------
    config : SweepConfig or mapping
        The whole study config, with a ``[sweep]`` table (a mapping is checked against
        :class:`SweepConfig`).  Every grid key must name a key of the point's tables, every
        value must suit that key, and every point must be a valid :class:`PointConfig`.
    """

    def __init__(self, config: SweepConfig | Mapping):
        if isinstance(config, Mapping):
            config = parse(SweepConfig, config)
        table = config.sweep
        self.replicas = table.replicas
        self.block = table.replicas if table.block is None else table.block
        self.grid: dict[str, list] = {key: list(v) for key, v in table.grid.items()}
        points, self._variants = [], set()
        for values, settings in config.grid_points:  # each point parsed once, by the config
            points.append(SweepPoint(values, settings))
            accelerated = settings.kmc.acceleration == "bond-scaling"
            self._variants.add(settings.kmc.algorithm + ("+bond-scaling" if accelerated else ""))
        self.points: tuple[SweepPoint, ...] = tuple(points)

    def block_sizes(self) -> list[int]:
        """Replicas in each block of a point: ``block`` each, the remainder last."""
        full, rest = divmod(self.replicas, self.block)
        return [self.block] * full + ([rest] if rest else [])

    def tasks(self, point: SweepPoint, seed: int) -> list[SweepTask]:
        """The tasks of ``point`` under study seed ``seed``."""
        words = point.seed_words()
        return [
            SweepTask(f"{point.slug}/b{b}", point.settings, b, n, int(seed), (*words, b))
            for b, n in enumerate(self.block_sizes())
        ]

    @property
    def n_tasks(self) -> int:
        return len(self.points) * len(self.block_sizes())

    def algorithms(self) -> set[str]:
        """The kernel variants the points run: an algorithm, ``+bond-scaling`` when
        accelerated (see :func:`warm_up_kernels`)."""
        return set(self._variants)

    def describe(self) -> dict:
        return {"replicas": self.replicas, "block": self.block, "grid": self.grid}
