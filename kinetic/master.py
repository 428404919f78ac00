"""Deterministic solver of the mean-field master equation (paper Eqs. (1), (9), (16)).

The state is packed plane-major, ``y[k * S + i] = rho^i_k``, so the Jacobian is block
tridiagonal with S x S blocks (bandwidth 2S - 1).  Both the right-hand side and the Jacobian
are evaluated in the flux form of :mod:`kinetic.model`: the column sums of the Jacobian vanish
identically, so implicit linear multistep methods conserve every species' mass to round-off.
"""

from __future__ import annotations

import time as _time
import warnings

import numpy as np
import scipy.sparse as sp
from scipy.integrate import BDF, LSODA, Radau

from . import _packing, _validate
from ._column import ColumnTooShortWarning, check_column
from ._kernels import master_rodas
from .activity_mobility import FrustratedMobility, Function, Identity, UserFunction
from .model import Model
from .protocol import Protocol
from .solver_stats import MasterStats
from .trajectory import Trajectory

__all__ = ["ColumnTooShortWarning", "NegativeDensityWarning", "solve_master"]

_METHODS = ("auto", "rodas4", "BDF", "Radau", "LSODA")


class NegativeDensityWarning(UserWarning):
    """The integrator let a density go below 0 by much more than ``atol``; it was clipped to 0
    in the returned trajectory (``stats["clipped"]`` holds the largest excursion)."""


#: excursions below 0 larger than this many ``atol`` (and than 1e-10) are reported
NEGATIVE_DENSITY_TOLERANCE = 1e3


class _MasterSystem:
    """Right-hand side and sparse Jacobian of the master equation at fixed gravity."""

    def __init__(self, model: Model, x: np.ndarray, atol: float = 1e-12):
        self.model = model
        self.atol = atol  # smallest density step of a finite-difference derivative
        self.n_species = model.n_species
        self.n_planes = model.n_planes
        xs = np.broadcast_to(np.asarray(x, dtype=float), (self.n_species,))
        self.x = xs.copy()
        self.p_up = xs / (1.0 + xs)
        self.p_down = 1.0 / (1.0 + xs)
        self._pattern()

    def unpack(self, y: np.ndarray) -> np.ndarray:
        return _packing.unpack(y, self.n_species)

    @staticmethod
    def pack(density: np.ndarray) -> np.ndarray:
        return _packing.pack(density)

    def rhs(self, t: float, y: np.ndarray) -> np.ndarray:
        return self.pack(self.model.rate_of_change(self.unpack(y), self.x))

    def _pattern(self) -> None:
        # Block (m, n) for |m - n| <= 1; within a block, entry (i, j) is d(rho^i_m)'/d(rho^j_n).
        s, k = self.n_species, self.n_planes
        ii, jj = np.meshgrid(np.arange(s), np.arange(s), indexing="ij")
        rows, cols = [], []
        for offset in (-1, 0, 1):
            m = np.arange(max(0, -offset), min(k, k - offset))
            rows.append(_packing.index(ii[None], m[:, None, None], s).ravel())
            cols.append(_packing.index(jj[None], (m + offset)[:, None, None], s).ravel())
        rows, cols = np.concatenate(rows), np.concatenate(cols)
        shape = (s * k, s * k)
        # Fix the CSC layout once; each Jacobian then only permutes a data vector.
        probe = sp.csc_matrix((np.arange(1, rows.size + 1, dtype=float), (rows, cols)), shape)
        self._order = probe.data.astype(np.int64) - 1
        self._indices, self._indptr, self._shape = probe.indices, probe.indptr, shape

    def jacobian(self, t: float, y: np.ndarray) -> sp.csc_matrix:
        return self.assemble(*self.bond_derivatives(self.unpack(y)))

    def bond_derivatives(self, rho: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(lower, upper)``, each (S, S, K-1): ``lower[i, j, k] = dJ^i_k / d rho^j_k`` and
        ``upper[i, j, k] = dJ^i_k / d rho^j_{k+1}`` of the net currents J across the bonds."""
        s = self.n_species
        sizes = self.model.sizes
        u = self.model.volume_fraction(rho)
        # lower[i, j, k] = dJ^i_k / d rho^j_k, upper[i, j, k] = dJ^i_k / d rho^j_{k+1}.
        lower = np.zeros((s, s, self.n_planes - 1))
        upper = np.zeros((s, s, self.n_planes - 1))
        for i, species in enumerate(self.model.species):
            act, dact = species.activity(rho[i]), self._slope(species.activity, rho[i])
            mob, dmob = species.mobility(u), self._slope(species.mobility, u)
            pu, pd = self.p_up[i], self.p_down[i]
            lower[i] -= pd * act[1:] * dmob[:-1] * sizes[:, None]
            upper[i] += pu * act[:-1] * dmob[1:] * sizes[:, None]
            lower[i, i] += pu * dact[:-1] * mob[1:]
            upper[i, i] -= pd * dact[1:] * mob[:-1]
        return lower, upper

    def assemble(self, lower: np.ndarray, upper: np.ndarray) -> sp.csc_matrix:
        """The sparse Jacobian from the bonds' current derivatives (:meth:`bond_derivatives`)."""
        data = self.jacobian_data(lower, upper)
        return sp.csc_matrix((data, self._indices, self._indptr), self._shape)

    def jacobian_data(self, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
        """The Jacobian's entries in the CSC order of :meth:`assemble` (rows ``csc_rows``,
        columns ``csc_columns``)."""
        s = self.n_species
        # rho_m' = J_{m-1} - J_m.
        below = np.moveaxis(lower, -1, 0)  # block (m, m-1) for m = 1..K-1
        diag = np.zeros((self.n_planes, s, s))
        diag[1:] += np.moveaxis(upper, -1, 0)
        diag[:-1] -= np.moveaxis(lower, -1, 0)
        above = -np.moveaxis(upper, -1, 0)  # block (m, m+1) for m = 0..K-2
        data = np.concatenate([below.ravel(), diag.ravel(), above.ravel()])
        return data[self._order]

    @property
    def csc_rows(self) -> np.ndarray:
        return self._indices

    @property
    def csc_columns(self) -> np.ndarray:
        return np.repeat(np.arange(self._shape[1]), np.diff(self._indptr))

    def _slope(self, fun: Function, u: np.ndarray) -> np.ndarray:
        """``fun'(u)`` for the Jacobian; user functions without an exact derivative are
        differenced down to distances ``atol`` from the ends of [0, 1]
        (:meth:`UserFunction.derivative`)."""
        if isinstance(fun, UserFunction):
            return fun.derivative(u, floor=self.atol)
        return fun.derivative(u)


def solve_master(
    model: Model,
    initial: np.ndarray,
    times: np.ndarray,
    *,
    protocol: Protocol | None = None,
    rtol: float = 1e-8,
    atol: float = 1e-12,
    method: str = "auto",
    top_tolerance: float = 1e-6,
) -> Trajectory:
    """Integrate the master equation from ``initial`` at t = 0 and observe it at ``times``.

    Parameters
    ----------
    model : Model
        The N-planes model (paper Eqs. (1), (9) or (16)).
    initial : array_like, shape (n_species, n_planes) or (n_planes,)
        Densities at t = 0 (a 1-D array for a one-species model).
    times : array_like
        Strictly increasing observation times >= 0 (log-spaced from 1e-3 to 1e14 is fine).
    protocol : Protocol, optional
        Piecewise-constant x(t); default the model's own x.  Each segment is integrated
        separately, so switches are exact.
    rtol, atol : float
        Tolerances of the stiff integrator; ``atol`` applies to densities (fractions of a plane).
        :func:`kinetic.linear_noise` solves for its mean field with the same defaults (tighter
        ones move its covariance and correction by less than 1e-8 of their size on the
        compaction study's start; its docstring gives the measurement).
    method : {"auto", "rodas4", "BDF", "Radau", "LSODA"}
        ``"rodas4"``: the compiled L-stable Rosenbrock integrator of
        :mod:`kinetic._kernels.master_rodas` (built-in functions only).  The scipy integrators
        accept any model; BDF and Radau use the sparse analytic Jacobian, LSODA its banded
        form.  ``"auto"`` (default) follows :func:`auto_method`, chosen by measurement (the
        timings are on the Performance page): rodas4 up to 1400 planes for one species and
        700 for two, then BDF (one species) or LSODA (two); for user functions BDF up to 100
        planes and Radau above, where BDF and LSODA also lose accuracy.  The chosen method is
        in ``stats["method"]``.  An activity of infinite slope at 0 (``f = r**a``, a < 1)
        makes the equation non-Lipschitz where a plane empties: BDF handles the test suite's
        case of it (a = 0.5, planes filling from empty) in under 2e4 evaluations; Radau and
        LSODA can grind there, their nearly empty top plane chattering across 0 below
        ``atol`` (LSODA: 2.7e5 evaluations and 260 s on that case on a 2-core AMD EPYC host,
        in under 2e4 on an earlier one).
    top_tolerance : float
        A :class:`ColumnTooShortWarning` is issued if the top plane's occupied volume fraction
        exceeds this at the last observation time, or at any observation time when the exact
        stationary state (same masses) of a gravity ratio x > 0 that the run holds exceeds it
        too.  A transient through the top plane in a tall enough column (the start of a
        uniform profile) is not reported.  ``top_tolerance >= 1`` disables the check.

    Returns
    -------
    Trajectory
        ``density`` of shape (n_times, n_species, n_planes); ``stats`` holds ``steps`` (the
        integrator's accepted steps, for every method), ``rejected`` (rejected steps: counted
        by rodas4, None for the scipy methods, which do not expose them), function and
        Jacobian evaluations, the ``method`` used, wall time, the largest relative mass error
        and ``clipped``, the largest round-off excursion below 0 removed from ``density``.
        If the integrator fails, ``status`` gives its message, ``status_code`` is
        ``Trajectory.STATUS_FAILED`` and the rows after the last time reached are NaN.

    Warns
    -----
    NegativeDensityWarning
        When ``clipped`` exceeds ``1000 atol`` (and 1e-10): the integration lost accuracy.
    ColumnTooShortWarning
        See ``top_tolerance``; the message gives the top plane's volume fraction, the
        threshold and their ratio.
    """
    if not isinstance(model, Model):
        raise ValueError("model must be a kinetic.Model")
    rho0 = model.as_density(initial)
    obs = _validate.times("times", times)
    rtol = _validate.real("rtol", rtol, low=0.0, low_open=True, high=1.0)
    atol = _validate.real("atol", atol, low=0.0, low_open=True)
    if method not in _METHODS:
        raise ValueError(f"method must be one of {_METHODS}, got {method!r}")
    protocol = Protocol.resolve(protocol, model.x, model.n_species)

    if method == "auto":
        method = auto_method(model)
    elif method == "rodas4" and not _builtin_functions(model):
        raise ValueError("method 'rodas4' needs built-in mobilities; use 'BDF' for user f, g")

    start = _time.perf_counter()
    out = np.full((obs.size, model.n_species, model.n_planes), np.nan)
    y = _MasterSystem.pack(rho0)
    # rejected steps are counted by the RODAS4 kernel only (scipy does not expose them)
    rejected = 0 if method == "rodas4" else None
    status, counts = "success", {"nfev": 0, "njev": 0, "steps": 0, "rejected": rejected}
    code = Trajectory.STATUS_SUCCESS
    filled = 0
    if obs[0] == 0.0:
        out[0] = rho0
        filled = 1
    step = _RodasStepper(model, rtol, atol) if method == "rodas4" else None
    for t_start, t_stop, x in protocol.segments(obs[-1]):
        if t_stop <= t_start:
            continue
        inside = obs[filled:]
        inside = inside[inside <= t_stop]
        if step is not None:
            y, ok, message = step(y, t_start, t_stop, x, inside, out[filled:], counts)
        else:
            y, ok, message = _scipy_segment(
                model, y, t_start, t_stop, x, inside, out[filled:], counts, method, rtol, atol
            )
        if not ok:
            status, code = message, Trajectory.STATUS_FAILED
            break
        filled += inside.size

    mass0 = rho0.sum(axis=-1)
    done = out[:filled]
    mass_error = (
        float(np.max(np.abs(done.sum(axis=-1) - mass0) / np.maximum(mass0, 1e-300)))
        if filled
        else 0.0
    )
    clipped = _clip_in_place(out, model)
    if clipped > max(NEGATIVE_DENSITY_TOLERANCE * atol, 1e-10):
        warnings.warn(
            f"a density reached {-clipped:.3g} (atol = {atol:g}) and was clipped to 0: the "
            f"integration lost accuracy there; tighten rtol/atol or try another method",
            NegativeDensityWarning,
            stacklevel=2,
        )
    check_column(model, protocol, rho0, obs[:filled], done, top_tolerance)
    metadata = {
        "solver": "master",
        "model": model.describe(),
        "protocol": protocol.describe(),
        "rtol": rtol,
        "atol": atol,
        "method": method,
    }
    stats = MasterStats(
        **counts,
        wall_time=_time.perf_counter() - start,
        mass_error=mass_error,
        clipped=clipped,
        method=method,
    )
    return Trajectory(
        obs, out, model.species_names, status, metadata, stats=stats, status_code=code,
        model=model,
    )  # fmt: skip


#: "auto": the largest column (planes) for which RODAS4 is chosen, by number of species
AUTO_RODAS4_PLANES = {1: 1400, 2: 700}
#: "auto" with user functions: BDF up to this many planes, Radau above
AUTO_USER_BDF_PLANES = 100


def auto_method(model: Model) -> str:
    """The integrator ``solve_master(method="auto")`` uses for ``model`` (by measurement).

    Built-in functions (identity activity, frustrated mobility): ``"rodas4"`` for columns of
    at most ``AUTO_RODAS4_PLANES[n_species]`` planes, above that ``"BDF"`` for one species and
    ``"LSODA"`` for more.  User functions: ``"BDF"`` up to ``AUTO_USER_BDF_PLANES`` planes,
    ``"Radau"`` above.  See :func:`solve_master` for the measurements behind these numbers.
    """
    if _builtin_functions(model):
        limit = AUTO_RODAS4_PLANES.get(model.n_species, AUTO_RODAS4_PLANES[2])
        if model.n_planes <= limit:
            return "rodas4"
        return "BDF" if model.n_species == 1 else "LSODA"
    return "BDF" if model.n_planes <= AUTO_USER_BDF_PLANES else "Radau"


def _builtin_functions(model: Model) -> bool:
    return all(
        isinstance(sp_.activity, Identity) and isinstance(sp_.mobility, FrustratedMobility)
        for sp_ in model.species
    )


class _RodasStepper:
    """Runs the compiled RODAS4 kernel over one protocol segment at a time."""

    def __init__(self, model: Model, rtol: float, atol: float):
        mobs = [s.mobility for s in model.species]
        self.sizes = model.sizes.astype(float)
        self.log_d0 = np.log([m.d0 for m in mobs])
        self.alpha = np.array([m.alpha for m in mobs], dtype=float)
        self.power = np.array([m.power for m in mobs], dtype=float)
        self.rtol, self.atol = rtol, atol
        self.n_planes, self.n_species = model.n_planes, model.n_species
        self.h = 1e-6
        self.max_steps = 10_000_000

    def __call__(self, y, t_start, t_stop, x, inside, out, counts):
        xs = np.broadcast_to(np.asarray(x, dtype=float), (self.n_species,))
        state = np.ascontiguousarray(_packing.by_plane(y, self.n_species))
        buffer = np.empty((inside.size, self.n_planes, self.n_species))
        counters = np.zeros(3, dtype=np.int64)
        self.h = min(self.h, max(t_stop - t_start, 1e-300))
        # Autonomous on a segment: integrate in time since the segment start, so steps far
        # below the resolution of t itself (tiny steps after a switch at t ~ 1e11) stay exact.
        code, n_done, self.h = master_rodas.integrate(
            state,
            0.0,
            float(t_stop - t_start),
            inside - t_start,
            buffer,
            0,
            self.sizes,
            xs / (1.0 + xs),
            1.0 / (1.0 + xs),
            self.log_d0,
            self.alpha,
            self.power,
            self.rtol,
            self.atol,
            self.h,
            self.max_steps,
            counters,
        )
        out[:n_done] = _packing.vectors_species_major(buffer[:n_done], self.n_species)
        counts["steps"] += int(counters[0])
        counts["rejected"] += int(counters[1])
        counts["nfev"] += int(counters[2])
        counts["njev"] += int(counters[0] + counters[1])
        if code != master_rodas.OK:
            reason = {1: "too many steps", 2: "step size underflow", 3: "non-finite state"}[code]
            return state.ravel(), False, f"failed in [{t_start:.6g}, {t_stop:.6g}]: {reason}"
        return state.ravel(), True, ""


_SCIPY_SOLVERS = {"BDF": BDF, "Radau": Radau, "LSODA": LSODA}


def _scipy_segment(model, y, t_start, t_stop, x, inside, out, counts, method, rtol, atol):
    """One protocol segment with a scipy integrator and the sparse analytic Jacobian.

    The solver object is stepped by hand (what ``solve_ivp`` does inside) so that its steps
    can be counted: each successful ``step()`` is one accepted step of BDF, Radau or LSODA
    (LSODA is called with ``itask = 5``, one internal step).  scipy does not expose rejected
    steps, so ``counts["rejected"]`` stays None for these methods.  Observations inside a step
    come from the solver's dense output, exactly as with ``solve_ivp(t_eval=...)``.
    """
    system = _MasterSystem(model, x, atol)
    band = 2 * model.n_species - 1
    if method == "LSODA":
        kwargs = {"lband": band, "uband": band, "jac": _banded(system.jacobian, band)}
    else:
        kwargs = {"jac": system.jacobian}
    # in time since the segment start, as for RODAS4
    local = inside - t_start
    solver = _SCIPY_SOLVERS[method](
        system.rhs, 0.0, y, t_stop - t_start, rtol=rtol, atol=atol, **kwargs
    )
    filled = 0
    while solver.status == "running":
        message = solver.step()
        if solver.status == "failed":
            break
        counts["steps"] += 1
        last = int(np.searchsorted(local, solver.t, side="right"))
        if last > filled:
            at = local[filled:last]
            values = solver.dense_output()(at).T if at[0] < solver.t else None
            for j, t_obs in enumerate(at):
                state = solver.y if t_obs == solver.t else values[j]
                out[filled + j] = system.unpack(state)
            filled = last
    counts["nfev"] += solver.nfev
    counts["njev"] += solver.njev
    if solver.status == "failed":
        return y, False, f"failed at t = {t_start + solver.t:.6g}: {message}"
    return solver.y.copy(), True, ""


def _banded(jac, band: int):
    """LSODA wants the Jacobian packed as ``ab[band + i - j, j] = J[i, j]``."""

    def packed(t, y):
        mat = jac(t, y).tocoo()
        ab = np.zeros((2 * band + 1, mat.shape[1]))
        ab[band + mat.row - mat.col, mat.col] = mat.data
        return ab

    return packed


def _clip_in_place(density: np.ndarray, model: Model) -> float:
    """Remove round-off excursions below 0; return the largest one removed."""
    with np.errstate(invalid="ignore"):
        low = float(np.nanmax(-density, initial=0.0))
    np.clip(density, 0.0, None, out=density)
    return max(low, 0.0)
