"""Parameter sweeps: a grid of configs, each a KMC ensemble split into blocks of replicas.

A study config declares a sweep in its ``[sweep]`` table::

    [sweep]
    replicas = 256          # replicas per parameter point
    block = 32              # replicas per task (the last block of a point may be smaller)

    [sweep.grid]            # cartesian product over dotted config keys
    "model.x" = [0.3, 0.5, 0.7]
    "model.alpha" = [1.0, 2.0]
    "kmc.capacity" = [100, 400]

Any key of any table of the config can be swept (model, initial state, times, protocol, KMC
settings); the study seed cannot.  The work is split into *tasks*: one block of replicas of one
parameter point.  Block ``b`` of point ``p`` draws its replicas from
``SeedSequence(seed, spawn_key=(*H(p), b)).spawn(n_b)`` where ``H(p)`` is a SHA-256 digest of
the point's parameter values, so a task's numbers depend only on the study seed, the point and
the block -- not on the grid's other points, their order, the executor or the number of workers.
Changing ``block`` changes which replicas are drawn (the numbers change, the statistics do not).

:func:`run_sweep` sends the tasks to an executor (:mod:`kinetic.workflow.executors`: local threads
by default, or a Dask cluster), saves every finished block atomically, and, when all blocks of a
point are in, reduces them in block order -- so the result is the same bit for bit whoever
computed them and in whatever order they finished -- and writes the point's outputs.  An
interrupted sweep resumed with ``resume=True`` skips finished points and reuses saved blocks.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import os
import pickle
import socket
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from .._atomic import atomic_write_bytes, atomic_write_text
from ..acceleration import BondScaling
from ..trajectory import Trajectory
from .config import (
    Algorithm,
    BondScalingTable,
    ConfigError,
    EnsembleConfig,
    ProtocolTable,
    TimesTable,
    merge,
)
from .runs import jsonable as _plain
from .schema import parse, setting, to_dict

__all__ = [
    "BlockResult",
    "Moments",
    "PointConfig",
    "PointResult",
    "Sweep",
    "SweepConfig",
    "SweepError",
    "SweepPoint",
    "SweepTask",
    "compiled_kernel_count",
    "kmc_inputs",
    "replica_observables",
    "run_block",
    "run_sweep",
    "warm_up_kernels",
]


class SweepError(RuntimeError):
    """A sweep task failed or came back inconsistent (the message says which)."""


# ------------------------------------------------------------------ the config schema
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
        from ..kmc import counts_from_density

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
        super().validate()
        Sweep(self)  # every grid key and every point checked before any work


@dataclass(frozen=True)
class SweepPoint:
    """One parameter point: its swept values (dotted key -> value) and its full config."""

    values: Mapping[str, Any]
    config: Mapping[str, Any]

    @property
    def slug(self) -> str:
        """A file-name-safe, human-readable name, e.g. ``model.x=0.3_kmc.capacity=100``."""
        return "_".join(f"{key}={_format_value(v)}" for key, v in self.values.items())

    def seed_words(self) -> tuple[int, ...]:
        """Four 32-bit words hashed from the point's values (key order does not matter)."""
        canonical = json.dumps(_plain(dict(self.values)), sort_keys=True)
        digest = hashlib.sha256(canonical.encode()).digest()
        return tuple(int.from_bytes(digest[i : i + 4], "little") for i in range(0, 16, 4))


@dataclass(frozen=True)
class SweepTask:
    """One block of replicas of one point: everything a worker needs, as plain data."""

    key: str  # "<slug>/b<block>"
    config: Mapping[str, Any]
    block: int
    replicas: int
    entropy: int
    spawn_key: tuple[int, ...]

    @property
    def seed(self) -> np.random.SeedSequence:
        return np.random.SeedSequence(self.entropy, spawn_key=self.spawn_key)

    def fingerprint(self) -> str:
        parts = [_plain(dict(self.config)), self.block, self.replicas, self.entropy]
        return hashlib.sha256(repr([*parts, list(self.spawn_key)]).encode()).hexdigest()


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
        """Standard error of the mean (NaN for a single sample)."""
        if self.n < 2:
            return np.full(np.shape(self.mean), np.nan)
        return np.sqrt(self.m2 / (self.n - 1) / self.n)


def replica_observables(model, replicas: np.ndarray) -> dict[str, np.ndarray]:
    """Per-replica observables of densities (R, T, S, K): arrays (R, T) or (R, T, S).

    ``bulk_density`` (occupied volume, docs/physics.md "Compaction"), ``centre_of_mass`` per
    species and, for two species, ``segregation_index``.
    """
    from ..observables import bulk_density, centre_of_mass, segregation_index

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
        ``config`` (the point's full config) and ``blocks`` (their number).  ``stats`` holds
        ``events`` and ``replica_observables``, the per-replica observables of every block
        in block order (:func:`replica_observables`: arrays (n_replicas, n_times[,
        n_species])).
        """
        from ..protocol import Protocol

        settings = parse(PointConfig, self.point.config)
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
        stats = {"events": self.events, "replica_observables": dict(self.observables)}
        return Trajectory(
            self.times,
            self.density.mean,
            model.species_names,
            "success",
            metadata,
            sem=self.density.sem,
            stats=stats,
        )

    @classmethod
    def from_blocks(cls, point: SweepPoint, blocks: Sequence[BlockResult]) -> PointResult:
        density = blocks[0].density
        for block in blocks[1:]:
            density = density.combine(block.density)
        names = blocks[0].observables
        return cls(
            point,
            parse(TimesTable, point.config["times"], "times").build(),
            density,
            {name: np.concatenate([b.observables[name] for b in blocks]) for name in names},
            sum(b.events for b in blocks),
            {b.key: b.provenance() for b in blocks},
        )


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
        base = to_dict(config)
        del base["sweep"]
        self.grid: dict[str, list] = {}
        for key, values in table.grid.items():
            _check_grid_key(key, values)
            if len({json.dumps(_plain(v), sort_keys=True) for v in values}) != len(values):
                raise ConfigError(f'[sweep.grid] "{key}" lists a value twice')
            self.grid[key] = list(values)
        points, self._variants = [], set()
        for combo in itertools.product(*self.grid.values()):
            values = dict(zip(self.grid, combo, strict=True))
            merged = _with_overrides(base, values)
            try:
                settings = parse(PointConfig, merged)
            except ConfigError as exc:
                slug = SweepPoint(values, merged).slug
                raise ConfigError(f"sweep point {slug}: {exc}") from None
            points.append(SweepPoint(values, to_dict(settings)))
            accelerated = settings.kmc.acceleration == "bond-scaling"
            self._variants.add(settings.kmc.algorithm + ("+bond-scaling" if accelerated else ""))
        self.points: tuple[SweepPoint, ...] = tuple(points)
        slugs = [p.slug for p in self.points]
        if len(set(slugs)) != len(slugs):
            raise ConfigError(
                "[sweep.grid] values give two points the same name; make them distinct"
            )

    def block_sizes(self) -> list[int]:
        """Replicas in each block of a point: ``block`` each, the remainder last."""
        full, rest = divmod(self.replicas, self.block)
        return [self.block] * full + ([rest] if rest else [])

    def tasks(self, point: SweepPoint, seed: int) -> list[SweepTask]:
        """The tasks of ``point`` under study seed ``seed``."""
        words = point.seed_words()
        return [
            SweepTask(f"{point.slug}/b{b}", point.config, b, n, int(seed), (*words, b))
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


# ------------------------------------------------------------------ the task a worker runs
_KERNEL_MODULES = (
    "kinetic._kernels.kmc",
    "kinetic._kernels.kmc_composition",
    "kinetic._kernels.bond_scaling",
)


def compiled_kernel_count() -> int:
    """Number of compiled (or cache-loaded) specialisations of the KMC kernels in this process."""
    import importlib

    total = 0
    for name in _KERNEL_MODULES:
        module = importlib.import_module(name)
        for obj in vars(module).values():
            overloads = getattr(obj, "overloads", None)
            if isinstance(overloads, Mapping):
                total += len(overloads)
    return total


_WARM_LOCK = threading.Lock()


def warm_up_kernels(algorithms: Sequence[str] = ("tree",)) -> float:
    """Compile (or load from Numba's cache) the KMC kernels of ``algorithms`` in this process.

    ``algorithms`` lists kernel variants: an algorithm name, or ``"<algorithm>+bond-scaling"``
    for its accelerated specialisation.  Runs a tiny ensemble per variant (long enough for
    the scaling to start); later tasks in the same process then compile nothing.  Returns the
    seconds it took.
    """
    from ..acceleration import BondScaling
    from ..kmc import ALGORITHMS, simulate_kmc
    from ..model import Model

    start = time.perf_counter()
    model = Model.monodisperse(3, 0.5, alpha=1.0)
    with _WARM_LOCK:
        for variant in sorted(set(algorithms)):
            algorithm, _, accelerated = variant.partition("+")
            if algorithm not in ALGORITHMS or accelerated not in ("", "bond-scaling"):
                raise ValueError(
                    f"algorithm must be one of {ALGORITHMS} (optionally +bond-scaling), "
                    f"got {variant!r}"
                )
            simulate_kmc(
                model, np.array([4, 2, 0]), [0.5, 1.0, 100.0], capacity=8, seed=0, workers=1,
                algorithm=algorithm,
                acceleration=BondScaling(margin=1.0) if accelerated else None,
            )  # fmt: skip
    return time.perf_counter() - start


def kmc_inputs(config: PointConfig | Mapping):
    """(model, initial densities, times, protocol, KMC keyword arguments) of a point's config
    (a mapping is checked against :class:`PointConfig`).

    The initial densities are the KMC's whole-grain state, ``counts_from_density(model,
    [initial], capacity) / capacity``, so the KMC and its master equation start alike.
    """
    from ..kmc import counts_from_density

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


def run_block(task: SweepTask, cancel: threading.Event | None = None) -> BlockResult:
    """Run one task: ``task.replicas`` replicas of the point's KMC on one thread."""
    from ..kmc import simulate_kmc

    before = compiled_kernel_count()
    model, rho0, times, protocol, kwargs = kmc_inputs(task.config)
    run = simulate_kmc(
        model, rho0, times, replicas=task.replicas, seed=task.seed, workers=1,
        protocol=protocol, cancel=cancel, **kwargs,
    )  # fmt: skip
    return BlockResult(
        key=task.key,
        fingerprint=task.fingerprint(),
        density=Moments.of(run.replicas),
        observables=replica_observables(model, run.replicas),
        events=int(run.stats["events"]),
        wall_time=float(run.stats["wall_time"]),
        host=socket.gethostname(),
        pid=os.getpid(),
        worker=_worker_name(),
        compiled=compiled_kernel_count() - before,
    )


def _worker_name() -> str:
    import sys

    if "distributed" in sys.modules:
        try:
            from distributed import get_worker

            return str(get_worker().address)
        except ValueError:  # not inside a Dask worker
            pass
    return threading.current_thread().name


# ------------------------------------------------------------------ the driver
def run_sweep(
    ctx,
    sweep: Sweep,
    reduce_point: Callable[[Trajectory], None],
    executor,
) -> dict:
    """Run every task of ``sweep`` on ``executor`` and reduce each point as it completes.

    Parameters
    ----------
    ctx : kinetic.workflow.runs.RunContext
        The run: seed, output directory, resume state.  Point ``p`` is the task
        ``"point:<slug>"``; finished blocks are kept in ``blocks/`` until their point is done.
    sweep : Sweep
    reduce_point : callable
        Called in this process, once per point, with the point's :class:`kinetic.Trajectory`
        (:meth:`PointResult.trajectory`: blocks combined in block order; the point's values,
        slug and config in ``metadata["sweep"]``); it writes the point's outputs.  Which
        process computed each block goes to ``points/<slug>.blocks.json``.
    executor : kinetic.workflow.executors.LocalExecutor or DaskExecutor
        Or any object with ``kind``, ``address`` and ``run(tasks, on_result, *,
        algorithms)`` (optionally ``workers_info()``).

    Returns
    -------
    dict
        A record for ``meta.json``: executor, scheduler, points, tasks, what this invocation
        computed and reused, and per-task provenance (``computed``).
    """
    block_dir = ctx.outdir / "blocks"
    if not ctx.resume and block_dir.is_dir():
        for stale in block_dir.rglob("*.pkl"):
            stale.unlink()
    record = {
        "executor": executor.kind, "scheduler": executor.address, "points": len(sweep.points),
        "tasks": sweep.n_tasks, "points_skipped": 0, "blocks_reused": 0, "tasks_run": 0,
        "computed": {},
    }  # fmt: skip
    ctx.info["sweep"] = record
    # points finished by an earlier (resumed) run
    pending: dict[str, SweepTask] = {}
    waiting: dict[str, dict[int, BlockResult]] = {}
    by_slug = {}
    for point in sweep.points:
        name = f"point:{point.slug}"
        if ctx.done(name):
            record["points_skipped"] += 1
            record["computed"].update(_read_provenance(ctx.outdir, point))
            continue
        by_slug[point.slug] = point
        waiting[point.slug] = {}
        for task in sweep.tasks(point, ctx.seed):
            saved = _load_block(block_dir, task) if ctx.resume else None
            if saved is not None:
                waiting[point.slug][task.block] = saved
                record["blocks_reused"] += 1
            else:
                pending[task.key] = task
    n_blocks = len(sweep.block_sizes())

    def finish_point(slug: str) -> None:
        point, blocks = by_slug[slug], waiting.pop(slug)
        result = PointResult.from_blocks(point, [blocks[b] for b in range(n_blocks)])
        reduce_point(result.trajectory())
        # which worker computed which block: beside the CSVs, not in them (not reproducible)
        atomic_write_text(_provenance_path(ctx.outdir, point), json.dumps(result.blocks))
        ctx.finish(
            f"point:{slug}", values=dict(point.values), events=result.events,
            replicas=result.replicas,
        )  # fmt: skip
        record["computed"].update(result.blocks)
        for task in sweep.tasks(point, ctx.seed):
            _block_path(block_dir, task).unlink(missing_ok=True)

    for slug in [s for s, blocks in waiting.items() if len(blocks) == n_blocks]:
        finish_point(slug)

    bar = None
    if ctx.progress and pending:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(pending), desc=f"sweep ({executor.kind})", unit="task")

    def on_result(result: BlockResult) -> None:
        if bar is not None:
            bar.update()
        task = pending[result.key]
        if result.fingerprint != task.fingerprint():
            raise SweepError(f"task {task.key} came back from a different computation")
        atomic_write_bytes(_block_path(block_dir, task), pickle.dumps(result, protocol=5))
        record["tasks_run"] += 1
        slug = task.key.rsplit("/", 1)[0]
        waiting[slug][task.block] = result
        if len(waiting[slug]) == n_blocks:
            finish_point(slug)

    try:
        if pending:
            executor.run(list(pending.values()), on_result, algorithms=sweep.algorithms())
            info = getattr(executor, "workers_info", None)
            record["workers"] = info() if info is not None else {}
    finally:
        if bar is not None:
            bar.close()
    return record


def _provenance_path(outdir: Path, point: SweepPoint) -> Path:
    return outdir / "points" / f"{point.slug}.blocks.json"


def _read_provenance(outdir: Path, point: SweepPoint) -> dict:
    path = _provenance_path(outdir, point)
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def _block_path(block_dir: Path, task: SweepTask) -> Path:
    slug, block = task.key.rsplit("/", 1)
    return block_dir / slug / f"{block}.pkl"


def _load_block(block_dir: Path, task: SweepTask) -> BlockResult | None:
    path = _block_path(block_dir, task)
    if not path.is_file():
        return None
    try:
        result = pickle.loads(path.read_bytes())
    except (pickle.UnpicklingError, EOFError, AttributeError, ValueError):
        return None
    if not isinstance(result, BlockResult) or result.fingerprint != task.fingerprint():
        return None
    return result


# ------------------------------------------------------------------ helpers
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
