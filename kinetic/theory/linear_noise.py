"""Linear noise and the 1/L correction of the mean: the system-size expansion of the chain.

The particle chain of :func:`kinetic.simulate_kmc` is a density-dependent population process
(Kurtz 1970; van Kampen, *Stochastic Processes in Physics and Chemistry*, ch. X): across bond
(k, k+1) species i hops up at rate ``L A^i_k(rho)`` and down at rate ``L B^i_k(rho)``, with
``A``, ``B`` the currents of the master equation (paper Eqs. (1), (9), (16); see
:mod:`kinetic.model`) evaluated at ``rho = n / L``.  This holds exactly for the rate-1 clock
(``act(n) = n = L rho``) and for any tabulated ``L f(n/L)``; the one difference -- the KMC
rejects a big grain's move that would overfill its target, where ``D^b`` is already below
``L^-alpha exp(-alpha L)`` -- is exponentially small in L and ignored.  Writing
``rho^L = phi + xi / sqrt(L) + eps / L + ...`` with ``phi`` the master-equation solution,
``a(rho)`` its right-hand side and ``J = da/drho``:

    dSigma/dt = J Sigma + Sigma J^T + Bn(phi),  Bn = sum_{i,k} (A^i_k + B^i_k) v v^T,
    deps/dt   = J eps + (1/2) sum_{m,n} (d^2 a / d rho_m d rho_n) Sigma_mn,

``v = e_{k+1,i} - e_{k,i}``, so that ``Cov(rho^L) = Sigma / L + O(L^-2)`` and
``E[rho^L] = phi + eps / L + O(L^-2)`` (van Kampen, ch. X.2-X.4; Grima, J. Chem. Phys. 133,
035101 (2010), the "effective mesoscopic rate equations").  A start from fixed integer counts
has ``Sigma(0) = 0`` and ``eps(0) = 0``.

Integrator.  The mean field comes from :func:`kinetic.solve_master`, on a grid of steps
(geometric in time, refined where the mean field moves fast: one solve of the whole
trajectory, then per round of refinement one solve across the halved steps only).  Each step
``[t0, t1]`` is exact for the Jacobian frozen at the midpoint ``J(phi((t0 + t1)/2))`` and for
``Bn`` and the second-order source linear in time (an exponential integrator, second order in
the step, stiff-proof: the quasi-stationary fast modes are exact at any step), at every column
size the same scheme, taken by one of two methods:

* (off by default, see ``_PRECISION``) in the eigenbasis ``J = V diag(lambda) V^-1``

      Sigma~_ab(t1) = e^{mu h} Sigma~_ab(t0) + h (phi1 - phi2)(mu h) Bn~_ab(t0)
                      + h phi2(mu h) Bn~_ab(t1),   mu = lambda_a + lambda_b,

  ``phi1(z) = (e^z - 1)/z``, ``phi2(z) = (e^z - 1 - z)/z^2``.  For one species J is
  tridiagonal with positive off-diagonal entries, hence similar by a diagonal scaling D to a
  symmetric tridiagonal matrix, whose eigenbasis costs one ``O(K^2)`` tridiagonal solve; the
  step is then a handful of ``K x K`` products.  But in a compacting column D spans e^20 to
  e^37 (a drifting loose block; jammed planes under a dilute top): J is far from normal and
  the round trip through its eigenbasis loses every digit, and the estimate of that loss
  (``_precise``) is not a bound, so this step is used only when ``_PRECISION`` is raised;
* the same exact step by scaling and squaring (robust for any J, no eigenvectors), the
  default: a Taylor series on ``h / 2^m`` with ``||h J|| / 2^m <= 2``, its terms products with
  the banded J summed on their bands (``O(order^2 n)``), then ``m ~ log2(h |J|)`` doublings of
  five products each (the exponential, the noise integral and its first moment in time), and
  the covariance carried over the step as ``E Sigma E^T``.  From ``_ENVELOPE_MIN`` = 120
  variables up the products run on the matrices' envelopes (per row, the columns holding
  entries above ``_ENVELOPE_TOL`` = 1e-20 of the matrix's largest; the rest, which moves the
  results by less than n 1e-20 of their size, dropped): in a compacting column these are a few
  entries per row in the slow bulk and a dense corner at the fast dilute top, so a step costs
  about ``w n^2`` multiply-adds for E of w columns per row (the carried covariance, one fused
  pass, :meth:`_Envelope.sandwich_symmetric`) instead of the ``n^3`` of dense products.

The two give the same answers to round-off (the test suite checks the scheme against matrix
exponentials of the vectorised system, to 1e-8 at every output time).  Classical fourth-order
Runge-Kutta substeps of the ODEs themselves (``h |J| <= 0.7``) remain as a check of the scheme,
used only when ``_RK4_ABOVE`` is set (the tests): they differ from it by its second-order
error, up to 2.7e-3 of the correction's size on the compaction study's start at K = 1000 to t =
1e4 (until this revision the default above 320 variables, where they cost less than the
propagator by an operation count; at K = 1000 they took 6323 of the 7411 steps and 96 % of a
70-minute profiled run).  Late in a long run two limits make "the same" coarser than 1e-8, both
measured on the compaction study's start (x = 0.1, to t = 1e12; the linear-noise benchmark's
``--floor`` and ``--conditioning``, Performance page).  Round-off: the doublings of a late step
(m ~ 35 at t = 1e12) grow the rounding of the slow modes like ``2^m eps``, and one more or one
fewer of them (``_TAYLOR_NORM`` 1 or 0.5 instead of 2) changes the covariance by up to 1.4e-6
and the correction by up to 5e-6 of their sizes (normwise per time) at t ~ 3e11-8e11 on the K =
40 column, by less than 1e-8 before t ~ 1.6e9.  The mean field: near jammed planes the mobility
``exp(-alpha / (1 - u))`` amplifies its relative error; tightening the master equation from the
default rtol 1e-8, atol 1e-12 to 1e-10, 1e-14 moves the answers by at most 8e-9 of their size
up to t = 8e6 (K = 40 and 200) and later by about as much as the round-off (1e-6 to 3e-6).

Planes whose volume fraction stays below 1e-12 (the scale of the mean-field solve's absolute
tolerance) are left out, step by step: each step works on the planes up to one empty plane
above the last holding 1e-12 at its start, midpoint or end (a compacting column ends on about
half its starting height), and the variances and corrections cut or added with a plane are
below that scale.  Costs: a step costs the base series (``O(order^2 n)`` on its bands), m
doublings of the envelopes (narrow rows in the slow bulk, a dense corner at the fast top) and
the carried covariance ``E Sigma E^T`` (``~w n^2`` for E of w columns per row: at most
``2 order width + 1``, 49 for one species at order 24, on a step without doublings, more
after them), with ~24 steps per decade, more where the mean field is
refined; the mean field itself is one ``O(K)``-per-step master-equation solve and its
refinements.  At the compaction study's start (x = 0.1, 0.5 on 60 % of the planes, to t =
1e12) the Performance page gives the wall time at K = 40, 200 and 1000 against an earlier
revision, with the largest difference of the answers.

The stationary covariance has a closed form (:func:`linear_noise_stationary`): where every bond
is balanced species by species, ``J = -(Bn/2) H`` with ``H`` the Hessian of the Lyapunov
functional (paper Eqs. (3), (17)), and the fixed species masses remove one
direction each: ``Sigma = H^-1 - H^-1 C (C^T H^-1 C)^-1 C^T H^-1`` (C: one column of ones per
species).
"""

from __future__ import annotations

import time as _time
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np
import pandas as pd
import scipy.linalg
import scipy.sparse as sp
import scipy.sparse.linalg

from .. import _packing, _validate
from .._kernels import linear_noise as _taylor
from ..activity_mobility import Function
from ..master import _MasterSystem, solve_master
from ..model import Model
from ..solver_stats import LinearNoiseStats, from_record
from ..whole_grains import initial_counts
from .mean_field import stationary_profile

__all__ = ["LinearNoise", "linear_noise", "linear_noise_stationary"]

_ACTIVE = 1e-12  # planes below this volume fraction at every step are left out


@dataclass(frozen=True, eq=False)
class LinearNoise:
    """The system-size expansion of the chain at plane capacity L, along a trajectory or at
    the stationary state.

    A stationary result (:func:`linear_noise_stationary`; ``times == [inf]``, ``stationary``
    True) has no time axis, like :class:`kinetic.StationaryLaw`: its arrays are those below
    without their first dimension (``mean_field`` of shape (n_species, n_planes)).

    Attributes
    ----------
    times : ndarray, shape (n_times,)
    mean_field : ndarray, shape (n_times, n_species, n_planes)
        The master-equation solution ``phi`` (the L -> infinity mean).
    correction : ndarray, shape (n_times, n_species, n_planes)
        ``eps / L``: ``mean_field + correction`` is the chain's mean to O(L^-2).
    covariance : ndarray, shape (n_times, n_species * n_planes, n_species * n_planes)
        ``Sigma / L``, the covariance of the densities to O(L^-2); species-major, so
        ``covariance.reshape(n_times, S, K, S, K)[t, i, k, j, l]`` is
        ``Cov(rho^i_k, rho^j_l)``.
    capacity : int
        The plane capacity L.
    species : tuple of str
    stats : LinearNoiseStats
        Steps of each kind, planes kept (``planes_kept``; the fewest and most planes a step
        worked on, ``planes_stepped``), wall time: a :class:`kinetic.LinearNoiseStats`
        (fields and units documented there; a plain mapping of its keys becomes one, any
        other mapping is kept as given).
    """

    times: np.ndarray
    mean_field: np.ndarray
    correction: np.ndarray
    covariance: np.ndarray
    capacity: int
    species: tuple[str, ...]
    stats: LinearNoiseStats | dict = field(default_factory=dict)

    def __post_init__(self):
        object.__setattr__(self, "stats", from_record("linear_noise", self.stats))
        # a stationary result read back from its one-row Dataset (:meth:`from_xarray`)
        if self.stationary and np.ndim(self.mean_field) == 3:
            for name in ("mean_field", "correction", "covariance"):
                object.__setattr__(self, name, np.asarray(getattr(self, name))[0])

    @property
    def stationary(self) -> bool:
        """True for the stationary state of :func:`linear_noise_stationary` (no time axis)."""
        times = np.asarray(self.times)
        return times.shape == (1,) and bool(np.isposinf(times[0]))

    @property
    def mean(self) -> np.ndarray:
        """``mean_field + correction``, shape (n_times, n_species, n_planes)."""
        return self.mean_field + self.correction

    @property
    def var(self) -> np.ndarray:
        """Variances of the densities, shape (n_times, n_species, n_planes)."""
        shape = np.shape(self.mean_field)
        return np.diagonal(self.covariance, axis1=-2, axis2=-1).reshape(shape).copy()

    @property
    def std(self) -> np.ndarray:
        """Standard deviations of the densities, shape (n_times, n_species, n_planes)."""
        return np.sqrt(np.clip(self.var, 0.0, None))

    def _series(self) -> SimpleNamespace:
        """The fields with a time axis (one row for a stationary result)."""
        lift = (lambda a: np.asarray(a)[None]) if self.stationary else np.asarray
        return SimpleNamespace(
            times=np.asarray(self.times),
            mean_field=lift(self.mean_field),
            correction=lift(self.correction),
            covariance=lift(self.covariance),
            capacity=self.capacity,
            species=self.species,
            stats=self.stats,
        )

    def to_xarray(self):
        """An :class:`xarray.Dataset`: ``mean_field``, ``correction`` (time, species, plane),
        ``covariance`` (time, species, plane, species_2, plane_2), a stationary result on the
        one time ``inf``; :func:`kinetic.save` writes it, :meth:`from_xarray` inverts it
        (:mod:`kinetic.labelled`)."""
        from .._labelled_codec import linear_noise_to_xarray

        return linear_noise_to_xarray(self._series())

    @classmethod
    def from_xarray(cls, dataset) -> LinearNoise:
        """The LinearNoise a Dataset of :meth:`to_xarray` holds, bit for bit."""
        from .._labelled_codec import check_kind, linear_noise_from_xarray

        check_kind(dataset, "LinearNoise")
        return linear_noise_from_xarray(dataset, cls)

    def to_frame(self) -> pd.DataFrame:
        """Tidy long frame: ``time, plane, species, mean_field, correction, mean, std``
        (``time`` is inf for a stationary result)."""
        series = self._series()
        n_times, _, k = series.mean_field.shape
        mean = series.mean_field + series.correction
        std = self.std.reshape(series.mean_field.shape)
        blocks = [
            pd.DataFrame(
                {
                    "time": np.repeat(series.times, k),
                    "plane": np.tile(np.arange(k), n_times),
                    "species": name,
                    "mean_field": series.mean_field[:, i].ravel(),
                    "correction": series.correction[:, i].ravel(),
                    "mean": mean[:, i].ravel(),
                    "std": std[:, i].ravel(),
                }
            )
            for i, name in enumerate(self.species)
        ]
        return pd.concat(blocks, ignore_index=True)

    @property
    def neighbour_cov(self) -> np.ndarray:
        """``Cov(rho^i_k, rho^i_{k+1})``, shape (n_times, n_species, n_planes - 1)."""
        *lead, s, k = np.shape(self.mean_field)
        cov = np.asarray(self.covariance).reshape(*lead, s, k, s, k)
        out = np.empty((*lead, s, k - 1))
        for i in range(s):
            out[..., i, :] = np.diagonal(cov[..., i, :, i, :], offset=1, axis1=-2, axis2=-1)
        return out


# ---------------------------------------------------------------------------- public API
def linear_noise(
    model: Model,
    initial=None,
    times=None,
    *,
    counts=None,
    capacity: int,
    steps_per_decade: int = 24,
    max_change: float = 0.01,
    rtol: float = 1e-8,
    atol: float = 1e-12,
) -> LinearNoise:
    """Mean, 1/L correction and covariance of the chain at capacity L along a trajectory.

    Parameters
    ----------
    model : Model
        Any model (monodisperse, general, bidisperse).
    initial : array_like
        Densities, shape (n_species, n_planes) or (n_planes,), turned into counts by
        :func:`kinetic.counts_from_density`, exactly as :func:`kinetic.simulate_kmc` does; or
        None with ``counts``.  The expansion starts from the counts divided by L (so it
        predicts the KMC started from the same state): ``Sigma(0) = 0``, ``eps(0) = 0``.
    times : array_like
        Strictly increasing observation times >= 0.
    counts : array_like, optional
        Instead of ``initial``: grain counts (whole numbers), as for
        :func:`kinetic.simulate_kmc`.
    capacity : int
        Sites per plane L >= 1 (the results are exact in 1/L to the stated order).
    steps_per_decade : int
        Integration steps per decade of time (a geometric grid from t = 1e-3), refined further
        where the mean field changes by more than ``max_change`` over a step.
    max_change : float
        Largest change of any density over one step.  The error of the covariance and the
        correction is close to second order in the step (the test suite measures the
        order): at the defaults, on the compaction study's start (x = 0.1, 0.5 on 60 % of the
        planes, K = 40 to t = 1e5), up to 8e-3 of the correction's size and 5e-3 of the
        covariance's at t ~ 1e3 (at K = 1000 to t = 1e4 2.7e-3), against RK4 substeps of the
        ODEs themselves; ``steps_per_decade=96`` brings it to 2e-3 for twice the steps,
        ``max_change`` buys less (Performance page, the linear-noise benchmark's
        ``--accuracy``).
    rtol, atol : float
        Tolerances of the master-equation solve for the mean field, by default those of
        :func:`kinetic.solve_master`: on the compaction study's start (x = 0.1, K = 40 and
        200, to t = 1e12) tightening them to 1e-10 and 1e-14 moves the covariance and the
        correction by at most 8e-9 of their size up to t = 8e6, and later by no more than the
        round-off of the late steps does (~1e-6, the same for rtol 1e-9 and 1e-11), far below
        the second-order error of the steps themselves.

    Returns
    -------
    LinearNoise

    Raises
    ------
    ValueError
        For invalid arguments, or an initial state that does not fit in capacity L.
    """
    if not isinstance(model, Model):
        raise ValueError("model must be a kinetic.Model")
    capacity = _validate.integer("capacity", capacity, minimum=1)
    obs = _validate.times("times", times)
    steps_per_decade = _validate.integer("steps_per_decade", steps_per_decade, minimum=1)
    max_change = _validate.real("max_change", max_change, low=0.0, low_open=True, high=1.0)
    start = _time.perf_counter()
    counts = initial_counts(model, initial, capacity, counts)
    rho0 = counts / float(capacity)
    system = _Expansion(model)

    grid, phi, phi_mid = _refined_mean_field(
        model, rho0, _time_grid(obs, steps_per_decade), max_change, rtol, atol
    )
    active = _active_planes(model, phi)
    system.restrict(active)
    plan = _step_planes(model, phi, phi_mid, active)
    systems = {active: system}

    def restricted(planes: int) -> _Expansion:
        if planes not in systems:
            systems[planes] = _Expansion(model, planes)
        return systems[planes]

    n = system.size
    out_sigma = np.zeros((obs.size, n, n))
    out_eps = np.zeros((obs.size, n))
    where = {t: j for j, t in enumerate(obs)}
    used = {"eigen": 0, "propagator": 0, "rk4": 0, "rk4_substeps": 0}
    sub = restricted(int(plan[0]) if plan.size else active)
    sigma = np.zeros((sub.size, sub.size))
    state = _State(sigma, np.zeros(sub.size), sub.noise(sub.pack(phi[0])), None)
    state.source = sub.source(sub.pack(phi[0]), sigma)
    for step in range(grid.size - 1):
        t0, t1 = grid[step], grid[step + 1]
        if plan[step] != sub.planes:
            sub = restricted(int(plan[step]))
            _resize(sub, state, phi[step])
        kind = _advance(sub, state, phi[step], phi_mid[step], phi[step + 1], t1 - t0, rtol, atol)
        used[kind if kind in used else "rk4"] += 1
        if kind.startswith("rk4"):
            used["rk4_substeps"] += int(kind[3:])
        j = where.get(t1)
        if j is not None:
            m = sub.size
            out_sigma[j, :m, :m] = state.sigma
            out_eps[j, :m] = state.eps
    rows = np.searchsorted(grid, obs)
    mean_field = phi[rows]
    correction, covariance = system.expand(out_eps, out_sigma, capacity)
    stats = LinearNoiseStats(
        steps=int(grid.size - 1),
        eigen_steps=used["eigen"],
        propagator_steps=used["propagator"],
        rk4_steps=used["rk4"],
        rk4_substeps=used["rk4_substeps"],
        planes_kept=int(active),
        planes_stepped=[int(plan.min()), int(plan.max())] if plan.size else [active, active],
        wall_time=_time.perf_counter() - start,
    )
    return LinearNoise(
        obs, mean_field, correction, covariance, capacity, model.species_names, stats
    )


def linear_noise_stationary(model: Model, mass, *, capacity: int) -> LinearNoise:
    """The stationary state of the expansion in closed form (``times = [inf]``, no time axis:
    ``mean_field``, ``correction``, ``mean``, ``var`` of shape (n_species, n_planes), as
    :class:`kinetic.StationaryLaw`).

    ``mean_field`` is :func:`kinetic.stationary_profile` at ``mass``; the covariance is
    ``(H^-1 - H^-1 C (C^T H^-1 C)^-1 C^T H^-1) / L`` with ``H`` the Hessian of the Lyapunov
    functional, block diagonal (``H_k = d mu_k / d rho_k``, ``mu^i = log f_i - log g_i(u)``),
    and C the species-mass constraints; the correction solves ``J eps = -(1/2) a'' : Sigma`` at
    zero added mass.  At fixed grain count ``N = L mass`` the exact law of the one-species chain
    (:func:`kinetic.stationary_law`) has ``L (mean - mean_field) -> eps`` and
    ``L^2 Var -> L Sigma``.

    Parameters
    ----------
    model : Model
        Any model with x > 0.
    mass : float or (float, float)
        As for :func:`kinetic.stationary_profile` (grains per plane capacity).
    capacity : int
        Plane capacity L (only scales the results).
    """
    if not isinstance(model, Model):
        raise ValueError("model must be a kinetic.Model")
    capacity = _validate.integer("capacity", capacity, minimum=1)
    phi = stationary_profile(model, mass)
    system = _Expansion(model)
    system.restrict(_active_planes(model, phi[None]))
    y = system.pack(phi)
    sigma = system.stationary_covariance(y)
    c = system.source(y, sigma)
    jac = system.jacobian(y)
    cons = system.constraints
    border = sp.bmat([[jac, sp.csc_matrix(cons)], [sp.csc_matrix(cons.T), None]], format="csc")
    rhs = np.concatenate([-c, np.zeros(cons.shape[1])])
    eps = scipy.sparse.linalg.spsolve(border, rhs)[: system.size]
    correction, covariance = system.expand(eps[None], sigma[None], capacity)
    return LinearNoise(
        np.array([np.inf]),
        phi,
        correction[0],
        covariance[0],
        capacity,
        model.species_names,
        LinearNoiseStats(planes_kept=int(system.planes)),
    )


# ---------------------------------------------------------------------------- stepping
# Largest (estimated worst-case) relative error accepted from the eigenbasis round trip.  Off
# (0): the estimate is not a bound - at 1e-4 it accepted late steps of the compaction study's
# start (K = 80, x = 0.1, t > 1e10) whose corrections came out wrong by several times their
# size (benchmarks/bench_linear_noise.py against the propagator of the same revision).
_PRECISION = 0.0
# Above this many variables the steps are RK4 substeps of the ODEs themselves instead of the
# frozen-Jacobian step.  None (never) by default: every size takes the same scheme; the tests
# set it to 0 to check that scheme against the ODEs.
_RK4_ABOVE: int | None = None


@dataclass
class _State:
    sigma: np.ndarray
    eps: np.ndarray
    noise: np.ndarray  # Bn at the current time
    source: np.ndarray | None  # (1/2) a'' : Sigma at the current time


def _advance(system, state, rho0, rho_mid, rho1, h, rtol, atol) -> str:
    """Advance ``state`` over one step of length h; return the method used.

    ``"eigen"``: the exact frozen-J exponential in the eigenbasis of the symmetrised
    tridiagonal J (one species), when the round trip through that basis keeps the relative
    precision ``_PRECISION`` on every variance (off by default: it does not when a long uniform
    block drifts, the symmetrising scaling then spanning many orders of magnitude while the
    variances do not).  ``"propagator"``: the same exact step by scaling and squaring, robust,
    at every size (on envelopes from ``_ENVELOPE_MIN`` variables up).  ``"rk4<m>"``, only above
    ``_RK4_ABOVE`` variables (never by default): m classical Runge-Kutta substeps of the coupled
    (Sigma, eps) equations with ``h |J| <= 0.7``, each ``O(n^2)`` with the banded J, which
    integrate the ODEs themselves rather than the frozen-J scheme (the two differ by the
    scheme's second-order error).
    """
    y1 = system.pack(rho1)
    ym = system.pack(rho_mid)
    b_next = system.noise(y1)
    band = system.banded(ym)
    if _RK4_ABOVE is not None and system.size > _RK4_ABOVE:
        substeps = _rk4_count(system, band, rho0, h)
        sigma, eps, c_next, m = _rk4_substeps(system, state, rho0, h, substeps, rtol, atol)
        kind = f"rk4{m}"
        state.sigma, state.eps = sigma, system.project_vector(eps)
        state.noise, state.source = b_next, c_next
        return kind
    eigen_off = system.n_species != 1 or _PRECISION <= 0.0
    sym = None if eigen_off else _symmetriser(system.jacobian(ym))
    if sym is not None and _precise(sym[2], state.sigma, state.noise, b_next, h):
        lam, vec, inv = _eigen(*sym)
        sigma = system.project_matrix(
            _lyapunov_step(state.sigma, state.noise, b_next, lam, vec, inv, h)
        )
        c_next = system.source(y1, sigma)
        eps = _linear_step(state.eps, state.source, c_next, lam, vec, inv, h)
        kind = "eigen"
    else:
        decay, noise, phi_times = _propagators(
            band, h, state.noise, b_next, noise_reach=system.n_species
        )
        if isinstance(decay, _Envelope):
            carried = decay.sandwich_symmetric(state.sigma)
            noise.add_to(carried)
        else:
            carried = decay @ state.sigma @ decay.T + noise
        sigma = system.project_matrix(carried)
        c_next = system.source(y1, sigma)
        p0, p1 = phi_times(np.column_stack([c_next, (c_next - state.source) / h]))
        eps = decay @ state.eps + p0[:, 0] - p1[:, 1]
        kind = "propagator"
    state.sigma = sigma
    state.eps = system.project_vector(eps)
    state.noise = b_next
    state.source = c_next
    return kind


def _precise(log_d, sigma, b0, b1, h) -> bool:
    """Does the round trip ``Sigma -> D Sigma D -> eigenbasis -> back`` keep every variance to
    relative precision ``_PRECISION``?  Its error on ``Sigma_aa`` is about
    ``eps_mach max_b(d_b^2 s_b) / d_a^2`` with ``s`` the scale of the variances over the step
    (variances below 1e-3 of the largest need only that absolute precision)."""
    scale = np.maximum(np.diagonal(sigma), h * np.maximum(np.diagonal(b0), np.diagonal(b1)))
    top = float(np.max(scale))
    if top <= 0.0:
        return True
    weight = 2.0 * log_d
    big = float(np.max(weight + np.log(np.maximum(scale, 1e-300))))
    floor = np.log(np.maximum(scale, 1e-3 * top))
    worst = float(np.max(big - weight - floor))
    return np.finfo(float).eps * np.exp(min(worst, 700.0)) <= _PRECISION


def _rk4_count(system, band_mid, rho0, h) -> int:
    """Substeps for RK4 over h: ``dt |L| <= 1.4`` with ``|L| <= 2 |J|`` the Lyapunov
    operator's bound (RK4's amplification is then <= 0.3 on the fastest modes)."""
    norm = max(band_mid.column_norm(), system.banded(system.pack(rho0)).column_norm())
    return max(1, int(np.ceil(h * 2.0 * norm / 1.4)))


def _rk4_substeps(system, state, rho0, h, m, rtol, atol):
    """Classical RK4 on ``(Sigma, eps)`` over [0, h] in m substeps, with the mean field
    re-solved on them; J is banded, so each stage costs ``O(width n^2)``
    (:func:`kinetic._kernels.linear_noise.rk4_sigma` for Sigma)."""
    dt = h / m
    sub = np.arange(2 * m + 1) * (0.5 * dt)
    traj = solve_master(system.model, rho0, sub, rtol=rtol, atol=atol, top_tolerance=1.0)
    if not traj.success:
        raise RuntimeError(f"the master equation failed: {traj.status}")
    ys = [system.pack(traj.density[j]) for j in range(sub.size)]
    bands = [system.banded(y) for y in ys]
    width = bands[0].width
    bands = np.stack([band.band for band in bands])
    bonds = [system._bond_vectors(y) for y in ys]
    lo, hi = bonds[0][0], bonds[0][1]
    rates = np.stack([bond[2] for bond in bonds])
    n = system.size
    x2, x3, x4, out = (np.empty((n, n)) for _ in range(4))
    work = np.empty((n, 1))

    def d_eps(j, sigma, eps):
        _taylor._band_product(bands[j], width, np.ascontiguousarray(eps[:, None]), work)
        return work[:, 0] + system.source(ys[j], sigma)

    sigma, eps = np.ascontiguousarray(state.sigma), state.eps
    for i in range(m):
        a, b, c = 2 * i, 2 * i + 1, 2 * i + 2
        stages = [a, b, c]
        _taylor.rk4_sigma(sigma, bands[stages], width, lo, hi, rates[stages], dt, x2, x3, x4, out)
        k1e = d_eps(a, sigma, eps)
        k2e = d_eps(b, x2, eps + 0.5 * dt * k1e)
        k3e = d_eps(b, x3, eps + 0.5 * dt * k2e)
        k4e = d_eps(c, x4, eps + dt * k3e)
        eps = eps + (dt / 6.0) * (k1e + 2.0 * (k2e + k3e) + k4e)
        sigma = system.project_matrix(out)
    return sigma, eps, system.source(ys[-1], sigma), m


def _gershgorin(jac: sp.spmatrix) -> float:
    """``max_j sum_i |J_ij|``, a bound on the spectral radius of J."""
    return _Banded.from_sparse(jac).column_norm()


# ---------------------------------------------------------------------------- the expansion
class _Expansion:
    """Drift, Jacobian, noise and second-order source of the chain, plane-major packing
    ``y[k S + i] = rho^i_k`` (that of :mod:`kinetic.master`), on the lowest ``planes``."""

    def __init__(self, model: Model, planes: int | None = None):
        self.model = model
        self.n_species = model.n_species
        self.sizes = model.sizes.astype(float)
        xs = model.x
        self.p_up = xs / (1.0 + xs)
        self.p_down = 1.0 / (1.0 + xs)
        self.restrict(model.n_planes if planes is None else planes)

    def restrict(self, planes: int) -> None:
        self.planes = int(planes)
        self.size = self.planes * self.n_species
        self.sub = Model(self.planes, self.model.species, self.model.kind, self.model.parameters)
        self.master = _MasterSystem(self.sub, self.model.x)
        rows = self.master.csc_rows
        offsets = self.master.csc_columns - rows
        self._width = int(np.max(np.abs(offsets))) if rows.size else 0
        self._band_at = (self._width + offsets, rows)
        self._local_at = None
        cons = np.zeros((self.size, self.n_species))
        for i in range(self.n_species):
            cons[_packing.index(i, np.arange(self.planes), self.n_species), i] = 1.0
        self.constraints = cons

    def pack(self, density: np.ndarray) -> np.ndarray:
        return _packing.pack(density, self.planes)

    def unpack(self, y: np.ndarray) -> np.ndarray:
        return _packing.unpack(y, self.n_species)

    def jacobian(self, y: np.ndarray) -> sp.csc_matrix:
        return self.master.jacobian(0.0, y)

    def banded(self, y: np.ndarray) -> _Banded:
        """The Jacobian at y as its diagonals (the entries of :meth:`jacobian`, no sparse
        matrix built)."""
        data = self.master.jacobian_data(*self.master.bond_derivatives(self.unpack(y)))
        band = np.zeros((2 * self._width + 1, self.size))
        band[self._band_at] = data
        return _Banded(band, self._width)

    def _local(self, y: np.ndarray):
        """``(rho, u, [((f, f', f''), (g, g', g'')) per species])`` at y, kept for the last y
        asked (the noise and the source of a step are evaluated at the same point)."""
        if self._local_at is not None and self._local_at[0] is y:
            return self._local_at[1]
        rho = self.unpack(y)
        u = self.sub.volume_fraction(rho)
        funs = [
            (_derivatives(species.activity, rho[i]), _derivatives(species.mobility, u))
            for i, species in enumerate(self.sub.species)
        ]
        self._local_at = (y, (rho, u, funs))
        return rho, u, funs

    # -- noise ------------------------------------------------------------------
    def _bond_vectors(self, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        _, _, funs = self._local(y)
        # the currents of Model.currents, (S, K-1)
        values = [(f, g) for (f, _, _), (g, _, _) in funs]
        up = np.stack([self.p_up[i] * f[:-1] * g[1:] for i, (f, g) in enumerate(values)])
        down = np.stack([self.p_down[i] * f[1:] * g[:-1] for i, (f, g) in enumerate(values)])
        rate = np.clip(up + down, 0.0, None)
        s = self.n_species
        lower = _packing.index(np.arange(s)[:, None], np.arange(self.planes - 1)[None, :], s)
        lower = lower.ravel()
        return lower, lower + s, rate.ravel()

    def noise(self, y: np.ndarray) -> np.ndarray:
        """``Bn = sum (A + B) v v^T`` as a dense matrix."""
        lo, hi, rate = self._bond_vectors(y)
        out = np.zeros((self.size, self.size))
        out[lo, lo] += rate  # each of lo, hi lists a variable once
        out[hi, hi] += rate
        out[lo, hi] -= rate
        out[hi, lo] -= rate
        return out

    # -- second-order source -----------------------------------------------------
    def source(self, y: np.ndarray, sigma: np.ndarray) -> np.ndarray:
        """``(1/2) sum_{m,n} d^2 a / d rho_m d rho_n Sigma_mn`` (plane-major)."""
        s, k = self.n_species, self.planes
        _, _, funs = self._local(y)
        sizes = self.sizes
        cov = _packing.matrix_by_plane(sigma, s)
        planes = np.arange(k)
        same = cov[planes, :, planes, :]  # (K, S, S): Sigma within plane k
        cross = cov[planes[:-1], :, planes[1:], :]  # (K-1, S, S): Sigma[(k, i), (k+1, j)]
        var_u = np.einsum("kij,i,j->k", same, sizes, sizes)
        rho_up_u = np.einsum("kij,j->ki", cross, sizes)  # Cov(rho^i_k, u_{k+1})
        rho_dn_u = np.einsum("kji,j->ki", cross, sizes)  # Cov(rho^i_{k+1}, u_k)
        half = np.zeros((s, k - 1))
        for i, ((f, df, ddf), (g, dg, ddg)) in enumerate(funs):
            var_i = same[:, i, i]
            up = (
                0.5 * ddf[:-1] * g[1:] * var_i[:-1]
                + df[:-1] * dg[1:] * rho_up_u[:, i]
                + 0.5 * f[:-1] * ddg[1:] * var_u[1:]
            )
            down = (
                0.5 * ddf[1:] * g[:-1] * var_i[1:]
                + df[1:] * dg[:-1] * rho_dn_u[:, i]
                + 0.5 * f[1:] * ddg[:-1] * var_u[:-1]
            )
            half[i] = self.p_up[i] * up - self.p_down[i] * down
        out = np.zeros((s, k))
        out[:, :-1] -= half
        out[:, 1:] += half
        return self.pack(out)

    # -- mass conservation ------------------------------------------------------
    def project_vector(self, v: np.ndarray) -> np.ndarray:
        """Remove round-off along the conserved masses (each species' sum is exactly 0)."""
        cons = self.constraints
        return v - cons @ (cons.T @ v) / self.planes

    def project_matrix(self, m: np.ndarray) -> np.ndarray:
        """``P m P`` symmetrised, P removing each species' total (from ``_ENVELOPE_MIN``
        variables up by one pass of :func:`kinetic._kernels.linear_noise.project`)."""
        if self.size >= _ENVELOPE_MIN:
            out = np.empty_like(m)
            species = np.arange(self.size) % self.n_species
            _taylor.project(np.ascontiguousarray(m), species, self.n_species, self.planes, out)
            return out
        cons = self.constraints
        left = m - cons @ (cons.T @ m) / self.planes
        out = left - (left @ cons) @ cons.T / self.planes
        return 0.5 * (out + out.T)

    # -- closed-form stationary covariance -------------------------------------
    def stationary_covariance(self, y: np.ndarray) -> np.ndarray:
        s, k = self.n_species, self.planes
        rho = self.unpack(y)
        u = self.sub.volume_fraction(rho)
        inv = np.zeros((k, s, s))
        # H_k = diag(f_i'/f_i) + a s^T with a_i = -g_i'/g_i(u_k); Sherman-Morrison with
        # diag(f_i/f_i') (finite also on empty planes).
        d = np.empty((k, s))
        a = np.empty((k, s))
        for i, species in enumerate(self.sub.species):
            f, df, _ = _derivatives(species.activity, rho[i])
            g, dg, _ = _derivatives(species.mobility, u)
            with np.errstate(divide="ignore", invalid="ignore"):
                d[:, i] = np.where(df > 0, f / df, 0.0)
                a[:, i] = np.where(g > 0, -dg / g, 0.0)
        da = d * a  # D a
        sd = d * self.sizes[None, :]  # s^T D
        denom = 1.0 + np.sum(self.sizes[None, :] * da, axis=1)
        for kk in range(k):
            inv[kk] = np.diag(d[kk]) - np.outer(da[kk], sd[kk]) / denom[kk]
        h_inv = scipy.linalg.block_diag(*inv)
        h_inv = 0.5 * (h_inv + h_inv.T)
        cons = self.constraints
        hc = h_inv @ cons
        gram = cons.T @ hc
        return h_inv - hc @ np.linalg.solve(gram, hc.T)

    # -- back to the public layout ------------------------------------------------
    def expand(self, eps: np.ndarray, sigma: np.ndarray, capacity: int):
        """Plane-major arrays on the kept planes -> species-major on every plane, over L."""
        n_times = eps.shape[0]
        s, k, full = self.n_species, self.planes, self.model.n_planes
        correction = np.zeros((n_times, s, full))
        correction[:, :, :k] = _packing.vectors_species_major(eps, s) / capacity
        cov = np.zeros((n_times, s, full, s, full))
        cov[:, :, :k, :, :k] = _packing.matrices_species_major(sigma, s) / capacity
        return correction, cov.reshape(n_times, s * full, s * full)


def _symmetriser(jac: sp.csc_matrix):
    """``(diagonal, off-diagonal, log d)`` of ``T = D J D^-1``, symmetric tridiagonal, for a
    tridiagonal J with positive off-diagonal entries (``d_{k+1}/d_k = sqrt(J[k, k+1] /
    J[k+1, k])``); None if J is not of that kind."""
    diag = jac.diagonal()
    upper = jac.diagonal(1)  # J[k, k+1]
    lower = jac.diagonal(-1)  # J[k+1, k]
    if diag.size < 2 or np.any(upper <= 0.0) or np.any(lower <= 0.0):
        return None
    log_d = np.concatenate([[0.0], np.cumsum(0.5 * (np.log(upper) - np.log(lower)))])
    log_d -= 0.5 * (log_d.max() + log_d.min())
    if np.max(np.abs(log_d)) > 300.0:
        return None
    return diag, np.sqrt(upper * lower), log_d


def _eigen(diag, off, log_d):
    """``(lambda, V, V^-1)`` of J from the eigenbasis Q of the symmetric T: V = D^-1 Q."""
    lam, q = scipy.linalg.eigh_tridiagonal(diag, off)
    d = np.exp(log_d)
    return lam, q / d[:, None], q.T * d[None, :]


_TAYLOR_ORDER = 24  # terms of the base series, on ||s J||_1 <= _TAYLOR_NORM (error < 2e-17)
_TAYLOR_NORM = 2.0
_TAYLOR_TAIL = 1e-16  # a shorter series where its first term left out is below this


def _taylor_order(theta: float) -> int:
    """Terms of the base series on ``||s J||_1 = theta``: the first p whose next term of the
    noise series, bounded by ``(2 theta)^(p+1) / (p+2)!`` (``||L|| <= 2 ||J||``), is below
    ``_TAYLOR_TAIL`` (it also bounds that of the exponential, ``theta^(p+1) / (p+1)!``), at
    most ``_TAYLOR_ORDER``: short steps need far fewer than the 24 terms of ``theta = 2``."""
    term = 2.0 * theta / 2.0  # (2 theta)^1 / 2!
    for p in range(_TAYLOR_ORDER):
        if term <= _TAYLOR_TAIL:
            return max(p, 1)
        term *= 2.0 * theta / (p + 3)
    return _TAYLOR_ORDER


def _propagators(
    jac: sp.spmatrix, h: float, b0: np.ndarray, b1: np.ndarray, envelope=None, noise_reach=None
):
    """Frozen-J propagators over a step h, by scaling and squaring (no eigenvectors needed).

    Returns ``E = e^{hJ}``, the noise integral ``int_0^h e^{Jt} B(h - t) e^{J^T t} dt`` for B
    linear from ``b0`` to ``b1``, and a function ``v -> (Phi0 v, Phi1 v)`` with ``Phi0 = int_0^h
    e^{Jt} dt``, ``Phi1 = int_0^h t e^{Jt} dt`` (for the correction: ``e(h) = E e0 + Phi0 c1 -
    Phi1 (c1 - c0) / h``). A Taylor series of order up to ``_TAYLOR_ORDER``
    (:func:`_taylor_order`) on ``s = h / 2^m`` with ``||s J||_1 <= _TAYLOR_NORM``, its terms
    built by products with the banded J (each on its band only), then m doublings ``E(2s) =
    E(s)^2``, ``I0(2s) = I0(s) + E I0(s) E^T`` for ``I0 = int_0^s e^{Jt} dB e^{J^T t} dt`` (``dB
    = b1 - b0``) and ``Q(2s) = Q(s) + E (Q(s) - (s/h) I0(s)) E^T`` for the noise integral Q
    itself (``int_0^s e^{Jt} (b1 - (t/h) dB) e^{J^T t} dt``): five products per doubling.
    ``Phi0 v`` and ``Phi1 v`` double by matrix-vector products through the stored ``E(s)``.
    Every term decays, so long stiff steps are as stable as the exponential itself.
    ``noise_reach``: the noise matrices' largest ``|row - column|`` if known (found otherwise).

    The products are dense (BLAS) unless ``envelope`` is True (by default from ``_ENVELOPE_MIN``
    variables up): then every matrix is kept on its envelope (per row, the columns holding
    entries above ``_ENVELOPE_TOL`` of its largest; the rest set to 0) and the products run on
    the envelopes (:class:`_Envelope`).  In a compacting column these are narrow rows in the slow
    bulk and a dense corner at the fast top, a few per cent of the matrix over most doublings,
    so a long step costs a small fraction of the dense one; E and the noise integral are then
    returned as :class:`_Envelope` (the noise integral symmetric to round-off, not exactly).
    """
    band = jac if isinstance(jac, _Banded) else _Banded.from_sparse(jac)
    n = band.n
    if envelope is None:
        envelope = n >= _ENVELOPE_MIN
    norm = band.column_norm() * h
    m = int(np.ceil(np.log2(norm / _TAYLOR_NORM))) if norm > _TAYLOR_NORM else 0
    s = h / 2.0**m
    order = _taylor_order(norm / 2.0**m)
    e, q, i0 = np.empty((n, n)), np.empty((n, n)), np.empty((n, n))
    b0, b1 = np.ascontiguousarray(b0), np.ascontiguousarray(b1)
    lo, hi = np.empty(n, np.int64), np.empty(n, np.int64)
    if noise_reach is None:
        noise_reach = _taylor.noise_reach(b1, b1 - b0)
    _taylor.taylor_base_band(
        band.band, band.width, s, 1.0 / h, b0, b1, noise_reach, order, e, q, i0, lo, hi
    )
    if envelope:
        e, q, i0 = (_Envelope(a, lo.copy(), hi.copy()).trim() for a in (e, q, i0))
    else:
        for a in (e, q, i0):
            _taylor.clear_outside(a, lo, hi)
    base_s = s
    stored = []
    if envelope:
        for _ in range(m):
            stored.append((e, s))
            # E X E^T as E (E X)^T for the symmetric X = Q - (s/h) I0 and I0
            x = q.plus(i0, -(s / h))
            q = q.plus(e.sandwich(x), 1.0, trim=True)
            i0 = i0.plus(e.sandwich(i0), 1.0, trim=True)
            e = (e @ e).trim()
            s *= 2.0
    else:
        for _ in range(m):
            stored.append((e, s))
            # one product E [E, Q - (s/h) I0, I0], one [E (Q - (s/h) I0); E I0] E^T
            left = e @ np.hstack([e, q - (s / h) * i0, i0])
            both = np.vstack([left[:, n : 2 * n], left[:, 2 * n :]]) @ e.T
            q = _flush(q + both[:n])
            i0 = _flush(i0 + both[n:])
            e = _flush(np.ascontiguousarray(left[:, :n]))
            s *= 2.0
    # on envelopes Q stays one (symmetrised with the rest of the step by project_matrix)
    noise = q if envelope else 0.5 * (q + q.T)

    def phi_times(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        v = np.ascontiguousarray(v, dtype=float)
        p0, p1 = np.empty_like(v), np.empty_like(v)
        _taylor.phi_base(band.band, band.width, base_s, v, order, p0, p1)
        if envelope:  # both products of a doubling in one pass over E(s)
            cols = v.shape[1]
            for e_j, s_j in stored:
                both = e_j @ np.hstack([p1 + s_j * p0, p0])
                p1 = p1 + both[:, :cols]
                p0 = p0 + both[:, cols:]
            return p0, p1
        for e_j, s_j in stored:
            p1 = p1 + e_j @ (p1 + s_j * p0)
            p0 = p0 + e_j @ p0
        return p0, p1

    return e, noise, phi_times


_ENVELOPE_MIN = 120  # from this many variables the propagators run on envelopes
_ENVELOPE_TOL = 1e-20  # entries below this fraction of a matrix's largest are dropped


class _Envelope:
    """A square matrix on its envelope (:mod:`kinetic._kernels.linear_noise`): the array
    ``a`` read only on the columns ``[lo[i], hi[i])`` of each row i (:meth:`toarray`: 0
    elsewhere)."""

    def __init__(self, a: np.ndarray, lo: np.ndarray, hi: np.ndarray):
        self.a, self.lo, self.hi = a, lo, hi

    @classmethod
    def full(cls, a: np.ndarray) -> _Envelope:
        n, m = a.shape
        return cls(np.ascontiguousarray(a), np.zeros(n, np.int64), np.full(n, m, np.int64))

    @classmethod
    def trimmed(cls, a: np.ndarray) -> _Envelope:
        return cls.full(a).trim()

    def trim(self) -> _Envelope:
        """Drop the entries below ``_ENVELOPE_TOL`` of the largest (in place)."""
        _taylor.trim(self.a, self.lo, self.hi, _ENVELOPE_TOL)
        return self

    def _empty(self, cols: int):
        n = self.a.shape[0]
        return np.empty((n, cols)), np.empty(n, np.int64), np.empty(n, np.int64)

    def __matmul__(self, other):
        """``self @ other`` for an envelope (an envelope) or an array (an array,
        :meth:`times_columns`)."""
        if not isinstance(other, _Envelope):
            return self.times_columns(other)
        out, lo, hi = self._empty(other.a.shape[1])
        _taylor.envelope_product(self.a, self.lo, self.hi, other.a, other.lo, other.hi, out, lo, hi)
        return _Envelope(out, lo, hi)

    def times_columns(self, v: np.ndarray) -> np.ndarray:
        """``self @ v`` for a vector or a few dense columns (one pass over the envelope)."""
        v = np.asarray(v, dtype=float)
        columns = np.ascontiguousarray(v.reshape(len(v), -1))
        out = np.empty_like(columns)
        _taylor.envelope_matvec(self.a, self.lo, self.hi, columns, out)
        return out[:, 0] if v.ndim == 1 else out

    @property
    def T(self) -> _Envelope:
        out, lo, hi = self._empty(self.a.shape[0])
        _taylor.envelope_transpose(self.a, self.lo, self.hi, out, lo, hi)
        return _Envelope(out, lo, hi)

    def plus(self, other: _Envelope, beta: float, trim: bool = False) -> _Envelope:
        """``self + beta other``."""
        out, lo, hi = self._empty(self.a.shape[1])
        _taylor.envelope_add(
            self.a, self.lo, self.hi, other.a, other.lo, other.hi, beta, out, lo, hi
        )
        result = _Envelope(out, lo, hi)
        return result.trim() if trim else result

    def sandwich(self, x) -> _Envelope:
        """``E x E^T`` for a symmetric x (an envelope or an array), as ``E (E x)^T``."""
        if not isinstance(x, _Envelope):
            x = _Envelope.full(x)
        return self @ (self @ x).trim().T

    def sandwich_symmetric(self, x: np.ndarray) -> np.ndarray:
        """``E x E^T`` for a dense symmetric x, as a dense, exactly symmetric array (one fused
        pass, :func:`kinetic._kernels.linear_noise.sandwich_symmetric`)."""
        x = np.ascontiguousarray(x, dtype=float)
        y, w, out = np.empty_like(x), np.empty_like(x), np.empty_like(x)
        _taylor.sandwich_symmetric(self.a, self.lo, self.hi, x, y, w, out)
        return out

    def add_to(self, out: np.ndarray) -> None:
        """``out += self`` for a dense out (in place, on the envelope only)."""
        _taylor.add_envelope(out, self.a, self.lo, self.hi)

    def toarray(self) -> np.ndarray:
        """The dense matrix (``a`` with 0 set outside the envelope, in place)."""
        _taylor.clear_outside(self.a, self.lo, self.hi)
        return self.a


class _Banded:
    """A banded matrix as its diagonals: ``band[width + o, i] = A[i, i + o]`` (0 outside the
    matrix), for the ``O(width n^2)`` products of :mod:`kinetic._kernels.linear_noise`."""

    def __init__(self, band: np.ndarray, width: int):
        self.band, self.width, self.n = band, int(width), band.shape[1]

    @classmethod
    def from_sparse(cls, mat: sp.spmatrix) -> _Banded:
        mat = sp.csc_matrix(mat)
        rows = mat.indices
        cols = np.repeat(np.arange(mat.shape[1]), np.diff(mat.indptr))
        offsets = cols - rows
        width = int(np.max(np.abs(offsets))) if rows.size else 0
        band = np.zeros((2 * width + 1, mat.shape[0]))
        np.add.at(band, (width + offsets, rows), mat.data)
        return cls(band, width)

    def column_norm(self) -> float:
        """``max_j sum_i |A_ij|``, a bound on the spectral radius (each column summed with
        its rows in increasing order)."""
        w, n = self.width, self.n
        sums = np.zeros(n)
        for o in range(w, -w - 1, -1):  # row j - o of column j: rows increasing
            row = np.abs(self.band[w + o])
            if o >= 0:
                sums[o:] += row[: n - o]
            else:
                sums[: n + o] += row[-o:]
        return float(np.max(sums)) if n else 0.0


def _flush(a: np.ndarray) -> np.ndarray:
    """Zero the entries below 1e-250 in magnitude (in place): subnormal numbers make matrix
    products orders of magnitude slower, and entries this small carry nothing here."""
    _taylor.flush(a)
    return a


def _phi12(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``phi1 = (e^z - 1)/z`` and ``phi2 = (e^z - 1 - z)/z^2``, series for small |z|."""
    z = np.asarray(z)
    small = np.abs(z) < 1e-3
    safe = np.where(small, 1.0, z)
    em1 = np.expm1(safe)
    phi1 = np.where(small, 1.0 + z / 2.0 + z * z / 6.0 + z**3 / 24.0, em1 / safe)
    phi2 = np.where(
        small, 0.5 + z / 6.0 + z * z / 24.0 + z**3 / 120.0, (em1 - safe) / (safe * safe)
    )
    return phi1, phi2


def _lyapunov_step(sigma, b0, b1, lam, vec, inv, h):
    """Exact step of ``S' = J S + S J^T + B(t)`` for frozen J and B linear in time."""
    mu = (lam[:, None] + lam[None, :]) * h
    phi1, phi2 = _phi12(mu)
    decay = np.exp(np.minimum(mu.real, 700.0)) if np.isrealobj(mu) else np.exp(mu)
    inv_t = inv.T
    s0 = inv @ sigma @ inv_t
    t0 = inv @ b0 @ inv_t
    t1 = inv @ b1 @ inv_t
    s1 = decay * s0 + h * (phi1 - phi2) * t0 + h * phi2 * t1
    out = vec @ s1 @ vec.T
    return out.real if np.iscomplexobj(out) else out


def _linear_step(eps, c0, c1, lam, vec, inv, h):
    """Exact step of ``e' = J e + c(t)`` for frozen J and c linear in time."""
    z = lam * h
    phi1, phi2 = _phi12(z)
    decay = np.exp(np.minimum(z.real, 700.0)) if np.isrealobj(z) else np.exp(z)
    e1 = decay * (inv @ eps) + h * (phi1 - phi2) * (inv @ c0) + h * phi2 * (inv @ c1)
    out = vec @ e1
    return out.real if np.iscomplexobj(out) else out


# ---------------------------------------------------------------------------- helpers
def _time_grid(obs: np.ndarray, steps_per_decade: int) -> np.ndarray:
    t_end = float(obs[-1])
    grid = [0.0, *obs.tolist()]
    if t_end > 0.0:
        first = min(1e-3, t_end)
        n = max(2, int(np.ceil(steps_per_decade * np.log10(t_end / first))) + 1)
        grid += np.geomspace(first, t_end, n).tolist()
    return np.unique(np.asarray(grid))


_REFINEMENTS = 8  # rounds of halving the steps over which the mean field moves too much


def _refined_mean_field(model, rho0, grid, max_change, rtol, atol):
    """The step grid, the mean field on it and at the steps' midpoints.

    Steps over which some density changes by more than ``max_change`` are halved, up to
    ``_REFINEMENTS`` rounds.  The master equation is solved once over the whole grid (landing
    on every grid point and midpoint), then once more from the first step to be halved, landing
    on every point the rounds of halving will ask for if each such step's change is spread
    evenly over it (``ceil(log2(change / max_change))`` halvings, plus one); a round that still
    asks for a point not yet solved solves again from its first such step.  A refined point is
    thus never solved twice, and the values agree with a re-solve of the whole trajectory to
    the solve's tolerance.
    """
    mids = 0.5 * (grid[1:] + grid[:-1])
    phi, phi_mid = _mean_field(model, rho0, grid, mids, rtol, atol)
    known: dict[float, np.ndarray] = {}

    def solve_from(i: int, wanted: list[float]) -> None:
        local = np.unique(np.asarray(wanted)) - grid[i]
        traj = solve_master(model, phi[i], local, rtol=rtol, atol=atol, top_tolerance=1.0)
        if not traj.success:
            raise RuntimeError(f"the master equation failed: {traj.status}")
        known.update(zip((local + grid[i]).tolist(), traj.density, strict=True))

    change = np.max(np.abs(np.diff(phi, axis=0)), axis=(1, 2))
    split = np.flatnonzero(change > max_change)
    if split.size:
        wanted = []
        for i in split:
            depth = int(np.ceil(np.log2(change[i] / max_change))) + 1
            wanted += _dyadic(grid[i], mids[i], depth) + _dyadic(mids[i], grid[i + 1], depth)
        solve_from(int(split[0]), wanted)
    for round_ in range(_REFINEMENTS - 1):
        if round_:
            change = np.max(np.abs(np.diff(phi, axis=0)), axis=(1, 2))
            split = np.flatnonzero(change > max_change)
        if split.size == 0:
            break
        left = 0.5 * (grid[split] + mids[split])  # the halves' midpoints
        right = 0.5 * (mids[split] + grid[split + 1])
        missing = [j for j in range(split.size) if left[j] not in known or right[j] not in known]
        if missing:
            first = int(split[missing[0]])
            solve_from(first, [t for j in missing for t in (left[j], right[j])])
        # step i becomes [grid[i], mids[i]] and [mids[i], grid[i + 1]]
        grid = np.insert(grid, split + 1, mids[split])
        phi = np.insert(phi, split + 1, phi_mid[split], axis=0)
        mids = np.insert(mids, split + 1, right)
        mids[split + np.arange(split.size)] = left
        phi_mid = np.insert(phi_mid, split + 1, [known[t] for t in right], axis=0)
        phi_mid[split + np.arange(split.size)] = [known[t] for t in left]
    return grid, phi, phi_mid


def _dyadic(a: float, b: float, depth: int) -> list[float]:
    """The midpoints of [a, b] halved recursively ``depth`` times, each computed as the
    refinement computes it (``0.5 * (left + right)``), so the values match bit for bit."""
    if depth <= 0:
        return []
    m = 0.5 * (a + b)
    return [m, *_dyadic(a, m, depth - 1), *_dyadic(m, b, depth - 1)]


def _mean_field(model, rho0, grid, mids, rtol, atol):
    every = np.union1d(grid, mids)
    if every.size == 1:
        return rho0[None], np.empty((0, *rho0.shape))
    traj = solve_master(model, rho0, every, rtol=rtol, atol=atol, top_tolerance=1.0)
    if not traj.success:
        raise RuntimeError(f"the master equation failed: {traj.status}")
    index = np.searchsorted(every, grid)
    index_mid = np.searchsorted(every, mids)
    return traj.density[index], traj.density[index_mid]


_SHRINK = 0.95  # a step drops planes once it needs at most this fraction of those in use


def _step_planes(model: Model, phi: np.ndarray, phi_mid: np.ndarray, most: int) -> np.ndarray:
    """Planes each step works on: those holding a volume fraction >= ``_ACTIVE`` at the step's
    start, midpoint or end, plus one empty plane above (as :func:`_active_planes`, but per
    step: a compacting column leaves most of its early height nearly empty).  The count grows
    as soon as a step needs more and shrinks only once it needs at most ``_SHRINK`` of it, so
    that a slowly moving top does not resize the problem at every step."""
    steps = phi.shape[0] - 1
    if steps < 1:
        return np.zeros(0, dtype=int)
    volume = np.maximum(model.volume_fraction(phi[:-1]), model.volume_fraction(phi[1:]))
    volume = np.maximum(volume, model.volume_fraction(phi_mid))  # (steps, K)
    busy = volume >= _ACTIVE
    last = np.where(busy.any(axis=1), volume.shape[1] - 1 - np.argmax(busy[:, ::-1], axis=1), 0)
    need = np.clip(last + 2, 2, most)
    plan = np.empty(steps, dtype=int)
    current = int(need[0])
    for step, wanted in enumerate(need):
        if wanted > current or wanted <= _SHRINK * current:
            current = int(wanted)
        plan[step] = current
    return plan


def _resize(system: _Expansion, state: _State, rho: np.ndarray) -> None:
    """Carry ``state`` over to ``system``'s planes at density ``rho``: the planes dropped hold
    volume fractions below ``_ACTIVE`` (so do their variances and corrections, which are cut);
    planes added start from 0 (their values were below that too)."""
    m = system.size
    keep = min(m, state.eps.size)
    sigma = np.zeros((m, m))
    sigma[:keep, :keep] = state.sigma[:keep, :keep]
    eps = np.zeros(m)
    eps[:keep] = state.eps[:keep]
    y = system.pack(rho)
    state.sigma = system.project_matrix(sigma)
    state.eps = system.project_vector(eps)
    state.noise = system.noise(y)
    state.source = system.source(y, state.sigma)


def _active_planes(model: Model, phi: np.ndarray) -> int:
    volume = model.volume_fraction(phi)  # (T, K)
    busy = np.flatnonzero(np.max(volume, axis=0) >= _ACTIVE)
    top = int(busy[-1]) + 2 if busy.size else 2  # one empty plane above the last busy one
    return min(model.n_planes, max(2, top))


def _derivatives(fun: Function, u: np.ndarray):
    """``(fun, fun', fun'')`` at u: closed forms for the built-in functions, the user's
    derivative or accurate differences inside [0, 1] otherwise
    (:meth:`kinetic.activity_mobility.Function.derivative`, ``second_derivative``)."""
    u = np.asarray(u, dtype=float)
    return fun(u), fun.derivative(u), fun.second_derivative(u)
