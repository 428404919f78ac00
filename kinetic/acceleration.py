"""Bond-symmetric rate scaling: KMC runs that follow compaction over many decades of time.

Why.  In a compacting column the dilute surface planes exchange grains back and forth about
0.4 times per grain and time unit (every grain attempts a hop at rate 1, and a hop into a
nearly empty plane succeeds with probability g(0) = D0 exp(-alpha), paper Eq. (2): 0.37 at
alpha = 1), while the dense planes below, which set the pace of compaction, move a few times
per decade.  The exact chain spends nearly all its events on
the surface and stops decades before compaction does.

What is scaled.  Every hop across bond (k, k+1) - up from plane k and down from plane k+1,
of every species - is multiplied by one factor ``s_k`` in (0, 1].  The factor depends on the
state only through what a hop across that bond cannot change: the bond's occupied sites
``U_k = u_k + u_{k+1}`` and which species it holds; otherwise only on time, through tables
fixed for a stage and the same for every state.  It therefore multiplies a hop and its
reverse alike, and for a reversible chain (one species: the monodisperse and general
models) each stage's generator satisfies detailed balance with the exact finite-L
stationary law, the product measure of the particle chain.  Only the transient is
approximated.  The one exception is the guard (below): it restarts the clock from the
run's own hop counts, so the factors depend on the run's history after a trip; the law is
exact as long as the guard does not trip (``Trajectory.stats["guard_trips"]``: 0 in every
case of the validation grid and in runs started at equilibrium, the guide's "Long runs"
section).

The rule.  After a quench - the start of the run, or a protocol switch - the column at age
``a`` (time since the quench) has relaxed every mode faster than about 1/a and changes on
the time scale ``a`` itself: compaction is logarithmic in time.  A bond much faster than
that is slaved to the slow planes and may be slowed, in two steps.

1. Per bond: it must still, per e-fold of the age, relax its own split ``margin`` times and
   make ``margin`` times as many hops as it takes to charge a reservoir holding a fraction
   :attr:`BondScaling.reservoir` of its grains (at most of a plane's capacity):

       sigma_k = min(1, margin / (a_j Lambda(U_k))),
       Lambda(U) = c(U) / max(V(U), reservoir * min(m, L/size)),    m = U // size

   ``c`` is the bond's equilibrium hop rate (each way), ``V`` the variance of its split,
   both from the chain's own stationary law restricted to the two planes
   (:mod:`kinetic._kernels.bond_scaling`); ``c/V`` is a tight upper bound of the two-plane
   chain's spectral gap.  ``a_j <= a`` is the age at the start of the current *stage*
   (stage ages ``a_j = a_0 r^j``, ``r`` = :attr:`BondScaling.stage_ratio`,
   ``a_0 = margin / max Lambda``, before which nothing is scaled).

2. Collectively (:attr:`BondScaling.collective`, the default): bonds scaled in series relax
   together like a diffusive stretch, about n^2 times more slowly than one of n bonds, so
   the per-bond rule alone lets a long run of them lag (in the validation grid of the
   guide's "Long runs" section, errors of 7 to 32 % in loose columns from a uniform start at
   x = 0.8 to 0.95, where the collective rule stays within 3 standard errors).  Each bond
   gets an allowance ``G_k >= 1`` per stage and

       s_k = min(1, G_k(t) max_i sigma_i(U_k))   (max over the species on the bond),

   with ``G_k`` computed from a *reference column*: the mean-field master equation
   integrated once per run from the same start under the same protocol
   (:func:`reference_column`), a deterministic function of time.  On it, every maximal run
   of consecutive bonds that step 1 would scale is an RC ladder (conductances ``s_k c_k``,
   plane capacitances ``2V``), and it is scaled only as far as its Elmore delay - an upper
   bound of its slowest time constant - stays :attr:`BondScaling.collective_margin` times
   below the age, with the conductances that need the fewest hops; a run that is too slow
   even unscaled is shortened from its driven end until it is not
   (:func:`kinetic._kernels.bond_scaling.stretch_allowances`).  A bond the reference column
   leaves empty keeps the per-bond rule (``G = 1``).  Where nothing can be scaled a stage
   runs the exact chain's own kernel (no factor, no guard).

Consequences.  Bonds that matter for the slow dynamics - ``Lambda ~ 1/a``, the compaction
front - are never scaled, and a run of scaled bonds stays ``collective_margin`` times faster
than the age as a whole.  As the packing compacts ``Lambda(U_k)`` falls and the factor rises
back towards 1 by itself.  A collapsing loose column (large x, early times) is not
quasi-equilibrated and is not scaled: there the run is the exact chain (same events, measured
in the same validation).  At small x, once the surface bonds are scaled, every e-fold of the
age costs about the same events (a scaled bond relaxes ``margin`` times per e-fold), so the
cost grows like ``log(t)`` rather than like ``t``.

The error this costs the transient is estimated in every result
(:mod:`kinetic.scaling_error`: the master equation with these factors against the unscaled
one) and warned about above :attr:`BondScaling.tolerance`.

Protocol switches reset every factor to 1 and restart the clock (a switch is a new quench).
A guard watches the assumption: over each stage the hops across every bond are counted up
and down; a scaled bond with at least :attr:`BondScaling.guard_firings` hops whose net
transfer exceeds :attr:`BondScaling.guard_imbalance` of them is not quasi-equilibrated, and
the clock restarts as at a switch (``Trajectory.stats["guard_trips"]`` counts it).  At
stationarity a bond's net transfer stays at its equilibrium fluctuation, far below the
threshold; the guard is the one part of the rule that looks at the run's history.

Relation to the literature: Chatterjee & Voter, J. Chem. Phys. 132, 194101 (2010) (scaling
the rates of quasi-equilibrated fast processes, found by revisits of a superbasin); Dybeck,
Plaisance & Neurock, J. Chem. Theory Comput. 13, 1525 (2017) (the balance test
``|n_up - n_down| / (n_up + n_down) < delta`` over stages, fast channels scaled relative to
the slowest non-equilibrated one); Nunez, Robie & Vlachos, J. Chem. Phys. 147, 164103 (2017)
(rescaling from per-stage firing frequencies with a time-scale separation); Prats, Li &
Stamatakis, J. Chem. Theory Comput. 21, 12262 (2025) (channels scaled down and back up
within a time-scale window).  The collective bound is the Elmore delay of an RC ladder
(W. C. Elmore, J. Appl. Phys. 19, 55 (1948)), which for RC trees is the sum of all time
constants and so bounds the slowest (J. Rubinstein, P. Penfield & M. A. Horowitz, IEEE
Trans. Computer-Aided Design 2, 202 (1983)).  The kinetic Monte Carlo rules above estimate
time scales from noisy firing counts and adapt to the run's history, so they keep the
stationary law only approximately.  This chain's stationary law is known, so here a bond's
rates are computed from it, the factor is a function of the bond's invariants and of time
(the law is kept exactly while the guard does not trip), and the time-scale window is set by
the age of the run.

Bidisperse columns: one factor per bond, the least scaled species present setting it, each
species' ``Lambda`` taken from a column of that species alone at the bond's occupied volume;
the collective allowance is the largest of the species' (each species' ladder on the
reference column's occupied volume) over the species that can relax on the reference bond:
a species with no rate there (a big grain of 2 sites on a bond holding one occupied site)
has no ladder on it and does not keep it unscaled.  (Before, it did: the top bond of a
packing, which big grains visit, stayed unscaled for the whole run, and in the segregation
study's long run it took 91 % of the events from t = 1e9 to 1e10.)
Their chain is reversible only up to O(1/L), so there the stationary law is kept only to
that order; measure the error with the margin.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import asdict, dataclass

import numpy as np

from . import _validate
from ._kernels import bond_scaling as _kernel
from ._kernels import kmc as _kmc_kernel
from .rates import RateTables

__all__ = ["ACCELERATIONS", "BondScaling", "resolve_acceleration"]

ACCELERATIONS = (None, "bond-scaling")


@dataclass(frozen=True)
class BondScaling:
    """Settings of bond-symmetric rate scaling (``simulate_kmc(acceleration=...)``).

    Parameters
    ----------
    margin : float
        The accuracy knob, > 0: per e-fold of the run's age (time since the start or the
        last protocol switch) a scaled bond still relaxes ``margin`` times and passes
        ``margin`` reservoirs (see ``reservoir``), so it stays ``margin`` times faster than
        the slowest bonds that still move.  The error of the transient falls as the margin
        grows, in no fixed power of it (the measurements are in the guide's long-runs
        section); the events per decade of time grow like ``margin``.  Check convergence
        by running at half and at twice the margin, and read the run's own estimate
        (``stats["scaling_error"]``).
    reservoir : float
        >= 0: the fraction of a bond's grains (at most of a plane's capacity) whose worth
        of hops it must still make ``margin`` times per e-fold; 0 keeps only the bond's own
        relaxation, which lets a series of scaled bonds lag behind the slow planes.
    stage_ratio : float
        Growth factor of the age between two updates of the factors' time dependence,
        > 1.  Within a stage the factors use the age at its start, so they are up to this
        factor less aggressive than the rule; a smaller ratio costs a little bookkeeping.
    guard_imbalance : float
        In (0, 1]: a scaled bond whose net transfer over a stage exceeds this fraction of
        its hops (once it has ``guard_firings`` of them) is out of equilibrium and restarts
        the clock.  1 disables the guard.
    guard_firings : int
        Hops across a bond, >= 1, before its balance is judged.
    collective : bool
        True (the default): runs of scaled bonds in series are slowed only as far as their
        collective relaxation (an RC-ladder bound on the mean-field column) stays
        ``collective_margin`` times faster than the age; False: the per-bond rule alone,
        which lets a long run of scaled bonds lag behind the exact chain (kept for
        comparison only).
    collective_margin : float
        > 0: the Elmore delay of a run of scaled bonds (an upper bound of its slowest time
        constant, which it exceeds by about pi^2/2 for a uniform run) must stay this many
        times below the age.
    tolerance : float
        > 0: the largest estimated scaling error of the densities (occupied fraction of a
        plane, ``stats["scaling_error"]``, :mod:`kinetic.scaling_error`) a run accepts
        without a :class:`kinetic.ScalingErrorWarning`.  It does not change the run (nor its
        checkpoint), only what is reported.
    """

    margin: float = _validate.setting(
        100.0,
        "accuracy knob: larger is closer to the exact chain; events per decade ~ margin",
        gt=0.0,
    )
    reservoir: float = _validate.setting(
        0.1, "fraction of a bond's grains it must still exchange", ge=0.0
    )
    stage_ratio: float = _validate.setting(1.25, "growth of the age between factor updates", gt=1.0)
    guard_imbalance: float = _validate.setting(
        0.5, "net-flow fraction that restarts the clock", gt=0.0, le=1.0
    )
    guard_firings: int = _validate.setting(
        200, "hops across a bond before its balance is judged", ge=1
    )
    collective: bool = _validate.setting(
        True, "slow runs of scaled bonds only as far as their collective relaxation allows"
    )
    collective_margin: float = _validate.setting(
        10.0, "a run of scaled bonds' Elmore delay stays this many times below the age", gt=0.0
    )
    tolerance: float = _validate.setting(
        0.005, "estimated scaling error (fraction of a plane) above which the run warns", gt=0.0
    )

    def __post_init__(self):
        _validate.check_settings(self, "BondScaling")  # the types and ranges of the fields

    def describe(self) -> dict:
        """The settings, for run metadata."""
        return {"method": "bond-scaling", **asdict(self)}


def resolve_acceleration(acceleration) -> BondScaling | None:
    """``None`` (the exact chain), ``"bond-scaling"`` (default settings) or a
    :class:`BondScaling`; anything else is a ``ValueError``."""
    if acceleration is None or isinstance(acceleration, BondScaling):
        return acceleration
    if acceleration == "bond-scaling":
        return BondScaling()
    raise ValueError(
        f"acceleration must be None, 'bond-scaling' or a kinetic.BondScaling, got {acceleration!r}"
    )


#: reference-column samples per decade of time (the mean-field profile is interpolated
#: linearly in time between them)
REFERENCE_PER_DECADE = 10


def reference_column(model, density0, protocol, t_end: float):
    """The mean-field column the collective criterion is evaluated on: ``(times, u)`` with
    ``u`` (T, K) the master equation's occupied volume fractions from ``density0`` under
    ``protocol`` (a deterministic function of time), or None if the integration failed."""
    from .master import solve_master  # deferred: master imports the whole solver stack

    t_end = max(float(t_end), 1e-3)
    decades = max(1, math.ceil(math.log10(t_end / 1e-3)))
    grid = np.geomspace(1e-3, t_end, decades * REFERENCE_PER_DECADE + 1)
    switches = np.asarray(protocol.switch_times, dtype=float)
    grid = np.unique(np.concatenate([[0.0], grid, switches[switches < t_end]]))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a too-short column or a clipped density: still a guide
        run = solve_master(model, density0, grid, protocol=protocol)
    if not run.success or not np.all(np.isfinite(run.density)):
        return None
    return grid, model.volume_fraction(run.density)


class ScalingPlan:
    """What every replica of one run shares: the bonds' relaxation rates per gravity ratio,
    and the reference column of the collective criterion.

    ``rates(x)`` is ``lambda_i(U)``, shape (n_species, 2L+1), for the protocol segment with
    gravity ratios ``x`` (computed once per distinct x and kept); ``allowances`` the
    stage's allowance of every bond (:func:`kinetic._kernels.bond_scaling.stretch_allowances`
    on the reference column).  ``reference`` is ``(times, u)`` from :func:`reference_column`,
    or None: then nothing is scaled when ``settings.collective`` (the exact chain).
    """

    def __init__(self, settings: BondScaling, tables: RateTables, capacity: int, reference=None):
        self.settings = settings
        self.tables = tables
        self.capacity = capacity
        self.reference = reference
        self._rates: dict[tuple, tuple] = {}

    def _tables(self, p_up: np.ndarray, p_down: np.ndarray) -> tuple:
        key = (tuple(np.asarray(p_up).tolist()), tuple(np.asarray(p_down).tolist()))
        if key not in self._rates:
            n_species = self.tables.act.shape[0]
            out = np.zeros((3, n_species, 2 * self.capacity + 1))
            for i in range(n_species):
                _kernel.bond_tables(
                    self.tables.act[i], self.tables.mob[i], int(self.tables.sizes[i]),
                    float(p_up[i]), float(p_down[i]), self.settings.reservoir, out[0, i],
                    out[1, i], out[2, i],
                )  # fmt: skip
            self._rates[key] = (out[0], out[1], out[2])
        return self._rates[key]

    def rates(self, p_up: np.ndarray, p_down: np.ndarray) -> np.ndarray:
        return self._tables(p_up, p_down)[0]

    def allowances(self, p_up, p_down, t: float, age: float, n_planes: int) -> np.ndarray:
        """Every bond's allowance (>= 1, inf: not scaled) for a stage starting at time ``t``
        at age ``age``: the largest over species of
        :func:`~kinetic._kernels.bond_scaling.stretch_allowances` on the reference column
        at time t, over the species with a positive rate on the reference bond (inf where
        none has).  All ones without the collective criterion."""
        if not self.settings.collective:
            return np.ones(n_planes - 1)
        out = np.full(n_planes - 1, np.inf)
        if self.reference is None:
            return out
        times, u = self.reference
        column = np.array([np.interp(t, times, u[:, k]) for k in range(n_planes)])
        bonds = np.clip(
            np.rint(self.capacity * (column[:-1] + column[1:])), 0, 2 * self.capacity
        ).astype(np.int64)
        rate, fire, cap = self._tables(p_up, p_down)
        out[:] = 0.0
        tmp = np.empty(n_planes - 1)
        # a species that cannot relax on the reference bond (rate 0: none of it fits in its
        # occupied sites, e.g. a big grain on a bond holding one site) has no ladder there,
        # and its inf (not scaled) must not outvote the species that do; a bond no species
        # relaxes on keeps inf (one species: its own ladder's allowances, as before)
        seen = np.zeros(n_planes - 1, dtype=bool)
        for i in range(rate.shape[0]):
            _kernel.stretch_allowances(
                rate[i, bonds], fire[i, bonds], cap[i, bonds], age, self.settings.margin,
                self.settings.collective_margin, tmp,
            )  # fmt: skip
            relaxes = rate[i, bonds] > 0.0
            np.maximum(out, np.where(relaxes, tmp, 0.0), out=out)
            seen |= relaxes
        out[~seen] = np.inf
        # a bond the reference column leaves empty (under half a grain) holds a stray grain at
        # most: nothing in series to charge, the per-bond rule alone
        out[bonds == 0] = 1.0
        return out


class ScalingClock:
    """One replica's bond-scaling state: the factors, the stage, the guard's counters.

    Everything the continuation depends on is here, so a replica pickled between kernel
    calls resumes bit for bit.  ``kernel_state`` is the :class:`~kinetic._kernels.kmc.Scaling`
    the kernels take.
    """

    def __init__(self, plan: ScalingPlan, n_planes: int):
        settings = plan.settings
        self.plan = plan
        n_species = plan.tables.act.shape[0]
        self.bond = np.ones(n_planes - 1)
        self.sigma = np.ones((n_species, 2 * plan.capacity + 1))
        self.fires = np.zeros((2, n_planes - 1), dtype=np.int64)
        self.allow = np.full(n_planes - 1, np.inf)
        self.p_up = self.p_down = None
        self.guard = np.array([settings.guard_imbalance, float(settings.guard_firings)])
        self.rates = np.zeros_like(self.sigma)
        self.first_age = math.inf
        self.origin = 0.0
        self.stage = -1
        self.stage_end = math.inf
        self.segment = -1
        self.stages = 0
        self.trips = 0

    @property
    def idle(self) -> bool:
        """True when the stage scales no bond in any state (every factor is exactly 1)."""
        return self.stage < 0 or bool(np.all(np.isinf(self.allow))) or self.sigma.min() >= 1.0

    @property
    def kernel_state(self) -> _kmc_kernel.Scaling:
        return _kmc_kernel.Scaling(self.bond, self.sigma, self.fires, self.guard, self.allow)

    def start_segment(self, segment: int, t_start: float, p_up, p_down) -> None:
        """A new protocol segment (or the start of the run): new rates, the clock restarts."""
        self.segment = segment
        self.p_up, self.p_down = p_up, p_down
        self.rates = self.plan.rates(p_up, p_down)
        fastest = float(self.rates.max())
        self.first_age = self.plan.settings.margin / fastest if fastest > 0 else math.inf
        self.restart(t_start)

    def restart(self, t: float) -> None:
        """Every factor back to 1 and the age counted from t (a switch, or a guard trip)."""
        self.origin = t
        self.stage = -1
        self.stage_end = t + self.first_age
        self.sigma[:] = 1.0
        self.bond[:] = 1.0
        self.allow[:] = np.inf
        self.fires[:] = 0

    def next_stage(self, counts, occ) -> None:
        """Advance to the stage that starts at ``stage_end``: factors for its age."""
        settings = self.plan.settings
        self.stage += 1
        self.stages += 1
        ratio = settings.stage_ratio
        age = self.first_age * ratio**self.stage
        self.stage_end = self.origin + self.first_age * ratio ** (self.stage + 1)
        with np.errstate(divide="ignore", over="ignore"):
            self.sigma[:] = np.minimum(1.0, settings.margin / (age * self.rates))
        self.sigma[self.rates <= 0.0] = 1.0
        self.allow[:] = self.plan.allowances(
            self.p_up, self.p_down, self.origin + age, age, self.bond.size + 1
        )
        _kmc_kernel.set_bond_factors(self.bond, counts, occ, self.sigma, self.allow)
        self.fires[:] = 0
