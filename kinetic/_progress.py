"""Progress of long computations: labelled bars in a terminal, timestamped lines in a log.

When standard error is a terminal (or a Jupyter kernel) a :class:`Reporter` draws a tqdm bar
labelled with its task.  Otherwise (``nohup``, a cluster job, ``2> log``) it writes plain
lines: one when the work starts, a status line every ``interval`` seconds (the task, the
chain time its replicas reached, events per second over the last interval and an estimate of
the wall time left) and one when it ends.  The estimate assumes the chain keeps its current
pace in chain time per wall second; a compacting column usually speeds up in chain time, so
it tends to overestimate what is left, and a run observed at log-spaced times with bond
scaling (whose pace in chain time grows by decades) would be told years.  So the steps done
(chunks) give a second estimate, the pace in steps; where the two differ more than tenfold
the line gives both, ``about A to B left (the paces in steps and in chain time disagree)``:
an exact chain observed at log-spaced times is nearer the larger, an accelerated one nearer
the smaller.

A study's :class:`kinetic.workflow.runs.RunContext` names the current task with
:func:`task_label` (and sets the interval with :func:`reporting`): a KMC ensemble started
inside it is labelled with the task without being told.
"""

from __future__ import annotations

import contextlib
import contextvars
import math
import sys
import threading
import time
from collections.abc import Iterator

__all__ = [
    "DEFAULT_INTERVAL",
    "Reporter",
    "current_interval",
    "current_label",
    "interactive",
    "log",
    "reporting",
    "task_label",
]

DEFAULT_INTERVAL = 60.0
"""Seconds between status lines in a log (``kinetic run --progress-interval``)."""

_label: contextvars.ContextVar[str | None] = contextvars.ContextVar("kinetic_label", default=None)
_interval: contextvars.ContextVar[float] = contextvars.ContextVar(
    "kinetic_interval", default=DEFAULT_INTERVAL
)


@contextlib.contextmanager
def task_label(label: str) -> Iterator[None]:
    """Progress reported inside the block is labelled ``label`` (e.g. ``"study: task"``)."""
    token = _label.set(label)
    try:
        yield
    finally:
        _label.reset(token)


@contextlib.contextmanager
def reporting(interval: float) -> Iterator[None]:
    """Status lines inside the block come every ``interval`` seconds (> 0)."""
    if not interval > 0:
        raise ValueError(f"the progress interval must be > 0 seconds, got {interval!r}")
    token = _interval.set(float(interval))
    try:
        yield
    finally:
        _interval.reset(token)


def current_label() -> str | None:
    """The label set by the innermost :func:`task_label`, or None."""
    return _label.get()


def current_interval() -> float:
    """The status-line interval set by the innermost :func:`reporting` (default 60 s)."""
    return _interval.get()


def interactive(stream=None) -> bool:
    """True when ``stream`` (default: standard error) shows bars: a terminal or Jupyter."""
    stream = sys.stderr if stream is None else stream
    try:
        if stream.isatty():
            return True
    except (AttributeError, ValueError):
        return False
    return "ipykernel" in sys.modules and type(stream).__name__ == "OutStream"


def log(message: str, stream=None) -> None:
    """One line ``<UTC time> kinetic: <message>`` on ``stream`` (default standard error)."""
    stream = sys.stderr if stream is None else stream
    stamp = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    print(f"{stamp} kinetic: {message}", file=stream, flush=True)


def duration(seconds: float) -> str:
    """``seconds`` in words a log reader takes in at a glance: 42 s, 3.5 min, 2.1 h, 3.0 d."""
    if not math.isfinite(seconds):
        return "unknown"
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.1f} min"
    if seconds < 172800:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 86400:.1f} d"


class Reporter:
    """Progress of one piece of work made of ``total`` steps (KMC chunks, sweep tasks).

    Parameters
    ----------
    label : str
        What the work is, e.g. ``"kmc_vs_ode: kmc_L400"``: the bar's label, every log line's
        prefix.
    total, initial : int
        Steps in all and steps already done (by an earlier session of a resumed run).
    unit : str
        What a step is (``"chunk"``, ``"task"``).
    interval : float, optional
        Seconds between status lines (default: :func:`current_interval`).
    stream : file, optional
        Where to report (default: standard error); a bar when :func:`interactive`.
    replicas : int
        KMC replicas in the work (0: none); the status line follows those handed to
        :meth:`watch` (objects with the chain time ``t``, ``events`` and ``chunks``, the last
        chunk's first entry being the final time).  Replicas not watched count as not
        started, except ``done_replicas``.
    done_replicas : int
        Replicas finished before this session (they count as at the final time).
    budget : float, optional
        Wall seconds this session may still run (a ``max_wall_time``): the estimate of what
        is left is at most what is left of it, and says so.
    clock : callable
        Wall-clock seconds (``time.perf_counter``; a test passes its own).
    """

    def __init__(
        self,
        label: str,
        total: int,
        *,
        initial: int = 0,
        unit: str = "chunk",
        interval: float | None = None,
        stream=None,
        replicas: int = 0,
        done_replicas: int = 0,
        budget: float | None = None,
        clock=time.perf_counter,
    ):
        self.label, self.total, self.unit = label, int(total), unit
        self.done = self._initial = int(initial)
        self.interval = current_interval() if interval is None else float(interval)
        self.stream = sys.stderr if stream is None else stream
        self._replicas: list = []
        self._n_replicas, self._done_replicas = int(replicas), int(done_replicas)
        self._lock = threading.Lock()
        self._clock = clock
        self._start = clock()
        self._budget = budget
        self._last = (self._start, 0.0, 0)  # wall, chain-time work, events at the last line
        self._events_before = 0  # events of watched replicas before this session
        self._rate, self._eta = math.nan, math.nan
        self._stop = threading.Event()
        self._bar = None
        if interactive(self.stream):
            from tqdm.auto import tqdm

            self._bar = tqdm(
                total=self.total, initial=self.done, desc=label, unit=unit, file=self.stream
            )
            period = min(self.interval, 2.0)
        else:
            count = f"{self._n_replicas} replicas, " if self._n_replicas else ""
            log(f"{label}: {count}{self.done} of {self.total} {unit}s done at the start",
                self.stream)  # fmt: skip
            period = self.interval
        self._thread = threading.Thread(target=self._tick, args=(period,), daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ feeding it
    def watch(self, replica) -> object:
        """Follow ``replica``'s chain time and events (returns it, to wrap a factory)."""
        t, horizon = getattr(replica, "t", None), _horizon(replica)
        with self._lock:
            self._replicas.append(replica)
            if t is not None and horizon is not None:  # a resumed replica: count from here
                events = int(getattr(replica, "events", 0))
                wall0, work0, events0 = self._last
                self._last = (wall0, work0 + min(float(t), horizon), events0 + events)
                self._events_before += events
        return replica

    def watching(self, factory):
        """``factory`` (``r -> replica``) whose replicas are followed as they are made."""
        return lambda r: self.watch(factory(r))

    def update(self, steps: int = 1) -> None:
        """``steps`` more steps are done."""
        with self._lock:
            self.done += steps
        if self._bar is not None:
            self._bar.update(steps)

    def close(self, outcome: str = "done") -> None:
        """Stop reporting; in a log, one last line saying ``outcome`` and the totals."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._thread.join(timeout=5.0)
        if self._bar is not None:
            self._bar.close()
            return
        wall = self._clock() - self._start
        events = self._measure()[2] - self._events_before
        rate = f", {events / wall:.3g} events/s" if events and wall > 0 else ""
        log(
            f"{self.label}: {outcome} after {duration(wall)}, {self.done} of {self.total} "
            f"{self.unit}s{rate}",
            self.stream,
        )

    # ------------------------------------------------------------------ reading it
    def _measure(self) -> tuple[list[float], float, int, float | None]:
        """(chain times of the followed replicas, their sum, their events, the final time)."""
        with self._lock:
            replicas = list(self._replicas)
        times, events, final = [], 0, None
        for replica in replicas:
            t, horizon = getattr(replica, "t", None), _horizon(replica)
            if t is None or horizon is None:
                continue
            final = horizon if final is None else max(final, horizon)
            times.append(min(float(t), horizon))
            events += int(getattr(replica, "events", 0))
        return times, sum(times), events, final

    def status(self) -> str:
        """The status line: steps, chain time reached, events/s, estimate of what is left."""
        now = self._clock()
        times, work, events, horizon = self._measure()
        wall0, work0, events0 = self._last
        parts = [f"{self.done} of {self.total} {self.unit}s"]
        eta = math.nan
        if times and horizon is not None:
            running = max(self._n_replicas - self._done_replicas, len(times))
            slowest = 0.0 if running > len(times) else min(times)
            parts.insert(0, f"t = {slowest:.4g} of {horizon:.4g}")
            # replicas report after each kernel call: measure over the span since the last
            # change (no change yet: the figures of the last line)
            if events > events0 and now > wall0:
                self._last = (now, work, events)
                self._rate = (events - events0) / (now - wall0)
                left, pace = running * horizon - work, (work - work0) / (now - wall0)
                self._eta = 0.0 if left <= 0 else left / pace if pace > 0 else math.nan
            if math.isfinite(self._rate):
                parts.append(f"{self._rate:.3g} events/s")
            eta = self._eta
        elif self.done > 0:
            elapsed = now - self._start
            eta = elapsed * (self.total - self.done) / self.done
        budget = math.inf if self._budget is None else self._budget - (now - self._start)
        steps = self.done - self._initial
        if times and math.isfinite(eta) and eta > 0 and steps > 0:
            by_steps = (now - self._start) * (self.total - self.done) / steps
            if not eta / 10 <= by_steps <= 10 * eta:
                low, high = sorted((by_steps, eta))
                if budget >= low:
                    upper = "the wall budget" if budget < high else duration(high)
                    parts.append(
                        f"about {duration(low)} to {upper} left (the paces in {self.unit}s "
                        "and in chain time disagree)"
                    )
                    return ", ".join(parts)
                eta = low
        if budget < eta or (budget < math.inf and not math.isfinite(eta)):
            pace = f"; the end at this pace in {duration(eta)}" if math.isfinite(eta) else ""
            parts.append(f"about {duration(max(budget, 0.0))} left (the wall budget{pace})")
        elif math.isfinite(eta):
            parts.append(f"about {duration(eta)} left")
        else:
            parts.append("time left unknown")
        return ", ".join(parts)

    def _tick(self, period: float) -> None:
        while not self._stop.wait(period):
            line = self.status()
            if self._bar is not None:
                self._bar.set_postfix_str(line.split(", ")[0], refresh=True)
            else:
                log(f"{self.label}: {line}", self.stream)


def _horizon(replica) -> float | None:
    chunks = getattr(replica, "chunks", None)
    try:
        return float(chunks[-1][0])
    except (TypeError, IndexError, ValueError):
        return None
