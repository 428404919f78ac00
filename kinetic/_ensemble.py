"""Running independent replicas on worker threads, with checkpoints, budgets and signals.

Replicas only pause *between* kernel calls, and the kernels return at points fixed by the
chain alone (observation times, protocol switches, every ``BLOCK_EVENTS`` events), so a run
that is paused, pickled and resumed draws exactly the same random numbers as one that never
stopped: resumed results are identical bit for bit.
"""

from __future__ import annotations

import pickle
import signal
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from ._atomic import atomic_write_bytes
from ._identity import changes

__all__ = ["Cancelled", "EnsembleOutcome", "Interrupted", "run_ensemble"]


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM stopped an ensemble; ``checkpoint`` says where its state was saved."""

    def __init__(self, signum: int, checkpoint: Path | None):
        self.signum = signum
        self.checkpoint = checkpoint
        where = f"; state saved to {checkpoint}" if checkpoint else ""
        super().__init__(f"interrupted by {signal.Signals(signum).name}{where}")


class Cancelled(RuntimeError):
    """The ``cancel`` event of an ensemble was set from another thread; the run was abandoned
    (after saving its checkpoint, if it has one)."""


class EnsembleOutcome:
    """Per-replica results (finished) and states (paused or not started = None)."""

    def __init__(
        self, finished: dict, partial: dict, replicas: int, reason: str | None, spent: float
    ):
        self.finished, self.partial = finished, partial
        self.replicas, self.reason = replicas, reason
        self.spent = spent  # wall seconds over every session of the run, this one included

    @property
    def complete(self) -> bool:
        return len(self.finished) == self.replicas


def run_ensemble(
    make: Callable[[int], object],
    replicas: int,
    workers: int,
    *,
    progress: bool = False,
    checkpoint: Path | None = None,
    checkpoint_interval: float = 300.0,
    max_wall_time: float | None = None,
    fingerprint: str = "",
    n_chunks: int = 1,
    cancel: threading.Event | None = None,
    label: str | None = None,
) -> EnsembleOutcome:
    """Run replicas ``make(r)`` (objects with ``advance(pause, on_chunk)``, ``done``,
    ``result()`` and ``chunk``) to completion, or until ``max_wall_time`` seconds in all: the
    wall time spent before an interruption is stored in the checkpoint and counts against the
    budget of the resumed run.

    With ``checkpoint``: state is loaded from it if it exists (refusing a file from a
    different run), saved atomically every ``checkpoint_interval`` seconds and when SIGINT or
    SIGTERM arrives (handlers installed for the run, on the main thread, and restored after
    it); the signal then raises :class:`Interrupted` after the save.  Without a checkpoint no
    handler is installed: SIGINT raises ``KeyboardInterrupt`` as usual (the replicas stop at
    their next pause point before it propagates).  Setting
    ``cancel`` (from any thread) stops the replicas at their next pause point and raises
    :class:`Cancelled`, also after the save.

    ``progress`` reports through :class:`kinetic._progress.Reporter` (a bar in a terminal,
    timestamped status lines in a log), labelled ``label`` (default: the task named by
    :func:`kinetic._progress.task_label`, else "kmc").
    """
    finished: dict[int, object] = {}
    partial: dict[int, object] = {}
    spent_before = 0.0
    if checkpoint is not None and Path(checkpoint).is_file():
        saved = pickle.loads(Path(checkpoint).read_bytes())
        changed = changes(saved.get("fingerprint"), fingerprint)
        if changed:
            raise ValueError(
                f"checkpoint {checkpoint} belongs to a different run: {'; '.join(changed)}; "
                "delete it, or pass the same model, seed and settings"
            )
        finished, partial = saved["finished"], saved["partial"]
        spent_before = float(saved.get("spent", 0.0))

    stop = threading.Event()
    state = {"reason": None, "signum": None}
    start = time.perf_counter()
    deadline = {"save": start + checkpoint_interval}

    def pause() -> bool:
        if stop.is_set():
            return True
        if cancel is not None and cancel.is_set():
            state["reason"] = "cancel"
            stop.set()
            return True
        now = time.perf_counter()
        if max_wall_time is not None and spent_before + now - start > max_wall_time:
            state["reason"] = "budget"
            stop.set()
        elif checkpoint is not None and now > deadline["save"]:
            state["reason"] = "interval"
            stop.set()
        return stop.is_set()

    bar = None
    if progress:
        from ._progress import Reporter, current_label

        done_chunks = n_chunks * len(finished) + sum(p.chunk for p in partial.values())
        bar = Reporter(
            label or current_label() or "kmc", replicas * n_chunks, initial=done_chunks,
            replicas=replicas, done_replicas=len(finished),
            budget=None if max_wall_time is None else max_wall_time - spent_before,
        )  # fmt: skip
        for replica in partial.values():
            bar.watch(replica)
        make = bar.watching(make)

    def on_chunk() -> None:
        if bar is not None:
            bar.update()

    def work(r: int):
        if stop.is_set():
            return r, "idle", None
        replica = partial.pop(r, None) or make(r)
        replica.advance(pause, on_chunk)
        if replica.done:
            return r, "done", replica.result()
        return r, "paused", replica

    def save() -> None:
        if checkpoint is not None:
            spent = spent_before + time.perf_counter() - start
            blob = {
                "fingerprint": fingerprint, "finished": finished, "partial": partial,
                "spent": spent,
            }  # fmt: skip
            atomic_write_bytes(checkpoint, pickle.dumps(blob, protocol=5))

    # only a checkpointed run has something to save on a signal: without one, the process's
    # handlers are left alone and Ctrl-C raises KeyboardInterrupt as usual
    previous = None if checkpoint is None else _install_handlers(stop, state)
    try:
        while True:
            pending = [r for r in range(replicas) if r not in finished]
            if pending:
                with ThreadPoolExecutor(max_workers=max(1, min(workers, len(pending)))) as pool:
                    try:
                        for r, kind, out in pool.map(work, pending):
                            if kind == "done":
                                finished[r] = out
                            elif kind == "paused":
                                partial[r] = out
                    except BaseException:  # KeyboardInterrupt: let the workers pause, then go
                        stop.set()
                        raise
            if not stop.is_set():
                break
            save()
            if state["reason"] == "interval":
                stop.clear()
                deadline["save"] = time.perf_counter() + checkpoint_interval
                continue
            if state["reason"] == "signal":
                raise Interrupted(state["signum"], checkpoint)
            if state["reason"] == "cancel":
                raise Cancelled("the ensemble was cancelled")
            break
        if state["reason"] == "signal":  # arrived as the last replica finished: honour it
            save()
            raise Interrupted(state["signum"], checkpoint)
    finally:
        _restore_handlers(previous)
        if bar is not None:
            bar.close(f"stopped ({state['reason'] or 'interrupted'})" if stop.is_set() else "done")
    spent = spent_before + time.perf_counter() - start
    return EnsembleOutcome(finished, partial, replicas, state["reason"], spent)


def _install_handlers(stop: threading.Event, state: dict):
    if threading.current_thread() is not threading.main_thread():
        return None

    def handler(signum, frame):
        state["reason"] = "signal"
        state["signum"] = signum
        stop.set()

    previous = {}
    for signum in (signal.SIGINT, signal.SIGTERM):
        previous[signum] = signal.signal(signum, handler)
    return previous


def _restore_handlers(previous) -> None:
    if previous:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
