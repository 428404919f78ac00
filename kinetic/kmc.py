"""Kinetic Monte Carlo of individual grains, run as reproducible ensembles.

Simulates the particle chain of the physics notes ("The particle model behind the
equations"): plane
k has ``capacity`` = L sites; every grain carries a rate-1 clock, picks up (p_up) or down
(p_down), and is accepted with probability ``g(n_target/L)`` (the target's occupancy before
the move); a move through the floor or the lid, or one that would overfill the target, is
rejected.  As L grows the ensemble mean obeys the master equation (paper Eqs. (1), (9),
(16)) in the same time unit; fluctuations shrink like L^{-1/2}, the bias of the mean like
L^{-1}.

The Python layer validates, tabulates f and g over integer occupancies, seeds one
``SeedSequence`` child per replica and runs the compiled kernels of
:mod:`kinetic._kernels.kmc` and :mod:`kinetic._kernels.kmc_composition` chunk by chunk
between observation times and protocol switches.  With ``acceleration`` (bond-symmetric
rate scaling, :mod:`kinetic.acceleration`) the chunks are also cut at the stages of the
scaling clock.
"""

from __future__ import annotations

import hashlib
import os
import signal
import threading
import time as _time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import _ensemble, _validate
from ._ensemble import run_ensemble
from ._identity import content_digest
from ._kernels import _cache as _kernel_sources
from ._kernels import kmc as _kernel
from ._kernels import kmc_composition as _composition
from .acceleration import (
    BondScaling,
    ScalingClock,
    ScalingPlan,
    reference_column,
    resolve_acceleration,
)
from .activity_mobility import Identity, UserFunction
from .comparison import standard_error
from .model import Model
from .protocol import Protocol
from .rates import rate_tables
from .scaling_error import scaling_error_stats, warn_if_over
from .solver_stats import KMCStats
from .trajectory import Status, Trajectory
from .whole_grains import (
    FractionalGrainsWarning,
    check_whole_grains,
    counts_from_density,
    initial_counts,
)

__all__ = ["ALGORITHMS", "FractionalGrainsWarning", "counts_from_density", "simulate_kmc"]

ALGORITHMS = ("tree", "composition", "rejection")
# Kernels return to Python at least every BLOCK_EVENTS events (attempts for "rejection"), so
# long chunks can be checkpointed; fixed, so the random stream never depends on the caller.
BLOCK_EVENTS = 1 << 22


def simulate_kmc(
    model: Model,
    initial=None,
    times=None,
    *,
    counts=None,
    capacity: int,
    replicas: int = 1,
    seed: int | np.random.SeedSequence | None = None,
    workers: int | None = None,
    algorithm: str = "tree",
    track_grains: bool = False,
    progress: bool = False,
    protocol: Protocol | None = None,
    checkpoint: str | Path | None = None,
    checkpoint_interval: float = 300.0,
    max_wall_time: float | None = None,
    cancel: threading.Event | None = None,
    acceleration: str | BondScaling | None = None,
    strict_grains: bool = False,
) -> Trajectory:
    """Simulate an ensemble of independent replicas of the particle chain.

    Parameters
    ----------
    model : Model
        Any model with whole-site grain sizes and mobilities ``g <= 1`` (acceptance
        probabilities).
    initial : array_like
        Densities (shape (n_species, n_planes) or (n_planes,)), turned into counts by
        :func:`counts_from_density`; or None with ``counts``.  (An integer-dtype ``initial``
        is still read as counts, with a ``DeprecationWarning``, for one release.)  When
        ``capacity * initial`` is not whole grains on every plane the chain starts from the
        rounded counts, which differ from ``initial``: a :class:`FractionalGrainsWarning`
        says so and names the grains used (an error with ``strict_grains``).  Start any
        reference (the master equation, linear noise) from ``counts / capacity``.
    times : array_like
        Strictly increasing observation times >= 0.
    counts : array_like, optional
        Instead of ``initial``: the grain counts to start from, whole numbers of the same
        shape (for example :func:`counts_from_density`'s).
    capacity : int
        Sites per plane, L >= 1.
    replicas : int
        Number of independent replicas (>= 1).
    seed : int, SeedSequence or None
        Root of the randomness; replica r uses ``SeedSequence(seed).spawn(replicas)[r]``, so
        results do not depend on ``workers``.  None draws fresh entropy (recorded in
        ``metadata["seed_entropy"]``).
    workers : int or None
        Threads running replicas concurrently (the kernels release the GIL); default: all
        cores.  The replicas advance together, one chunk (the stretch up to the next
        observation time or protocol switch) at a time, the one furthest behind first, so a
        run stopped early has every replica about as far as the others whatever ``workers``.
    algorithm : {"tree", "composition", "rejection"}
        ``"tree"``: rejection-free direct method with a sum tree (the default; O(log K) per
        event, the fastest up to K ~ 100 planes).
        ``"composition"``: composition-rejection (Slepoy, Thompson & Plimpton, J. Chem. Phys.
        128, 205101 (2008)): planes grouped by the binary exponent of their exit rate, a
        group picked by a short linear search, a plane inside it by rejection, O(1) per
        event; for tall columns, K >~ 1e3 planes, where it is faster than the tree (no gain
        at K = 100; timings on the Performance page).  The same chain as ``"tree"`` (equal
        in distribution) with a different random stream, so the two give different numbers
        for the same seed.  Use the tree below K ~ 100, and for columns where nearly every
        plane is jammed (rates below 2^-64 of the tables' largest land in a tail group
        scanned linearly).
        ``"rejection"``: every grain attempts at rate 1 and is accepted with probability g
        (identity activity only).
    track_grains : bool
        Follow every grain (the moving grain is a uniformly random grain of the source plane)
        and report tracer observables per species in ``Trajectory.tracers``: ``msd`` (mean
        square displacement in planes) and ``mean_height``, ensemble means and ``*_sem``.
        Always available with ``algorithm="rejection"``, which moves individual grains.
    progress : bool
        Report progress on standard error: a bar in a terminal, otherwise timestamped lines
        (start, a status line every 60 s: chain time reached, events/s, time left; end),
        labelled with the study's task when run by ``kinetic run``.
    protocol : Protocol, optional
        Piecewise-constant x(t); switches are exact (the waiting time is truncated and
        redrawn).
    checkpoint : path, optional
        A file holding the ensemble's state: if it exists the run resumes from it.  It must
        come from the same call, which is checked by content: the model (every species'
        size, x, activity and mobility, user functions by the digest of their code and
        captured values, not their names), the settings, the seed, the ``kinetic`` version
        and the kernel sources; a ``ValueError`` names what changed.  It is rewritten
        atomically every
        ``checkpoint_interval`` seconds, when ``max_wall_time`` runs out and on SIGINT or
        SIGTERM (which then raise :class:`kinetic.Interrupted`, its ``result`` holding what
        was computed, as for ``cancel``).  A resumed run gives the
        same numbers, bit for bit, as one never interrupted.  Only a checkpointed run (the
        ``kinetic`` CLI always asks for one) installs SIGINT/SIGTERM handlers, for the
        duration of the call; without ``checkpoint`` the process's handlers are untouched and
        Ctrl-C raises ``KeyboardInterrupt`` as usual (no result attached; the replicas stop
        at their next pause point before it propagates).
    checkpoint_interval : float
        Seconds of wall clock between checkpoints.
    max_wall_time : float, optional
        Wall-clock budget in seconds: the run stops and returns the observations every
        replica has reached (``status`` says how far).  As the replicas advance together
        that is about as far as the budget allows with any ``workers``: with more replicas
        than workers each replica gets its share of the time, chunk by chunk.
        With ``checkpoint`` the budget is for the whole run: the time spent before an
        interruption is stored in the checkpoint and counts when the run resumes.
    cancel : threading.Event, optional
        Set it from another thread to abandon the run: the replicas stop at their next pause
        point (at most ``BLOCK_EVENTS`` events later), the checkpoint (if any) is saved and
        :class:`kinetic.Cancelled` is raised.  Its ``result`` attribute is the Trajectory of
        what was computed: the rows every replica reached, NaN after them, as under a
        budget, with ``status_code`` ``Trajectory.STATUS_CANCELLED`` (``STATUS_SUCCESS`` if
        every time had been reached).
    acceleration : None, "bond-scaling" or BondScaling
        None (the default): the exact chain.  ``"bond-scaling"`` (default settings) or a
        :class:`kinetic.BondScaling`: hops across quasi-equilibrated fast bonds are slowed
        by one factor per bond, for long runs at small x (:mod:`kinetic.acceleration`):
        the stationary law of one-species models is kept exactly, the transient to an
        accuracy set by ``BondScaling.margin``; a :class:`kinetic.ScalingErrorWarning` says
        when the estimated scaling error exceeds ``BondScaling.tolerance`` at a time every
        replica reached, and names the margin that meets it.  Not with
        ``algorithm="rejection"``.
    strict_grains : bool
        Refuse (``ValueError``) densities that are not whole grains at this capacity,
        instead of warning and rounding them.

    Returns
    -------
    Trajectory
        ``density`` the ensemble mean, ``sem`` its standard error (NaN for one replica),
        ``replicas`` per-replica densities (counts / capacity), ``stats`` a
        :class:`kinetic.KMCStats` (every field documented there): the events executed
        (``events`` over every session of a checkpointed run, ``session_events`` in this
        call), ``attempts`` (rejection), ``wall_time`` (this call), ``wall_time_total``,
        ``events_per_second``, ``workers`` and ``replicas_observed`` (how many leading times
        each replica reached).  With acceleration it also holds the bond factors per
        observation time (``bond_factors``, ``scaling_min``, ``scaling_median``,
        ``scaled_bonds``), ``stages`` and ``guard_trips``, and the estimate of the run's
        scaling error (:mod:`kinetic.scaling_error`: ``scaling_error`` per time and the
        ``scaling_error_*`` fields); ``metadata["acceleration"]`` holds the settings.
        ``model`` is the model simulated.  Under a budget
        every requested time keeps its row: the times not reached by every replica hold NaN
        (in ``density``, ``sem``, ``replicas``, ``tracers`` and the per-time ``stats``),
        ``observed`` counts the rows reached and ``status_code`` is
        ``Trajectory.STATUS_BUDGET``.  A replica that got further than the others holds NaN
        there too (a common prefix of rows); ``stats.replicas_observed`` says how far
        each got.  The same Trajectory, with ``STATUS_CANCELLED``, is the ``result`` of the
        :class:`kinetic.Cancelled` or :class:`kinetic.Interrupted` a stop on request raises.
        All replicas are in memory at once (and in the checkpoint) while they run.
    """
    args = _check_arguments(
        model, times, capacity=capacity, replicas=replicas, seed=seed, workers=workers,
        algorithm=algorithm, track_grains=track_grains, protocol=protocol, cancel=cancel,
        acceleration=acceleration,
    )  # fmt: skip
    counts0 = initial_counts(model, initial, args.capacity, counts)
    check_whole_grains(model, initial, counts0, args.capacity, strict_grains)
    plan = _plan(model, args, counts0)
    estimate = {}  # the scaling-error estimate, computed once the ensemble has run

    def collect(outcome, stopped=None) -> Trajectory:
        if plan.scaling is not None and not estimate:
            estimate.update(plan.scaling_error())
        return _collect(plan, outcome, _time.perf_counter() - start, stopped, estimate)

    start = _time.perf_counter()
    try:
        outcome = run_ensemble(
            plan.replica, args.replicas, args.workers, progress=progress,
            checkpoint=None if checkpoint is None else Path(checkpoint),
            checkpoint_interval=checkpoint_interval, max_wall_time=max_wall_time,
            fingerprint=None if checkpoint is None else plan.fingerprint(),
            n_chunks=len(plan.chunks), cancel=cancel,
        )  # fmt: skip
    except (_ensemble.Interrupted, _ensemble.Cancelled) as stopped:
        if stopped.outcome is not None:  # what was computed travels with the exception
            stopped.result = collect(stopped.outcome, stopped)
        raise
    result = collect(outcome)
    if args.acceleration is not None:
        warn_if_over(result.stats, args.obs, result.observed, args.acceleration, stacklevel=2)
    return result


@dataclass(frozen=True)
class _Arguments:
    """The arguments of :func:`simulate_kmc` that describe the run, checked and resolved."""

    capacity: int
    replicas: int
    obs: np.ndarray  # the observation times
    algorithm: str
    workers: int  # threads actually used: at most one per replica
    track: bool  # tracked grains (always with "rejection")
    protocol: Protocol
    seed: int | None  # as given (None for a SeedSequence), for the metadata
    root: np.random.SeedSequence
    acceleration: BondScaling | None


def _check_arguments(
    model, times, *, capacity, replicas, seed, workers, algorithm, track_grains, protocol,
    cancel, acceleration,
) -> _Arguments:  # fmt: skip
    """Validate :func:`simulate_kmc`'s arguments (``ValueError`` naming the bad one)."""
    if not isinstance(model, Model):
        raise ValueError("model must be a kinetic.Model")
    capacity = _validate.integer("capacity", capacity, minimum=1)
    replicas = _validate.integer("replicas", replicas, minimum=1)
    obs = _validate.times("times", times)
    if algorithm not in ALGORITHMS:
        raise ValueError(f"algorithm must be one of {ALGORITHMS}, got {algorithm!r}")
    if workers is not None:
        workers = _validate.integer("workers", workers, minimum=1)
    if cancel is not None and not callable(getattr(cancel, "is_set", None)):
        raise ValueError(f"cancel must be a threading.Event or None, got {cancel!r}")
    protocol = Protocol.resolve(protocol, model.x, model.n_species)
    identity = all(isinstance(s.activity, Identity) for s in model.species)
    if algorithm == "rejection" and not identity:
        raise ValueError("algorithm 'rejection' needs the identity activity f = rho; use 'tree'")
    settings = resolve_acceleration(acceleration)
    if settings is not None and algorithm == "rejection":
        raise ValueError(
            "acceleration is not available with algorithm 'rejection' (every grain attempts at "
            "rate 1 whatever the scaling, so nothing is gained): use 'tree' or 'composition'"
        )
    if isinstance(seed, np.random.SeedSequence):
        root = seed
    elif seed is None or (isinstance(seed, int | np.integer) and not isinstance(seed, bool)):
        root = np.random.SeedSequence(seed)
    else:
        raise ValueError(f"seed must be an int, a numpy SeedSequence or None, got {seed!r}")
    return _Arguments(
        capacity=capacity,
        replicas=replicas,
        obs=obs,
        algorithm=algorithm,
        workers=min(replicas, workers or os.cpu_count() or 1),
        track=bool(track_grains) or algorithm == "rejection",
        protocol=protocol,
        seed=None if isinstance(seed, np.random.SeedSequence) else seed,
        root=root,
        acceleration=settings,
    )


@dataclass(frozen=True)
class _Plan:
    """Everything a run needs before its replicas start: the rate tables, the chunks between
    observation times and switches, one seed per replica, the scaling plan, the metadata."""

    model: Model
    args: _Arguments
    counts0: np.ndarray  # (n_species, n_planes) initial counts
    tables: object  # kinetic.rates.RateTables
    chunks: list
    children: list  # one SeedSequence per replica
    scaling: ScalingPlan | None
    metadata: dict

    def replica(self, r: int) -> _Replica:
        """Replica r at time 0 (built afresh unless a checkpoint is resumed)."""
        a = self.args
        return _Replica(
            self.counts0, self.tables, a.capacity, self.chunks, a.obs.size, self.children[r],
            a.algorithm, a.track, self.scaling,
        )  # fmt: skip

    def fingerprint(self) -> dict:
        """What a checkpoint must have been written for (:func:`_fingerprint`)."""
        a = self.args
        return _fingerprint(
            self.model, self.counts0, a.capacity, a.replicas, a.algorithm, a.track, a.obs,
            a.protocol, a.root, a.acceleration, self.tables,
        )  # fmt: skip

    def scaling_error(self) -> dict:
        """The scaling-error estimate of an accelerated run (:mod:`kinetic.scaling_error`)."""
        a = self.args
        rho0 = self.counts0 / a.capacity
        return scaling_error_stats(self.model, rho0, a.obs, a.protocol, self.scaling, a.capacity)


def _plan(model: Model, args: _Arguments, counts0: np.ndarray) -> _Plan:
    """The plan of a run from its checked arguments and initial counts."""
    tables = rate_tables(model, args.capacity)
    settings, scaling = args.acceleration, None
    if settings is not None:
        reference = None
        if settings.collective:
            rho0 = counts0 / args.capacity
            reference = reference_column(model, rho0, args.protocol, float(args.obs[-1]))
            if reference is None:
                warnings.warn(
                    "acceleration: the master equation of the reference column failed, so no "
                    "bond is scaled (the run is the exact chain)",
                    RuntimeWarning,
                    stacklevel=3,
                )
        scaling = ScalingPlan(settings, tables, args.capacity, reference)
    root = args.root
    metadata = {
        "solver": "kmc",
        "model": model.describe(),
        "protocol": args.protocol.describe(),
        "capacity": args.capacity,
        "replicas": args.replicas,
        "algorithm": args.algorithm,
        "track_grains": args.track,
        "seed": args.seed,
        "seed_entropy": str(root.entropy),
        "seed_spawn_key": list(root.spawn_key),
        "initial_counts": counts0.tolist(),
        "acceleration": None if settings is None else settings.describe(),
    }
    return _Plan(
        model=model,
        args=args,
        counts0=counts0,
        tables=tables,
        chunks=_chunks(args.protocol, args.obs, model.n_species),
        children=root.spawn(args.replicas),
        scaling=scaling,
        metadata=metadata,
    )


def _collect(
    plan: _Plan,
    outcome: _ensemble.EnsembleOutcome,
    wall: float,
    stopped: BaseException | None,
    estimate: dict,
) -> Trajectory:
    """The Trajectory of an ensemble run, finished or stopped (budget, signal, cancel): the
    rows every replica reached, NaN after them, and a status saying why it stopped."""
    model, obs, capacity = plan.model, plan.args.obs, plan.args.capacity
    results = [
        outcome.finished[r]
        if r in outcome.finished
        else _partial_result(outcome.partial.get(r), obs.size, model.n_planes, model.n_species)
        for r in range(outcome.replicas)
    ]
    reached = min(res.observed for res in results)
    status, code = _status(outcome, stopped, reached, obs)
    # one row per requested time; rows not reached by every replica are NaN
    density = _unreached_nan(
        np.stack([res.counts for res in results]).astype(float) / capacity, reached
    )
    density = np.moveaxis(density, -1, -2)  # (R, T, K, S) -> (R, T, S, K)
    tracers = None
    if plan.args.track:
        msd = _unreached_nan(np.stack([res.msd for res in results]), reached)
        height = _unreached_nan(np.stack([res.height for res in results]), reached)
        tracers = {
            "msd": msd.mean(axis=0),
            "msd_sem": standard_error(msd),
            "mean_height": height.mean(axis=0),
            "mean_height_sem": standard_error(height),
        }
    return Trajectory(
        obs,
        density.mean(axis=0),
        model.species_names,
        status,
        plan.metadata,
        sem=standard_error(density),
        replicas=density,
        stats=_stats(plan, outcome, results, reached, wall, estimate),
        tracers=tracers,
        status_code=code,
        observed=reached,
        model=model,
    )


def _status(outcome, stopped, reached: int, obs: np.ndarray) -> tuple[str, Status]:
    """The status message and code of a run whose replicas all reached ``reached`` rows."""
    if reached >= obs.size:
        return "success", Status.SUCCESS
    t_reached = float(obs[reached - 1]) if reached else 0.0
    if isinstance(stopped, _ensemble.Interrupted):
        why, code = f"interrupted by {signal.Signals(stopped.signum).name}", Status.CANCELLED
    elif isinstance(stopped, _ensemble.Cancelled):
        why, code = "cancelled", Status.CANCELLED
    else:
        why, code = "budget: stopped", Status.BUDGET
    return f"{why} after {outcome.spent:.3g} s of wall time, observed up to t = {t_reached:g}", code


def _stats(plan: _Plan, outcome, results, reached: int, wall: float, estimate: dict) -> KMCStats:
    """The run's :class:`kinetic.KMCStats` (with acceleration, the per-time scaling summary and
    the scaling-error estimate, NaN in the rows not reached by every replica)."""
    events = int(sum(res.events for res in results))
    session_events = events - outcome.events_before
    scaling = {}
    if plan.scaling is not None:
        n_obs = plan.args.obs.size
        scaling.update(_scaling_stats(results, reached, n_obs, plan.model.n_planes))
        scaling.update(_reached_rows(estimate, reached, n_obs))
    return KMCStats(
        events=events,
        attempts=int(sum(res.attempts for res in results)),
        session_events=session_events,
        wall_time=wall,
        wall_time_total=outcome.spent,
        events_per_second=session_events / wall if wall > 0 else float("nan"),
        workers=plan.args.workers,
        replicas_observed=[int(res.observed) for res in results],
        capacity=plan.args.capacity,
        replicas=plan.args.replicas,
        **scaling,
    )


def _unreached_nan(per_replica: np.ndarray, reached: int) -> np.ndarray:
    """``per_replica`` (R, T, ...) as floats with the rows from ``reached`` on set to NaN."""
    out = np.array(per_replica, dtype=float)
    out[:, reached:] = np.nan
    return out


def _reached_rows(estimate: dict, reached: int, n_obs: int) -> dict:
    """The scaling-error estimate with the per-time rows not reached by every replica NaN."""
    out = {}
    for key, value in estimate.items():
        if isinstance(value, np.ndarray) and value.shape[:1] == (n_obs,):
            value = np.array(value, dtype=float)
            value[reached:] = np.nan
        out[key] = value
    return out


def _fingerprint(
    model, counts0, capacity, replicas, algorithm, track, obs, protocol, root, settings, tables
) -> dict:
    """Everything that determines the random stream of a run, part by part, so that a
    checkpoint of another run is refused with the parts that changed named.

    The model enters by content: every species' size and x, its activity and mobility (the
    built-in ones by their parameters, user functions by the digest of their code and
    captured values, :func:`kinetic._identity.content_digest`; their derivatives and
    logarithms do not enter the chain) and the rate tables built from them; then the
    initial counts, the settings, the seed, ``BLOCK_EVENTS``, the package version and the
    digest of the kernel sources.
    """
    from ._version import __version__

    def digest(*arrays) -> str:
        hasher = hashlib.sha256()
        for array in arrays:
            array = np.ascontiguousarray(array)
            hasher.update(f"{array.dtype.str}{array.shape}".encode())
            hasher.update(array.tobytes())
        return hasher.hexdigest()

    parts = {
        "kinetic version": __version__,
        "kernel sources": _kernel_sources.SOURCE_DIGEST,
        "model kind": model.kind,
        "n_planes": model.n_planes,
        "species": list(model.species_names),
    }
    for sp in model.species:
        of = "" if model.n_species == 1 else f" of species {sp.name!r}"
        parts[f"size{of}"] = float(sp.size)
        parts[f"x{of}"] = float(sp.x)
        for role, letter, fun in (("activity", "f", sp.activity), ("mobility", "g", sp.mobility)):
            name = f"{role} {letter}{of}"
            if isinstance(fun, UserFunction):
                parts[name] = content_digest(fun.fn, f"checkpoint: {name}")
            else:
                parts[name] = repr(fun.describe())
    parts.update({
        "rate tables": digest(tables.act, tables.mob, tables.sizes),
        "initial counts": digest(counts0),
        "capacity": capacity,
        "replicas": replicas,
        "algorithm": algorithm,
        "track_grains": track,
        "times": digest(obs),
        "protocol": repr(protocol.describe()),
        "seed": repr((root.entropy, root.spawn_key)),
        "BLOCK_EVENTS": BLOCK_EVENTS,
        "acceleration": None if settings is None else repr(_chain_settings(settings)),
    })  # fmt: skip
    return parts


def _chain_settings(settings: BondScaling) -> dict:
    """The settings that change the accelerated chain (the tolerance only changes what is
    reported, so a checkpoint resumes whatever it is)."""
    return {k: v for k, v in settings.describe().items() if k != "tolerance"}


def _partial_result(replica, n_obs: int, n_planes: int, n_species: int) -> _ReplicaResult:
    """What a paused (or never started) replica has observed so far."""
    if replica is None:
        empty = np.zeros((n_obs, n_planes, n_species), dtype=np.int64)
        none = np.zeros((n_obs, n_species))
        return _ReplicaResult(empty, 0, 0, none, none, observed=0)
    return replica.result()


def _scaling_stats(results, reached: int, n_obs: int, n_planes: int) -> dict:
    """Ensemble summary of the bond factors at every observation time (NaN where some
    replica did not reach it)."""
    none = np.ones((n_obs, n_planes - 1))  # a replica that never started (reached = 0)
    factors = np.stack(
        [none if res.bond_factors is None else res.bond_factors for res in results]
    )  # (R, T, K-1)
    factors = factors[:, :reached]
    per_time = {
        "bond_factors": np.median(factors, axis=0),
        "scaling_min": factors.min(axis=(0, 2)),
        "scaling_median": np.median(np.median(factors, axis=2), axis=0),
        "scaled_bonds": np.count_nonzero(factors < 1.0, axis=2).mean(axis=0),
    }
    return {
        **{
            key: np.concatenate([value, np.full((n_obs - reached, *value.shape[1:]), np.nan)])
            for key, value in per_time.items()
        },
        "stages": int(sum(res.stages for res in results)),
        "guard_trips": int(sum(res.trips for res in results)),
    }


def _chunks(protocol: Protocol, obs: np.ndarray, n_species: int):
    """(t_stop, p_up, p_down, observation index or -1, segment, segment start) for every
    piece of the run."""
    pieces = []
    j = 0
    for segment, (t_start, t_stop, x) in enumerate(protocol.segments(obs[-1])):
        xs = np.broadcast_to(np.asarray(x, dtype=float), (n_species,))
        p_up, p_down = xs / (1.0 + xs), 1.0 / (1.0 + xs)
        while j < obs.size and obs[j] <= t_stop:
            if obs[j] >= t_start:
                pieces.append((float(obs[j]), p_up, p_down, j, segment, t_start))
            j += 1
        if t_stop > t_start and (not pieces or pieces[-1][0] < t_stop):
            pieces.append((float(t_stop), p_up, p_down, -1, segment, t_start))
    return pieces


@dataclass
class _ReplicaResult:
    counts: np.ndarray  # (T, K, S)
    events: int
    attempts: int
    msd: np.ndarray | None
    height: np.ndarray | None
    observed: int = 0
    bond_factors: np.ndarray | None = None  # (T, K-1) with acceleration
    stages: int = 0
    trips: int = 0


class _Replica:
    """One replica's complete state: advancing it in pieces gives the same numbers as in one go.

    Everything the continuation depends on is here (integer state, time, position in the
    chunk list, the generator, the tracked grains, what was observed so far), so a replica
    can be pickled between kernel calls and resumed bit for bit.
    """

    def __init__(
        self, counts0, tables, capacity, chunks, n_obs, seed_seq, algorithm, track, plan=None
    ):
        n_species, n_planes = counts0.shape
        self.algorithm, self.track = algorithm, track
        self.tables, self.chunks = tables, chunks
        self.rng = np.random.Generator(np.random.PCG64(seed_seq))
        self.counts = np.ascontiguousarray(counts0.T).astype(np.int64)  # (K, S)
        self.occ = self.counts @ tables.sizes
        if track:
            self.grain_species, self.grain_plane = _grains(self.counts)
            self.grain_start = self.grain_plane.copy()
        else:
            self.grain_species = self.grain_plane = np.zeros(0, dtype=np.int64)
            self.grain_start = self.grain_plane
        if track and algorithm in ("tree", "composition"):
            self.members = _membership(self.counts, self.grain_plane, self.grain_species, capacity)
        else:
            self.members = np.zeros((1, 1, 1), dtype=np.int32)
        self.tree = np.zeros(2 * (1 << max(1, int(np.ceil(np.log2(n_planes))))))
        # composition-rejection work arrays (rebuilt by every kernel call; kept for reuse)
        self.work = _composition.workspace(n_planes) if algorithm == "composition" else ()
        self.out = np.zeros((n_obs, n_planes, n_species), dtype=np.int64)
        self.msd = np.zeros((n_obs, n_species)) if track else None
        self.height = np.zeros((n_obs, n_species)) if track else None
        self.t = 0.0
        self.chunk = 0
        self.observed = 0
        self.events = 0
        self.attempts = 0
        self.clock = None if plan is None else ScalingClock(plan, n_planes)
        self.bond_factors = None if plan is None else np.ones((n_obs, n_planes - 1))

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        if self.algorithm == "composition" and not isinstance(self.work, _composition.Workspace):
            # a checkpoint written before the work arrays were a Workspace holds a plain tuple
            self.work = _composition.Workspace(*self.work)

    @property
    def done(self) -> bool:
        return self.chunk >= len(self.chunks)

    def advance(self, pause=None, on_chunk=None, until: int | None = None) -> bool:
        """Run chunk by chunk to the end (or to the start of chunk ``until``); stop early if
        ``pause()`` returns True between kernel calls, and then return True."""
        tables, chunks, clock = self.tables, self.chunks, self.clock
        last = len(chunks) if until is None else min(until, len(chunks))
        while self.chunk < last:
            t_stop, p_up, p_down, index, segment, t_start = chunks[self.chunk]
            if clock is not None and segment != clock.segment:
                clock.start_segment(segment, t_start, p_up, p_down)
            rates = _kernel.Rates(tables.act, tables.mob, tables.sizes, p_up, p_down)
            while self.t < t_stop:
                if pause is not None and pause():
                    return True
                if clock is None:
                    self._kernel(rates, t_stop)
                else:
                    self._scaled_kernel(rates, t_stop)
            if index >= 0:
                self._observe(index)
            self.chunk += 1
            if on_chunk is not None:
                on_chunk()
        return False

    def _scaled_kernel(self, rates, t_stop) -> None:
        """One kernel call under bond scaling: up to the end of the stage at most; then the
        next stage, or a restart of the clock if the guard tripped."""
        clock = self.clock
        t_call = min(t_stop, clock.stage_end)
        # a stage that scales nothing runs the exact chain's own kernel: no factor, no guard
        tripped = self._kernel(rates, t_call, None if clock.idle else clock.kernel_state)
        if tripped >= 0:
            clock.trips += 1
            clock.restart(self.t)
        elif self.t >= clock.stage_end:
            clock.next_stage(self.counts, self.occ)

    def _kernel(self, rates, t_stop, scaling=None) -> int:
        """One kernel call towards t_stop; returns the bond that tripped the guard or -1."""
        tripped = -1
        state = _kernel.State(self.counts, self.occ)
        if self.algorithm == "tree":
            self.t, moved, tripped = _kernel.advance_tree(
                state, rates, self.tree, self.t, t_stop, BLOCK_EVENTS, self.rng, self.track,
                self.members, scaling,
            )  # fmt: skip
        elif self.algorithm == "composition":
            self.t, moved, tripped = _composition.advance_composition(
                state, rates, self.t, t_stop, BLOCK_EVENTS, self.rng, self.track, self.members,
                scaling, self.work,
            )  # fmt: skip
        else:
            self.t, moved, tried = _kernel.advance_rejection(
                state, rates, self.grain_species, self.grain_plane, self.t, t_stop,
                BLOCK_EVENTS, self.rng,
            )  # fmt: skip
            self.attempts += tried
        self.events += moved
        return tripped

    def _observe(self, index: int) -> None:
        self.out[index] = self.counts
        self.observed = index + 1
        if self.clock is not None:
            self.bond_factors[index] = self.clock.bond
        if self.track and self.algorithm in ("tree", "composition"):
            _kernel.planes_from_members(self.counts, self.members, self.grain_plane)
        if self.track:
            _kernel.tracer_moments(
                self.grain_plane, self.grain_start, self.grain_species, self.counts.shape[1],
                self.msd[index], self.height[index],
            )  # fmt: skip

    def result(self) -> _ReplicaResult:
        clock = self.clock
        return _ReplicaResult(
            self.out, self.events, self.attempts, self.msd, self.height, self.observed,
            self.bond_factors, 0 if clock is None else clock.stages,
            0 if clock is None else clock.trips,
        )  # fmt: skip


def _grains(counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Grain ids ordered by (plane, species): their species and planes."""
    n_planes, n_species = counts.shape
    flat = counts.ravel()
    planes = np.repeat(np.repeat(np.arange(n_planes), n_species), flat).astype(np.int64)
    species = np.repeat(np.tile(np.arange(n_species), n_planes), flat).astype(np.int64)
    return species, planes


def _membership(counts, grain_plane, grain_species, capacity):
    """members[j, i, :counts[j, i]] lists the grains of species i on plane j."""
    n_planes, n_species = counts.shape
    members = np.zeros((n_planes, n_species, capacity), dtype=np.int32)
    flat = counts.ravel()
    starts = np.concatenate([[0], np.cumsum(flat)[:-1]])
    grains = np.arange(grain_plane.size)
    slot_of = (grains - np.repeat(starts, flat)).astype(np.int32)
    members[grain_plane, grain_species, slot_of] = grains
    return members
