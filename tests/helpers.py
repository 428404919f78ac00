"""Small builders shared by the test modules (imported as ``helpers``: pytest puts tests/ on
sys.path, as for ``reference_chain``)."""

from __future__ import annotations

import numpy as np

from kinetic import Model


def start_kwargs(state) -> dict:
    """The keyword a start goes in by: ``{"counts": state}`` for integer grain counts,
    ``{"initial": state}`` for densities (for helpers handed either)."""
    return {"counts" if np.asarray(state).dtype.kind in "iu" else "initial": state}


def loose(n_planes: int, filled: int, density: float = 0.5) -> np.ndarray:
    """A loose packing: ``density`` on the lowest ``filled`` planes, empty above."""
    rho = np.zeros(n_planes)
    rho[:filled] = density
    return rho


def general_model(n_planes: int, x: float = 0.5) -> Model:
    """paper Eq. (16) with f = r^2 and g = (1-r)^1.5 exp(-r), exact derivatives supplied."""
    return Model.general(
        n_planes,
        x,
        lambda r: r**2,
        lambda r: (1 - r) ** 1.5 * np.exp(-r),
        df=lambda r: 2 * r,
        dg=lambda r: -np.exp(-r) * (1.5 * np.sqrt(1 - r) + (1 - r) ** 1.5),
    )


def interrupt_after_first_point(proc, outdir, timeout: float = 120.0) -> str:
    """Send SIGINT to a running ``kinetic run`` sweep as soon as ``outdir/progress.json``
    records its first finished point; return its stderr once it has exited (killed if it
    had not within 60 s).  The test asserts what the interruption left."""
    import signal
    import time

    try:
        deadline = time.monotonic() + timeout
        while not (outdir / "progress.json").is_file():  # written when the first point is done
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "no point finished"
            time.sleep(0.02)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    return err


def kernel_started(monkeypatch):
    """An event set when a KMC replica first enters a kernel call (``_Replica._kernel``, in
    any thread): the progress marker after which an interrupt finds the replicas running.
    Its ``threads`` attribute collects the threads that made kernel calls, ``active`` counts
    the calls in progress."""
    import threading

    from kinetic import kmc as kmc_module

    started = threading.Event()
    started.threads = set()
    started.active = 0
    lock = threading.Lock()
    real = kmc_module._Replica._kernel

    def marked(self, *args, **kwargs):
        with lock:
            started.threads.add(threading.current_thread())
            started.active += 1
        started.set()
        try:
            return real(self, *args, **kwargs)
        finally:
            with lock:
                started.active -= 1

    monkeypatch.setattr(kmc_module._Replica, "_kernel", marked)
    return started


def sigint_main_thread_when(event, timeout: float = 120.0):
    """Start a thread that sends SIGINT to the main thread once ``event`` is set; returns it
    (its ``sent_at`` attribute is the ``time.perf_counter()`` of the signal, None if it never
    went)."""
    import signal
    import threading
    import time

    def send():
        if event.wait(timeout):
            thread.sent_at = time.perf_counter()
            signal.pthread_kill(threading.main_thread().ident, signal.SIGINT)

    thread = threading.Thread(target=send, daemon=True)
    thread.sent_at = None
    thread.start()
    return thread


def when_all_replicas_observed(monkeypatch, index: int, replicas: int, action) -> None:
    """Call ``action()`` (in the worker thread) once each of ``replicas`` replicas has
    observed row ``index``: a progress marker independent of wall time."""
    import threading

    from kinetic import kmc as kmc_module

    seen: set[int] = set()
    lock = threading.Lock()
    real = kmc_module._Replica._observe

    def observe(self, i):
        real(self, i)
        if i == index:
            with lock:
                seen.add(id(self))
                if len(seen) == replicas:
                    action()

    monkeypatch.setattr(kmc_module._Replica, "_observe", observe)


# A run long enough (a few seconds) that a SIGINT sent once its first kernel call has started
# lands while it computes.
INTERRUPTIBLE = (
    'study = "kmc_vs_ode"\nseed = 3\n[model]\nn_planes = 24\nx = 0.5\n'
    "[initial]\ndensity = 0.5\nfill = 0.5\n[times]\nvalues = [1.0, 30.0, 300.0]\n"
    "[kmc]\ncapacities = [2000, 50]\nreplicas = 2\n"
)


def interrupted_run(tmp_path, monkeypatch, capsys):
    """An in-process ``kinetic run`` of :data:`INTERRUPTIBLE` stopped by SIGINT in its first
    task; (config path, output folder, its command-line options)."""
    from kinetic.cli import main

    config = tmp_path / "run.toml"
    config.write_text(INTERRUPTIBLE)
    out = tmp_path / "out"
    quick = ["-o", str(out), "--no-progress", "--no-plot", "--workers", "2"]
    sender = sigint_main_thread_when(kernel_started(monkeypatch))
    assert main(["run", str(config), *quick]) == 130
    assert sender.sent_at is not None
    monkeypatch.undo()
    capsys.readouterr()
    return config, out, quick
