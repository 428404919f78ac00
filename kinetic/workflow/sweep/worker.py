"""The task a worker runs (one block of replicas of one point) and the kernels' warm-up."""

from __future__ import annotations

import os
import socket
import threading
import time
from collections.abc import Mapping, Sequence

import numpy as np

from .config import kmc_inputs
from .grid import SweepTask
from .results import BlockResult, Moments, replica_observables

__all__ = ["compiled_kernel_count", "run_block", "warm_up_kernels"]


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
    from ...acceleration import BondScaling
    from ...kmc import ALGORITHMS, simulate_kmc
    from ...model import Model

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
                model, counts=np.array([4, 2, 0]), times=[0.5, 1.0, 100.0], capacity=8, seed=0,
                workers=1, algorithm=algorithm,
                acceleration=BondScaling(margin=1.0) if accelerated else None,
            )  # fmt: skip
    return time.perf_counter() - start


def run_block(task: SweepTask, cancel: threading.Event | None = None) -> BlockResult:
    """Run one task: ``task.replicas`` replicas of the point's KMC on one thread."""
    from ...kmc import simulate_kmc

    before = compiled_kernel_count()
    model, rho0, times, protocol, kwargs = kmc_inputs(task.settings)
    run = simulate_kmc(
        model, rho0, times, replicas=task.replicas, seed=task.seed, workers=1,
        protocol=protocol, cancel=cancel, **kwargs,
    )  # fmt: skip
    return BlockResult(
        key=task.key,
        fingerprint=task.fingerprint(),
        density=Moments.of(run.replicas),
        observables=replica_observables(model, run.replicas),
        events=int(run.stats.events),
        wall_time=float(run.stats.wall_time),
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
