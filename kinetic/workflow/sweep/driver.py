"""The sweep's driver: tasks to an executor, blocks saved as they finish, points reduced."""

from __future__ import annotations

import json
import pickle
from collections.abc import Callable

from ..._atomic import atomic_write_bytes, atomic_write_text
from ...trajectory import Trajectory
from .grid import Sweep, SweepTask
from .results import BlockResult, PointResult
from .store import block_path, load_block, provenance_path, read_provenance

__all__ = ["SweepError", "run_sweep"]


class SweepError(RuntimeError):
    """A sweep task failed or came back inconsistent (the message says which)."""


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
    # Points finished by an earlier (resumed) run.  A point is a resumable task, but not one
    # RunContext.task can run: its blocks finish on the executor's workers, in any order, and
    # the point completes in on_result when its last block arrives; so the driver marks it
    # with ctx.done / ctx.finish itself (the same records RunContext.task keeps).
    pending: dict[str, SweepTask] = {}
    waiting: dict[str, dict[int, BlockResult]] = {}
    by_slug = {}
    for point in sweep.points:
        name = f"point:{point.slug}"
        if ctx.done(name):
            record["points_skipped"] += 1
            record["computed"].update(read_provenance(ctx.outdir, point))
            continue
        by_slug[point.slug] = point
        waiting[point.slug] = {}
        for task in sweep.tasks(point, ctx.seed):
            saved = load_block(block_dir, task) if ctx.resume else None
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
        atomic_write_text(provenance_path(ctx.outdir, point), json.dumps(result.blocks))
        ctx.finish(
            f"point:{slug}", values=dict(point.values), events=result.events,
            replicas=result.replicas,
        )  # fmt: skip
        record["computed"].update(result.blocks)
        for task in sweep.tasks(point, ctx.seed):
            block_path(block_dir, task).unlink(missing_ok=True)

    for slug in [s for s, blocks in waiting.items() if len(blocks) == n_blocks]:
        finish_point(slug)

    bar = None
    if ctx.progress and pending:
        from ..._progress import Reporter

        label = f"{ctx.study}: sweep tasks ({executor.kind})"
        bar = Reporter(label, len(pending), unit="task", interval=ctx.progress_interval)

    def on_result(result: BlockResult) -> None:
        if bar is not None:
            bar.update()
        task = pending[result.key]
        if result.fingerprint != task.fingerprint():
            raise SweepError(f"task {task.key} came back from a different computation")
        atomic_write_bytes(block_path(block_dir, task), pickle.dumps(result, protocol=5))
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
