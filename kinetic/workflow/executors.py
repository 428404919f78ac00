"""Where sweep tasks run: threads on this machine, or an existing Dask distributed cluster.

Both executors take a list of :class:`kinetic.workflow.sweep.SweepTask` and hand every
:class:`kinetic.workflow.sweep.BlockResult` back to the caller *in this process* as it completes;
the caller writes all files, so workers need no shared file system.  Results do not depend on the
executor, the number of workers or the order tasks finish in (each task's numbers depend only
on its seed, and points are reduced in block order).

``LocalExecutor``: a thread pool (the KMC kernels release the GIL), all cores by default,
nothing to start.  Ctrl-C or SIGTERM stops the running tasks within one kernel call.

``DaskExecutor``: connects to a running scheduler (``tcp://host:8786`` or a scheduler file),
checks that the workers run the same kinetic, NumPy and Numba versions, registers a worker
plugin that compiles (or loads from Numba's cache) the KMC kernels once per worker process --
including workers that join later -- and submits one future per task.  A worker that dies
mid-task has its tasks rescheduled by the scheduler on the remaining workers (up to
``distributed.scheduler.allowed-failures`` times, default 3); since a recomputed task draws
the same random numbers, nothing is lost or counted twice.  Needs ``pip install kinetic[dask]``.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable, Iterable
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from pathlib import Path

from .. import _validate
from .._ensemble import signals_held
from .sweep import BlockResult, SweepError, SweepTask, run_block, warm_up_kernels

__all__ = ["SCHEDULER_ENV", "DaskExecutor", "LocalExecutor", "executor_for"]

#: the environment variable naming the Dask scheduler when ``--scheduler`` is not given
SCHEDULER_ENV = "KINETIC_SCHEDULER"


def executor_for(
    scheduler: str | None = None,
    workers: int | None = None,
    *,
    connect_timeout: float = 10.0,
    worker_timeout: float = 60.0,
):
    """The executor for a run: Dask if ``scheduler`` (or ``$KINETIC_SCHEDULER``) names one.

    Parameters
    ----------
    scheduler : str, optional
        Scheduler address (``tcp://10.0.0.5:8786``) or path to a scheduler JSON file.  An
        empty string means local even when the environment variable is set.
    workers : int, optional
        Threads of the local executor (default: all cores); ignored with a scheduler.
    connect_timeout, worker_timeout : float
        Seconds to wait for the scheduler to answer, and for a worker to be connected (at the
        start, and whenever all workers have left during a run).
    """
    if scheduler is None:
        scheduler = os.environ.get(SCHEDULER_ENV) or None
    if scheduler:
        return DaskExecutor(
            scheduler, connect_timeout=connect_timeout, worker_timeout=worker_timeout
        )
    return LocalExecutor(workers)


class _Executor:
    """Context-manager plumbing shared by the executors."""

    def close(self) -> None:
        pass

    def workers_info(self) -> dict:
        """What ran the tasks, for ``meta.json``."""
        return {}

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class LocalExecutor(_Executor):
    """Tasks on a pool of threads in this process.

    Parameters
    ----------
    workers : int, optional
        Number of threads, >= 1 (default: all cores).
    """

    kind = "local"
    address = None

    def __init__(self, workers: int | None = None):
        if workers is not None:
            workers = _validate.integer("workers", workers, minimum=1)
        self.workers = int(workers or os.cpu_count() or 1)

    def workers_info(self) -> dict:
        return {"threads": self.workers}

    def run(
        self,
        tasks: list[SweepTask],
        on_result: Callable[[BlockResult], None],
        *,
        algorithms: Iterable[str] = ("tree",),
    ) -> None:
        """Run ``tasks``; call ``on_result`` in this thread as each one completes."""
        warm_up_kernels(tuple(algorithms))
        cancel = threading.Event()
        pool = ThreadPoolExecutor(max_workers=min(self.workers, max(1, len(tasks))))
        order: dict = {}
        futures: set = set()
        try:  # the submissions too: a Ctrl-C while the first tasks already run stops them
            # SIGINT/SIGTERM wait until every task is submitted (a signal inside the pool's
            # Thread.start would leave a started thread out of the pool: never joined)
            with signals_held():
                for i, task in enumerate(tasks):
                    future = pool.submit(run_block, task, cancel)
                    order[future] = i
                    futures.add(future)
            while futures:
                done, futures = wait(futures, return_when=FIRST_COMPLETED)
                for future in sorted(done, key=order.__getitem__):  # one worker: task order
                    on_result(future.result())
        except BaseException:
            cancel.set()
            for future in futures:
                future.cancel()
            raise
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


def _worker_info(dask_worker) -> dict:
    return {
        "pid": os.getpid(), "threads": dask_worker.state.nthreads,
        "warmup_seconds": getattr(dask_worker, "kinetic_warmup_seconds", None),
    }  # fmt: skip


def _versions() -> dict:
    """What must agree between the client and every worker for the numbers to agree."""
    import numba
    import numpy

    from .._version import __version__

    return {
        "kinetic": __version__, "numpy": numpy.__version__, "numba": numba.__version__,
        "code": _code_digest(),
    }  # fmt: skip


def _code_digest() -> str:
    """SHA-256 (first 12 hex digits) of the package's Python sources: two installs of the same
    version that differ in any line of code (an edited checkout, say) are told apart."""
    import hashlib

    root = Path(__file__).resolve().parent.parent  # the kinetic package
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        digest.update(path.relative_to(root).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:12]


class DaskExecutor(_Executor):
    """Tasks on an existing Dask distributed cluster.

    Parameters
    ----------
    scheduler : str
        Scheduler address, or the path of a scheduler file (``dask scheduler
        --scheduler-file``).
    connect_timeout : float
        Seconds to wait for the scheduler to answer.
    worker_timeout : float
        Seconds to wait for at least one worker, at the start and whenever all workers have
        left during a run (then :class:`kinetic.workflow.sweep.SweepError`; finished points are
        kept).
    """

    kind = "dask"

    def __init__(
        self, scheduler: str, *, connect_timeout: float = 10.0, worker_timeout: float = 60.0
    ):
        try:
            import distributed
        except ImportError:
            raise ValueError(
                "running on a Dask cluster needs dask[distributed]: pip install 'kinetic[dask]'"
            ) from None
        self.address = str(scheduler)
        self.worker_timeout = float(worker_timeout)
        timeout = float(connect_timeout)
        is_file = self.address.endswith(".json") or Path(self.address).is_file()
        if is_file and not Path(self.address).is_file():
            raise ValueError(f"scheduler file not found: {self.address}")
        try:
            if is_file:
                client = distributed.Client(
                    scheduler_file=self.address, timeout=timeout, set_as_default=False
                )
            else:
                client = distributed.Client(self.address, timeout=timeout, set_as_default=False)
        except (OSError, TimeoutError, ValueError) as exc:
            reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise ValueError(
                f"cannot reach the Dask scheduler at {self.address}: {reason}"
            ) from None
        self.client = client
        try:
            client.wait_for_workers(1, timeout=self.worker_timeout)
        except (TimeoutError, OSError):
            client.close()
            raise ValueError(
                f"no Dask worker connected to {self.address} within {self.worker_timeout:g} s; "
                "start one with: "
                f"dask worker {self.address}"
            ) from None
        mine = _versions()
        theirs = client.run(_versions)
        for worker, versions in theirs.items():
            if versions != mine:
                client.close()
                raise ValueError(
                    f"worker {worker} runs {versions}, this client {mine}: install the same "
                    "kinetic (same code), numpy and numba everywhere (results would differ)"
                )

    def run(
        self,
        tasks: list[SweepTask],
        on_result: Callable[[BlockResult], None],
        *,
        algorithms: Iterable[str] = ("tree",),
    ) -> None:
        """Submit ``tasks``; call ``on_result`` here as each one completes."""
        from distributed import as_completed

        from ._dask_plugin import KernelWarmup

        client = self.client
        plugin = KernelWarmup(algorithms)
        client.register_plugin(plugin, name=f"{plugin.name}-{'-'.join(plugin.algorithms)}")
        futures = [
            client.submit(run_block, task, key=f"kinetic-{task.fingerprint()[:16]}-{task.key}",
                          pure=False)
            for task in tasks
        ]  # fmt: skip
        pending = as_completed(futures, loop=client.loop)
        no_workers_since = None
        last_check = time.monotonic()
        try:
            while not pending.is_empty():
                if not pending.has_ready():
                    time.sleep(0.05)
                    if time.monotonic() - last_check > 2.0:
                        last_check = time.monotonic()
                        no_workers_since = self._check_workers(no_workers_since)
                    continue
                for future in pending.next_batch(block=False):
                    if future.status != "finished":
                        raise _task_error(future)
                    on_result(future.result())
                    future.release()
        except BaseException:
            client.cancel(futures)
            raise

    def _check_workers(self, since: float | None) -> float | None:
        """Raise when no worker has been connected for ``worker_timeout`` seconds."""
        workers = self.client.scheduler_info(n_workers=-1).get("workers", {})
        if workers:
            return None
        now = time.monotonic()
        if since is None:
            return now
        if now - since > self.worker_timeout:
            raise SweepError(
                f"no Dask worker connected to {self.address} for {self.worker_timeout:g} s; "
                "finished points are saved: start workers and rerun with --resume"
            )
        return since

    def workers_info(self) -> dict:
        """Per worker: pid, threads and the seconds its kernel warm-up took."""
        return self.client.run(_worker_info)

    def close(self) -> None:
        self.client.close()


def _task_error(future) -> Exception:
    """The exception to raise for a task that failed on the cluster."""
    exc = future.exception()
    if isinstance(exc, ValueError):  # a bad parameter: the same message as a local run
        return exc
    if type(exc).__name__ == "KilledWorker":
        return SweepError(
            f"sweep task {future.key} was running on every worker that died "
            "(distributed.scheduler.allowed-failures times); it may be crashing them"
        )
    return SweepError(f"sweep task {future.key} failed on the cluster: {exc!r}")
