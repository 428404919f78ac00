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

The package is split by job: :mod:`~kinetic.workflow.sweep.config` (the config schema and a
point's KMC inputs), :mod:`~kinetic.workflow.sweep.grid` (points, tasks and seeds),
:mod:`~kinetic.workflow.sweep.results` (block moments and their combination),
:mod:`~kinetic.workflow.sweep.worker` (the task a worker runs),
:mod:`~kinetic.workflow.sweep.store` (saved blocks) and :mod:`~kinetic.workflow.sweep.driver`
(:func:`run_sweep`).  Every public name is importable from ``kinetic.workflow.sweep``.
"""

from .config import PointConfig, SweepConfig, SweepKmcTable, SweepTable, kmc_inputs
from .driver import SweepError, run_sweep
from .grid import Sweep, SweepPoint, SweepTask
from .results import BlockResult, Moments, PointResult, replica_observables
from .worker import compiled_kernel_count, run_block, warm_up_kernels

__all__ = [
    "BlockResult",
    "Moments",
    "PointConfig",
    "PointResult",
    "Sweep",
    "SweepConfig",
    "SweepError",
    "SweepKmcTable",
    "SweepPoint",
    "SweepTable",
    "SweepTask",
    "compiled_kernel_count",
    "kmc_inputs",
    "replica_observables",
    "run_block",
    "run_sweep",
    "warm_up_kernels",
]
