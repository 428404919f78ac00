"""The scaling error of a bond-scaling run, estimated from the master equation.

Bond scaling (:mod:`kinetic.acceleration`) keeps the stationary law and approximates the
transient: a slowed bond lags behind what the exact chain does.  Every accelerated
:func:`kinetic.simulate_kmc` result carries an estimate of that lag per observation time,
computed by :func:`estimate_scaling_error`:

The method.  The mean-field master equation (paper Eqs. (1), (9), (16)) is integrated twice
from the run's own start (``counts / capacity``) under the run's protocol: once as it is,
once with the net current across every bond k multiplied by the factor the run's rule gives
that bond,

    s_k(t, u) = min(1, G_k(t) max_i sigma_i(t, U_k)),    U_k = L (u_k + u_{k+1}),

replayed stage by stage exactly as ``kinetic.acceleration.ScalingClock`` plans it: the
same stage ages ``a_j = a_0 r^j`` after the start and after every protocol switch, the same
per-bond tables ``sigma_i = min(1, margin / (a_j Lambda_i(U)))`` (interpolated linearly
between whole occupied sites) and the same collective allowances ``G_k`` (computed on the
same reference column, a function of time only).  Only the bond's occupied volume is the
mean field's instead of each replica's own.  The estimate is the difference, scaled minus
unscaled, of the densities and of the observables built from them, at every observation
time: the lag the scaling causes in the mean field.  Both integrations share their step
boundaries, so up to the first scaled stage the estimate is exactly 0.

What it does not include: the finite-L bias of the chain itself (the same with and without
scaling), the noise of the ensemble (its ``sem``), and the clock restarts of the guard (a
run with ``stats["guard_trips"] > 0`` followed another schedule after the trip).  It is
calibrated against the exact chain in the test suite: on the cases of the accuracy grid the
accelerated ensemble's difference from the exact one stays within twice the estimate plus
two standard errors (physics notes "The scaling error, estimated").

Cost: two stiff integrations of S K equations (LSODA, banded Jacobian; right-hand side and
Jacobian compiled for the built-in functions) over the run's stages, measured on a loaded
2-core machine: 0.7 s for K = 40, L = 200 to t = 1e12 (the compaction study's smoke run,
under 2 % of its 8-replica accelerated KMC), 0.9-2 s on the cases of the scaling-accuracy
benchmark (1-30 % of those short accelerated runs; Performance page).  When the estimate
exceeds :attr:`kinetic.BondScaling.tolerance` the margin is doubled until the estimate meets
it (re-running the scaled integration only), and a :class:`ScalingErrorWarning` names the
times and that margin.
"""

from __future__ import annotations

import dataclasses
import math
import time as _time
import warnings
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp

from ._kernels import bond_scaling as _kernel
from ._kernels import master_rodas as _rodas
from .acceleration import BondScaling, ScalingPlan, reference_column, resolve_acceleration
from .master import _builtin_functions, _MasterSystem
from .model import Model
from .observables import bulk_density, centre_of_mass, energy, lowest_planes_density
from .protocol import Protocol
from .rates import rate_tables
from .solver_stats import KMCStats

__all__ = ["ScalingErrorWarning", "estimate_scaling_error"]

#: the margin search tries ``margin * 2**n`` for n = 1 .. MARGIN_DOUBLINGS
MARGIN_DOUBLINGS = 10
#: tolerances of the two integrations (relative; absolute in densities)
RTOL, ATOL = 1e-6, 1e-9
#: planes averaged by the lowest-planes observable of the estimate (fewer in a shorter column)
LOWEST_PLANES = 10
#: the observables estimated, as ``stats["scaling_error_<name>"]``
OBSERVABLES = ("lowest_planes_density", "bulk_density", "energy", "centre_of_mass")


class ScalingErrorWarning(UserWarning):
    """An accelerated run's estimated scaling error exceeds ``BondScaling.tolerance`` (or could
    not be estimated): the message names the times and the margin that would meet it."""


@dataclass
class _Segment:
    """One protocol segment ``[t0, t1)`` at gravity ratios ``x`` and its stages: stage j
    starts at ``t0 + starts[j]`` with the tables ``sigma[j]`` (S, 2L+1) and ``allow[j]``
    (K-1,), None where the stage scales nothing; nothing is scaled before ``starts[0]``."""

    t0: float
    t1: float
    x: np.ndarray
    starts: np.ndarray
    sigma: list
    allow: list


def stage_schedule(
    plan: ScalingPlan, protocol: Protocol, t_end: float, n_planes: int
) -> list[_Segment]:
    """The stages of ``ScalingClock`` over ``[0, t_end]`` (without
    guard trips), per protocol segment.

    In a segment starting at ``t_s`` nothing is scaled before ``t_s + a_0``
    (``a_0 = margin / max Lambda``); stage j covers ``[t_s + a_j, t_s + a_{j+1})`` with
    ``a_j = a_0 r^j`` and the tables of age ``a_j``, as in ``ScalingClock.next_stage``.
    """
    settings = plan.settings
    ratio = settings.stage_ratio
    n_species = plan.tables.act.shape[0]
    segments: list[_Segment] = []
    for t_start, t_stop, x in protocol.segments(t_end):
        if t_stop <= t_start:
            continue
        xs = np.broadcast_to(np.asarray(x, dtype=float), (n_species,)).copy()
        p_up, p_down = xs / (1.0 + xs), 1.0 / (1.0 + xs)
        rates = plan.rates(p_up, p_down)
        fastest = float(rates.max())
        first_age = settings.margin / fastest if fastest > 0 else math.inf
        starts, sigmas, allows = [], [], []
        stage = 0
        while t_start + first_age * ratio**stage < t_stop:
            age = first_age * ratio**stage
            with np.errstate(divide="ignore", over="ignore"):
                sigma = np.minimum(1.0, settings.margin / (age * rates))
            sigma[rates <= 0.0] = 1.0
            allow = plan.allowances(p_up, p_down, t_start + age, age, n_planes)
            idle = np.all(np.isinf(allow)) or sigma.min() >= 1.0  # ScalingClock.idle
            starts.append(age)
            sigmas.append(None if idle else sigma)
            allows.append(None if idle else allow.copy())
            stage += 1
        segments.append(_Segment(t_start, t_stop, xs, np.array(starts), sigmas, allows))
    return segments


class _ScaledColumn:
    """Right-hand side and Jacobian of the master equation on one protocol segment, in time
    since its start, with the net current across bond k multiplied by the factor ``s_k(u)``
    of the stage in force (1 everywhere when ``scaled`` is False)."""

    def __init__(self, model: Model, capacity: int, segment: _Segment, scaled: bool):
        self.model = model
        self.system = _MasterSystem(model, segment.x, ATOL)
        self.capacity = float(capacity)
        self.segment = segment
        self.scaled = scaled
        self.shape = (model.n_planes, model.n_species)
        self.sizes = model.sizes.astype(float)
        self.builtin = _builtin_functions(model)
        if self.builtin:
            mobs = [sp_.mobility for sp_ in model.species]
            self.log_d0 = np.log([m.d0 for m in mobs])
            self.alpha = np.array([m.alpha for m in mobs], dtype=float)
            self.power = np.array([m.power for m in mobs], dtype=float)
        self.mob = np.empty(self.shape)
        self.dmob = np.empty(self.shape)
        self.act = np.empty(self.shape)
        self.ones = np.ones(model.n_planes - 1)
        self.out = np.empty(model.n_planes - 1)
        n = model.n_species
        self.band = 2 * n - 1  # half-bandwidth of the plane-major Jacobian
        self.lower = np.empty((n, n, model.n_planes - 1))
        self.upper = np.empty((n, n, model.n_planes - 1))

    def factors(self, t: float, y: np.ndarray) -> np.ndarray:
        """Every bond's factor at local time ``t`` in state ``y`` (K, S)
        (:func:`kinetic._kernels.bond_scaling.mean_field_bond_factors`)."""
        if not self.scaled:
            return self.ones
        stage = int(np.searchsorted(self.segment.starts, t, side="right")) - 1
        if stage < 0 or self.segment.sigma[stage] is None:
            return self.ones
        _kernel.mean_field_bond_factors(
            y, self.sizes, self.capacity, self.segment.sigma[stage], self.segment.allow[stage],
            self.out,
        )  # fmt: skip
        return self.out

    def rhs(self, t: float, y: np.ndarray) -> np.ndarray:
        state = y.reshape(self.shape)
        if self.builtin:  # identity activities, frustrated mobilities: compiled
            _rodas.mobilities(
                state, self.sizes, self.log_d0, self.alpha, self.power, self.mob, self.dmob
            )
            act = state
        else:
            u = state @ self.sizes
            for i, species in enumerate(self.model.species):
                self.act[:, i] = species.activity(state[:, i])
                self.mob[:, i] = species.mobility(u)
            act = self.act
        out = np.empty(self.shape)
        _kernel.scaled_rate_of_change(
            act, self.mob, self.system.p_up, self.system.p_down, self.factors(t, state), out
        )
        return out.ravel()

    def jacobian(self, t: float, y: np.ndarray) -> np.ndarray:
        """The banded Jacobian (LSODA's layout) at frozen factors: their slope in U is left
        out, as it multiplies the net current of a scaled bond, near 0 where the rule
        scales."""
        state = y.reshape(self.shape)
        if self.builtin:
            _rodas.mobilities(
                state, self.sizes, self.log_d0, self.alpha, self.power, self.mob, self.dmob
            )
            _kernel.frustrated_bond_derivatives(
                state, self.sizes, self.system.p_up, self.system.p_down, self.mob, self.dmob,
                self.lower, self.upper,
            )  # fmt: skip
            lower, upper = self.lower, self.upper
        else:
            lower, upper = self.system.bond_derivatives(self.system.unpack(y))
        ab = np.empty((2 * self.band + 1, y.size))
        _kernel.scaled_banded_jacobian(lower, upper, self.factors(t, state), self.band, ab)
        return ab


def _integrate(model, capacity, rho0, segments, obs, scaled: bool):
    """Densities (T, S, K) at ``obs``, segment by segment (LSODA, banded Jacobian; the factors
    jump at the stage boundaries, which the step control resolves); the factors applied only
    when ``scaled``.  None if the integrator failed."""
    out = np.full((obs.size, model.n_species, model.n_planes), np.nan)
    y = _MasterSystem.pack(rho0)
    filled = 0
    if obs[0] == 0.0:
        out[0] = rho0
        filled = 1
    for segment in segments:
        column = _ScaledColumn(model, capacity, segment, scaled)
        inside = obs[filled:]
        inside = inside[inside <= segment.t1]
        # in time since the segment start (precision of small steps late in a long run); the
        # segment's end is the last output, the start of the next segment
        span = segment.t1 - segment.t0
        at = inside - segment.t0
        if not at.size or at[-1] < span:
            at = np.append(at, span)
        run = solve_ivp(
            column.rhs, (0.0, span), y, method="LSODA", t_eval=at, rtol=RTOL, atol=ATOL,
            jac=column.jacobian, lband=column.band, uband=column.band,
        )  # fmt: skip
        if run.status != 0 or run.y.shape[1] != at.size or not np.all(np.isfinite(run.y)):
            return None
        if inside.size:
            states = run.y[:, : inside.size].T.reshape(inside.size, model.n_planes, -1)
            out[filled : filled + inside.size] = np.moveaxis(states, -1, -2)
            filled += inside.size
        y = run.y[:, -1]
    return out


def _observables(model: Model, density: np.ndarray) -> dict[str, np.ndarray]:
    n = min(LOWEST_PLANES, model.n_planes)
    return {
        "lowest_planes_density": lowest_planes_density(model, density, n),
        "bulk_density": bulk_density(model, density),
        "energy": energy(model, density),
        "centre_of_mass": centre_of_mass(model, density),
    }


def _difference(model: Model, scaled: np.ndarray, exact: np.ndarray) -> dict:
    delta = scaled - exact
    with np.errstate(invalid="ignore"):
        sizes = model.sizes.astype(float)[:, None]
        worst = np.nanmax(np.abs(delta) * sizes, axis=(1, 2), initial=0.0)
    worst[np.isnan(delta).any(axis=(1, 2))] = np.nan
    out = {"scaling_error": worst, "scaling_error_density": delta}
    a, b = _observables(model, scaled), _observables(model, exact)
    for name in OBSERVABLES:
        out[f"scaling_error_{name}"] = a[name] - b[name]
    return out


class _Estimator:
    """The two integrations of one run, the unscaled one kept for the margin search."""

    def __init__(self, model, rho0, obs, protocol, plan: ScalingPlan, capacity: int):
        self.model, self.rho0, self.obs = model, rho0, obs
        self.protocol, self.plan, self.capacity = protocol, plan, capacity
        self._exact = None  # (densities or None,) of the unscaled run, computed once

    def run(self, plan: ScalingPlan) -> dict | None:
        segments = stage_schedule(plan, self.protocol, float(self.obs[-1]), self.model.n_planes)
        if self._exact is None:
            self._exact = (
                _integrate(self.model, self.capacity, self.rho0, segments, self.obs, False),
            )
        exact = self._exact[0]
        scaled = _integrate(self.model, self.capacity, self.rho0, segments, self.obs, True)
        if exact is None or scaled is None:
            return None
        return _difference(self.model, scaled, exact)

    def with_margin(self, margin: float) -> ScalingPlan:
        settings = dataclasses.replace(self.plan.settings, margin=margin)
        plan = ScalingPlan(settings, self.plan.tables, self.capacity, self.plan.reference)
        plan._rates = self.plan._rates  # the bond tables do not depend on the margin
        return plan


def scaling_error_stats(model, rho0, obs, protocol, plan: ScalingPlan, capacity: int) -> dict:
    """The estimate's ``stats`` entries for a run planned by ``plan`` (see
    :func:`estimate_scaling_error`); ``scaling_error_margin`` is searched only when the
    estimate exceeds the tolerance at some time."""
    start = _time.perf_counter()
    estimator = _Estimator(model, rho0, obs, protocol, plan, capacity)
    settings = plan.settings
    estimate = estimator.run(plan)
    if estimate is None:
        nan = np.full((obs.size, model.n_species, model.n_planes), np.nan)
        estimate = _difference(model, nan, nan)
        margin = math.nan
    else:
        margin = settings.margin
        over = estimate["scaling_error"] > settings.tolerance
        if over.any():
            margin = math.inf
            for doubling in range(1, MARGIN_DOUBLINGS + 1):
                trial = settings.margin * 2.0**doubling
                again = estimator.run(estimator.with_margin(trial))
                if again is not None and np.all(again["scaling_error"] <= settings.tolerance):
                    margin = trial
                    break
    return {
        **estimate,
        "scaling_error_tolerance": settings.tolerance,
        "scaling_error_margin": margin,
        "scaling_error_wall_time": _time.perf_counter() - start,
    }


def warn_if_over(stats: KMCStats, times: np.ndarray, reached: int, settings: BondScaling,
                 stacklevel: int = 2) -> None:  # fmt: skip
    """The :class:`ScalingErrorWarning` of a run whose estimate, at the times every replica
    reached, exceeds the tolerance or could not be computed."""
    error = np.asarray(stats.scaling_error[:reached], dtype=float)
    if reached and np.isnan(error).all():
        warnings.warn(
            "acceleration: the scaling error could not be estimated (the master equation "
            "failed); check convergence by rerunning at twice the margin",
            ScalingErrorWarning,
            stacklevel=stacklevel,
        )
        return
    over = np.flatnonzero(error > settings.tolerance)
    if over.size == 0:
        return
    shown = ", ".join(f"{t:.3g}" for t in times[over[:6]]) + (", ..." if over.size > 6 else "")
    worst = int(over[np.argmax(error[over])])
    margin = stats.scaling_error_margin
    if np.isfinite(margin):
        advice = f"margin = {margin:g} (BondScaling(margin=...)) meets it"
    else:
        advice = (
            f"no margin up to {settings.margin * 2.0**MARGIN_DOUBLINGS:g} meets it; raise "
            "collective_margin or run the exact chain"
        )
    trips = int(stats.guard_trips or 0)
    if trips:
        advice += (
            f"; the guard restarted the clock {trips} time(s), which the estimate does not follow"
        )
    warnings.warn(
        f"acceleration: the estimated scaling error of the densities exceeds the tolerance "
        f"{settings.tolerance:g} at {over.size} of {reached} observation times (t = {shown}; "
        f"largest {error[worst]:.3g} at t = {times[worst]:.3g}) with margin = "
        f"{settings.margin:g}; {advice} (stats['scaling_error'])",
        ScalingErrorWarning,
        stacklevel=stacklevel,
    )


def estimate_scaling_error(
    model: Model,
    initial=None,
    times=None,
    *,
    counts=None,
    capacity: int,
    acceleration: str | BondScaling = "bond-scaling",
    protocol: Protocol | None = None,
) -> dict:
    """The scaling error a bond-scaling run would have, without running it.

    What :func:`kinetic.simulate_kmc` puts in ``stats`` with ``acceleration``: the master
    equation (paper Eqs. (1), (9), (16)) with every bond's current scaled as the run's rule
    scales it, stage by stage, minus the unscaled master equation, from the same start (see
    the module docstring).  Cheap (no KMC): use it to choose a margin before a long run.

    Parameters
    ----------
    model : Model
    initial : array_like
        As for :func:`kinetic.simulate_kmc`: densities (or None with ``counts``); the estimate
        starts from the whole grains ``counts_from_density(model, initial,
        capacity=capacity) / capacity``.
    times : array_like
        Strictly increasing observation times >= 0.
    counts : array_like, optional
        Instead of ``initial``: grain counts (whole numbers), as for
        :func:`kinetic.simulate_kmc`.
    capacity : int
        Sites per plane L (the rule's tables depend on it).
    acceleration : "bond-scaling" or BondScaling
        The settings of the run.
    protocol : Protocol, optional
        Piecewise-constant x(t).

    Returns
    -------
    dict
        Per observation time: ``scaling_error`` (T,), the largest ``s_i |drho^i_k|`` over
        species and planes (occupied fraction of a plane); ``scaling_error_density``
        (T, S, K), the signed density differences (scaled - unscaled, grains per site);
        ``scaling_error_lowest_planes_density``, ``scaling_error_bulk_density`` (occupied
        fractions), ``scaling_error_energy`` (grains x planes) (T,) and
        ``scaling_error_centre_of_mass`` (T, S) (planes), signed differences of those
        observables (the lowest 10 planes, fewer in a shorter column).  Over the run:
        ``scaling_error_tolerance`` (``BondScaling.tolerance``), ``scaling_error_margin``
        (the margin, or the smallest ``margin * 2**n`` for which the estimate meets the
        tolerance at every time; inf if none up to ``2**10`` times does, NaN if the master
        equation failed) and ``scaling_error_wall_time`` (s).
    """
    from .whole_grains import initial_counts

    if not isinstance(model, Model):
        raise ValueError("model must be a kinetic.Model")
    settings = resolve_acceleration(acceleration)
    if settings is None:
        raise ValueError("acceleration must be 'bond-scaling' or a kinetic.BondScaling, got None")
    from . import _validate

    capacity = _validate.integer("capacity", capacity, minimum=1)
    obs = _validate.times("times", times)
    protocol = Protocol.resolve(protocol, model.x, model.n_species)
    counts = initial_counts(model, initial, capacity, counts)
    plan = plan_for(model, settings, counts / capacity, protocol, obs, capacity)
    return scaling_error_stats(model, counts / capacity, obs, protocol, plan, capacity)


def plan_for(model, settings, rho0, protocol, obs, capacity) -> ScalingPlan:
    """The :class:`ScalingPlan` :func:`kinetic.simulate_kmc` builds for these settings."""
    reference = None
    if settings.collective:
        reference = reference_column(model, rho0, protocol, float(obs[-1]))
    return ScalingPlan(settings, rate_tables(model, capacity), capacity, reference)
