"""Running independent replicas on worker threads, with checkpoints, budgets and signals.

Replicas only pause *between* kernel calls, and the kernels return at points fixed by the
chain alone (observation times, protocol switches, every ``BLOCK_EVENTS`` events), so a run
that is paused, pickled and resumed draws exactly the same random numbers as one that never
stopped: resumed results are identical bit for bit.

The replicas advance together, one chunk (the span up to the next observation time or
protocol switch) at a time: each of ``workers`` threads takes, among the replicas waiting for
a thread, the one furthest behind (fewest chunks done, then lowest index).  A replica gets
ahead of another only while that one is being advanced by another thread, so no replica
waits while one further on runs, and a run stopped part-way (a budget, a signal, ``cancel``)
has every replica up to a common observation time however many replicas share how few
workers.  Which thread runs which chunk never changes a replica's random stream (each
replica owns its generator), so the numbers are the same for any ``workers``.
"""

from __future__ import annotations

import contextlib
import heapq
import pickle
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path

from ._atomic import atomic_write_bytes
from ._identity import changes

__all__ = ["Cancelled", "EnsembleOutcome", "Interrupted", "run_ensemble"]


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM stopped an ensemble; ``checkpoint`` says where its state was saved.

    ``result`` is what the run had computed (set by :func:`kinetic.simulate_kmc`: a
    :class:`kinetic.Trajectory` with every replica up to the last observation time they all
    reached, NaN after it, ``status_code`` ``Trajectory.STATUS_CANCELLED``); None if the
    caller did not build one.
    """

    def __init__(self, signum: int, checkpoint: Path | None):
        self.signum = signum
        self.checkpoint = checkpoint
        self.result = None
        self.outcome: EnsembleOutcome | None = None
        where = f"; state saved to {checkpoint}" if checkpoint else ""
        super().__init__(f"interrupted by {signal.Signals(signum).name}{where}")


class Cancelled(RuntimeError):
    """The ``cancel`` event of an ensemble was set from another thread; the run was abandoned
    (after saving its checkpoint, if it has one).

    ``result`` is what the run had computed, as for :class:`Interrupted`.
    """

    def __init__(self, message: str = "the ensemble was cancelled"):
        super().__init__(message)
        self.result = None
        self.outcome: EnsembleOutcome | None = None


class EnsembleOutcome:
    """Per-replica results (finished) and states (paused or not started = None)."""

    def __init__(
        self,
        finished: dict,
        partial: dict,
        replicas: int,
        reason: str | None,
        spent: float,
        events_before: int = 0,
    ):
        self.finished, self.partial = finished, partial
        self.replicas, self.reason = replicas, reason
        self.spent = spent  # wall seconds over every session of the run, this one included
        self.events_before = events_before  # events done by earlier sessions (a checkpoint)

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
    fingerprint: dict | None = None,
    n_chunks: int = 1,
    cancel: threading.Event | None = None,
    label: str | None = None,
) -> EnsembleOutcome:
    """Run replicas ``make(r)`` (objects with ``advance(pause, on_chunk, until)``, ``done``,
    ``result()``, ``chunk`` and ``events``) to completion, or until ``max_wall_time`` seconds
    in all: the wall time spent before an interruption is stored in the checkpoint and counts
    against the budget of the resumed run.

    ``workers`` threads advance the replicas one chunk at a time, always the one with the
    fewest chunks done first (see the module's docstring), so however the run stops every
    replica has got about as far as the others.  :class:`Interrupted` and :class:`Cancelled`
    carry the :class:`EnsembleOutcome` reached in ``outcome``.  Until every worker thread has
    started, SIGINT and SIGTERM are held back (blocked, then delivered), so an interrupt never
    lands inside ``Thread.start``; the workers keep them blocked, so they reach the main
    thread.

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
    restored = [*finished.values(), *partial.values()]
    events_before = sum(int(getattr(x, "events", 0)) for x in restored)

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

    lock = threading.Lock()
    waiting: list[tuple[int, int]] = []  # (chunks done, replica) of replicas between chunks
    errors: list[BaseException] = []

    def work() -> None:
        """One worker thread: advance the replica furthest behind by one chunk, put it back,
        take the one furthest behind then (often the same one), until done or stopped."""
        try:
            with lock:
                item = heapq.heappop(waiting) if waiting and not stop.is_set() else None
            while item is not None:
                r = item[1]
                replica = partial.get(r)
                if replica is None:
                    replica = partial[r] = make(r)
                # once no replica waits for a thread none will (``waiting`` only shrinks):
                # then this one runs to its end in one call (always so for replicas <= workers)
                paused = replica.advance(pause, on_chunk, replica.chunk + 1 if waiting else None)
                with lock:
                    if replica.done:
                        finished[r] = replica.result()
                        del partial[r]
                        item = heapq.heappop(waiting) if waiting else None
                    else:
                        item = heapq.heappushpop(waiting, (replica.chunk, r))
                    if paused or stop.is_set():
                        item = None  # the replicas stay in ``partial`` for the checkpoint
        except BaseException as exc:  # re-raised in the calling thread
            errors.append(exc)
            stop.set()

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
                waiting[:] = [(partial[r].chunk if r in partial else 0, r) for r in pending]
                heapq.heapify(waiting)
                _run_threads(work, min(workers, len(pending)), stop)
                if errors:
                    raise errors[0]
            stopped_early = stop.is_set()
            if stopped_early:
                save()
            # a worker's pause() may overwrite the reason a signal set: ``signum`` decides
            if stopped_early and state["reason"] == "interval" and state["signum"] is None:
                stop.clear()
                deadline["save"] = time.perf_counter() + checkpoint_interval
                continue
            break
        stopped: Interrupted | Cancelled | None = None
        if state["signum"] is not None:
            state["reason"] = "signal"
            if not stopped_early:  # it arrived as the last replica finished: honour it
                save()
            stopped = Interrupted(state["signum"], checkpoint)
        elif state["reason"] == "cancel":
            stopped = Cancelled("the ensemble was cancelled")
        if stopped is not None:
            spent = spent_before + time.perf_counter() - start
            stopped.outcome = EnsembleOutcome(
                finished, partial, replicas, state["reason"], spent, events_before
            )
            raise stopped
    finally:
        _restore_handlers(previous)
        if bar is not None:
            bar.close(f"stopped ({state['reason'] or 'interrupted'})" if stop.is_set() else "done")
    spent = spent_before + time.perf_counter() - start
    return EnsembleOutcome(finished, partial, replicas, state["reason"], spent, events_before)


def _run_threads(target: Callable[[], None], n: int, stop: threading.Event) -> None:
    """Run ``target`` on ``n`` threads and wait for them all.  An exception in the calling
    thread while waiting (KeyboardInterrupt from the process's SIGINT handler) sets ``stop``,
    waits for the threads to reach their next pause, and propagates.

    The waiting is on an event each thread sets as it ends, not in ``Thread.join``: an
    exception raised inside ``join`` (Python 3.11) marks a thread that still runs as stopped,
    so a later ``join`` or ``is_alive`` would not wait for it.  Once a thread's event is set
    ``join`` only waits for it to return."""
    exited = [threading.Event() for _ in range(max(1, n))]

    def run(flag: threading.Event) -> None:
        try:
            target()
        finally:
            flag.set()

    threads = [
        threading.Thread(target=run, args=(flag,), name=f"kinetic-replicas-{i}", daemon=True)
        for i, flag in enumerate(exited)
    ]
    started: list[threading.Thread] = []
    try:
        with signals_held():  # a pending SIGINT is delivered when this block ends
            for thread in threads:
                thread.start()
                started.append(thread)
        for flag in exited:
            flag.wait()
    except BaseException:
        stop.set()
        for thread, flag in zip(threads, exited, strict=True):
            if thread in started:
                flag.wait()
            else:  # its start() was cut short (only where signals cannot be held back)
                _join_started(thread)
        raise
    finally:
        for thread in started:
            thread.join()


_HELD = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def signals_held():
    """Block SIGINT and SIGTERM in this thread for the block, then restore the mask: threads
    started inside inherit the blocked mask (so the signals always reach the main thread,
    whose waits they interrupt), and a signal sent meanwhile waits until the threads are all
    started (its Python handler runs as the mask is restored).  A no-op where the platform
    has no ``pthread_sigmask``."""
    if not hasattr(signal, "pthread_sigmask"):
        yield
        return
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, _HELD)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def _join_started(thread: threading.Thread) -> None:
    """Join ``thread``; one whose ``start()`` was cut short by an exception (only where
    signals cannot be held back) is joined once it has started, or skipped if it never will."""
    while True:
        try:
            thread.join()
            return
        except RuntimeError:  # "cannot join thread before it is started"
            if thread not in threading.enumerate():
                return
            time.sleep(0.001)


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
