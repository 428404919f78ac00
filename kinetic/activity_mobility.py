"""The one-variable functions a model is built from: activities f and mobilities g.

In the general N-planes model (paper Eq. (16)) a grain of species i leaves plane k at a rate
proportional to an *activity* ``f_i(rho^i_k)`` and lands on plane k' with probability given by a
*mobility* ``g_i(u_k')`` of the target's occupied volume fraction ``u``.  The built-in models use

* the identity activity ``f(rho) = rho`` (every grain carries its own clock), and
* the frustrated mobility ``g(u) = d0 (1-u)^p exp(-a/(1-u))`` (paper Eq. (2) times the
  exclusion factor ``(1-u)^p``; ``p = 1`` monodisperse, ``p = a = alpha`` for the big grains
  of paper Eq. (9)).

User functions are wrapped in :class:`UserFunction`.  Every function is vectorised, is evaluated
on the physical range [0, 1] (arguments are clipped to it, which keeps the stiff solver's trial
states harmless) and knows its derivative, needed by the analytic Jacobian of the master equation.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ._identity import content_digest

__all__ = ["FrustratedMobility", "Function", "Identity", "UserFunction"]

_FD_STEP = np.finfo(float).eps ** (1.0 / 3.0)  # relative step of a centred difference

#: steps of the ladder, powers of 2 (exact offsets): 1/16, 1/64, ... down to 2^-60
_LADDER = 2.0 ** -np.arange(4, 61, 2)
#: the ladder's foot: ``max(d / 2^12, floor / 2^18)`` at a distance d from the nearer end; a
#: function whose scale is d is resolved by steps of ``d / 2^12`` (the five-point stencils'
#: truncation, ``(h / d)^3`` to ``(h / d)^4``, is then below 1e-10), down to d = floor / 64
_DEPTH, _FLOOR_DEPTH = 2.0**-12, 2.0**-18
_OFFSETS_CENTRED = np.array([-2.0, -1.0, 0.0, 1.0, 2.0])
_OFFSETS_ONE_SIDED = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
#: five-point weights: error O(h^4), except O(h^3) for the one-sided second derivative
_WEIGHTS = {
    (1, "centred"): np.array([1.0, -8.0, 0.0, 8.0, -1.0]) / 12.0,
    (2, "centred"): np.array([-1.0, 16.0, -30.0, 16.0, -1.0]) / 12.0,
    (1, "one-sided"): np.array([-25.0, 48.0, -36.0, 16.0, -3.0]) / 12.0,
    (2, "one-sided"): np.array([35.0, -104.0, 114.0, -56.0, 11.0]) / 12.0,
}


def _differentiate(fn, u, order: int, floor: float) -> np.ndarray:
    """The ``order``-th derivative (1 or 2) of ``fn`` at ``u``, by a ladder of differences.

    ``fn`` is a vectorised function of [0, 1], clipped to it (a ``u`` outside gets 0, the
    slope of the clipped function it sees there).  On every step ``h = 2^-4, 2^-6, ...`` of
    the ladder a five-point stencil is taken whose nodes all lie in [0, 1]: centred where
    ``2 h`` fits on both sides, else one-sided into the interior, so no node is ever clipped
    and the steps, powers of 2, are exact.  The ladder runs down to ``max(distance / 2^12,
    floor / 2^18)`` (a function whose scale is the distance to an end, ``u**a``,
    ``(1 - u)**a``, is resolved there, down to a distance ``floor / 64``).  The result is
    the finer estimate of the pair of consecutive steps whose disagreement plus round-off
    bounds, relative to ``max(|estimate|, M)``, is smallest (the step where truncation and
    round-off balance, found per point; relative, because where ``fn`` is steep at an end
    the estimates grow as the step shrinks until it resolves the distance to the end).  A
    point leaves the ladder once its step is below 1/16 of its distance to the end and its
    error has grown 64-fold over its best (round-off has taken over).  The round-off bound
    of a stencil is
    ``eps sum|w| M / h^order`` with ``M`` the largest ``|fn|`` on the ladder's nodes so far,
    which reach 1/4 away from ``u``: a formula can lose digits to cancellation
    (``u**3 - 2*u**2 + u`` near 1), so its round-off is that of its terms, not its value.
    """
    raw = np.asarray(u, dtype=float)
    u = np.clip(raw, 0.0, 1.0)
    # outside [0, 1] fn (clipped) is constant: its slope there is 0, what a Newton step sees
    best = np.where((raw < 0.0) | (raw > 1.0), 0.0, np.nan).ravel()
    index = np.flatnonzero(np.isfinite(u.ravel()) & np.isnan(best))  # points on the ladder
    at = u.ravel()[index]
    distance = np.minimum(at, 1.0 - at)
    inward = np.where(at <= 0.5, 1.0, -1.0)  # a one-sided stencil points into [0, 1]
    lowest = np.maximum(distance * _DEPTH, floor * _FLOOR_DEPTH)
    previous = np.full(at.shape, np.nan)
    previous_rounding = np.full(at.shape, np.inf)
    best_error = np.full(at.shape, np.inf)
    magnitude = np.zeros(at.shape)  # largest |fn| met so far, from 1/4 of u on
    centred_w, one_sided_w = _WEIGHTS[order, "centred"], _WEIGHTS[order, "one-sided"]
    centred_sum, one_sided_sum = np.abs(centred_w).sum(), np.abs(one_sided_w).sum()
    eps = np.finfo(float).eps
    for h in _LADDER:
        if index.size == 0:
            break
        centred = 2.0 * h <= distance
        offsets = np.where(centred[:, None], _OFFSETS_CENTRED, inward[:, None] * _OFFSETS_ONE_SIDED)
        nodes = np.clip(at[:, None] + offsets * h, 0.0, 1.0)  # (a no-op but for round-off)
        values = np.asarray(fn(nodes.ravel()), dtype=float).reshape(nodes.shape)
        sign = np.where(centred, 1.0, inward) if order == 1 else 1.0  # (side h)^order
        with np.errstate(invalid="ignore", over="ignore"):  # an infinite fn: never chosen
            estimate = np.where(centred, values @ centred_w, values @ one_sided_w)
            estimate = estimate * sign / h**order
            np.maximum(magnitude, np.abs(values).max(axis=1), out=magnitude)
            rounding = eps * np.where(centred, centred_sum, one_sided_sum) * magnitude / h**order
            error = np.abs(estimate - previous) + rounding + previous_rounding
            # relative (to M where the estimate is ~0; fn = 0 all around: error 0, slope 0)
            error /= np.maximum(np.maximum(np.abs(estimate), magnitude), np.finfo(float).tiny)
        better = error < best_error
        best[index[better]] = estimate[better]
        best_error = np.where(better, error, best_error)
        previous, previous_rounding = estimate, rounding
        # done: at the ladder's foot, or past the distance to the end with the error grown
        # 64-fold over the best (round-off has taken over; it only grows from here)
        keep = (h * 4.0 >= lowest) & ~((h * 16.0 <= distance) & (error > 64.0 * best_error))
        if not np.all(keep):
            index, at, distance, inward, lowest = (
                a[keep] for a in (index, at, distance, inward, lowest)
            )
            previous, previous_rounding, best_error, magnitude = (
                a[keep] for a in (previous, previous_rounding, best_error, magnitude)
            )
    return best.reshape(u.shape)


class Function:
    """Abstract vectorised function of a density in [0, 1]."""

    def __call__(self, u: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def derivative(self, u: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def second_derivative(self, u: np.ndarray) -> np.ndarray:
        """``self''(u)`` (the 1/L correction of :func:`kinetic.linear_noise` needs it)."""
        raise NotImplementedError

    def log(self, u: np.ndarray) -> np.ndarray:
        """``log self(u)``; subclasses override it where a closed form avoids underflow."""
        with np.errstate(divide="ignore"):
            return np.log(self(u))

    def log_derivative(self, u: np.ndarray) -> np.ndarray:
        """``d log self / du = self'(u) / self(u)``; where that ratio is not finite (``self``
        underflows), a centred difference of :meth:`log`."""
        u = np.asarray(u, dtype=float)
        flat = np.atleast_1d(u)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            out = np.asarray(self.derivative(flat) / self(flat), dtype=float)
            bad = ~np.isfinite(out)
            if np.any(bad):
                at = flat[bad]
                h = _FD_STEP * np.maximum(np.minimum(at, 1.0 - at), 1e-12)
                lo, hi = np.clip(at - h, 0.0, 1.0), np.clip(at + h, 0.0, 1.0)
                out[bad] = (self.log(hi) - self.log(lo)) / np.maximum(hi - lo, 1e-300)
        return out.reshape(u.shape)

    def describe(self) -> dict:
        """Parameters for run metadata."""
        raise NotImplementedError


@dataclass(frozen=True)
class Identity(Function):
    """``f(rho) = rho``: the activity of grains that each carry a rate-1 clock.

    Not clipped: a round-off excursion below 0 then drives its own decay (a negative outflow),
    and the function stays smooth for the Newton iterations of the stiff solver.
    """

    def __call__(self, u):
        return np.asarray(u, dtype=float)

    def derivative(self, u):
        return np.ones_like(np.asarray(u, dtype=float))

    def second_derivative(self, u):
        return np.zeros_like(np.asarray(u, dtype=float))

    def log(self, u):
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.log(np.clip(np.asarray(u, dtype=float), 0.0, None))

    def describe(self) -> dict:
        return {"kind": "identity"}


@dataclass(frozen=True)
class FrustratedMobility(Function):
    """``g(u) = d0 (1-u)^power exp(-alpha/(1-u))``, zero at ``u = 1`` (paper Eq. (2)).

    Parameters
    ----------
    d0 : float
        Bare mobility ``D0 > 0``.
    alpha : float
        Frustration ``alpha >= 0``; ``alpha = 0`` with ``power = 1`` is simple exclusion.
    power : float
        Exponent of the exclusion factor ``(1-u)``; 1 for monodisperse grains and small grains,
        ``alpha`` for big grains (``D^b = (D^s)^alpha``, what makes an entropy exist).
    """

    d0: float
    alpha: float
    power: float

    def log(self, u):
        hole = 1.0 - np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            out = np.log(self.d0) + self.power * np.log(hole) - self.alpha / hole
        # u = 1: no room at all (also covers power = alpha = 0, where 0 * log 0 is nan).
        return np.where(hole > 0.0, out, -np.inf)

    def __call__(self, u):
        with np.errstate(under="ignore"):
            return np.exp(self.log(u))

    def derivative(self, u):
        hole = 1.0 - np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
        safe = np.where(hole > 0.0, hole, 1.0)
        slope = -self.power / safe - self.alpha / safe**2
        with np.errstate(under="ignore", invalid="ignore"):
            out = self(u) * slope
        return np.where(hole > 0.0, out, self._at_full(1))

    def second_derivative(self, u):
        """``g (s^2 + s')`` with ``s = (log g)' = -power/(1-u) - alpha/(1-u)^2``."""
        hole = 1.0 - np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
        safe = np.where(hole > 0.0, hole, 1.0)
        slope = -self.power / safe - self.alpha / safe**2
        curvature = -self.power / safe**2 - 2.0 * self.alpha / safe**3
        with np.errstate(under="ignore", invalid="ignore", over="ignore"):
            out = self(u) * (slope * slope + curvature)
        return np.where(hole > 0.0, out, self._at_full(2))

    def _at_full(self, order: int) -> float:
        """The ``order``-th derivative at u = 1: 0 where ``alpha > 0`` (every derivative of
        ``exp(-alpha/(1-u))`` vanishes there); for ``alpha = 0``, of ``d0 (1-u)^power``:
        ``-d0`` (power 1) and ``2 d0`` (power 2) at the order that leaves ``(1-u)^0``, 0 for a
        higher power (or power 1 at order 2), infinite for a lower one."""
        p = self.power
        if self.alpha > 0.0 or p == 0.0 or p > order or (order == 2 and p == 1.0):
            return 0.0
        if p == order:
            return self.d0 * (-1.0 if order == 1 else 2.0)
        return -np.inf if order == 1 else float(np.sign(p - 1.0)) * np.inf

    def describe(self) -> dict:
        return {"kind": "frustrated", "d0": self.d0, "alpha": self.alpha, "power": self.power}


@dataclass(frozen=True, eq=False)
class UserFunction(Function):
    """A user-supplied vectorised function, with an optional exact derivative and logarithm.

    Without ``derivative_fn`` the first and second derivatives are differences that stay inside
    [0, 1] -- one-sided at the ends, the step chosen point by point, down to the distance from
    the nearer end (see :meth:`derivative`): about 12 and 9 digits for a smooth ``fn``, the ends
    included.  Supply the exact derivative for the best Jacobian and 1/L correction.

    ``log`` (used by the entropy, the Lyapunov functional and the stationary profiles) is
    ``log_fn`` when given.  Otherwise it is ``np.log(fn(u))``, and where ``fn(u)`` is below
    1e-300 -- e.g. ``f = r**2`` at ``r < 1e-150``, routine in the tails of stationary profiles
    at small x -- ``fn`` is evaluated again in extended precision (``np.longdouble``, range
    ~1e-4951 on x86-64), so the logarithm keeps its value where float64 would underflow to 0.
    A function that cannot take longdouble arrays keeps the float64 value there.

    :meth:`identity` identifies the function by its content -- code, constants, defaults and
    the values it captured (closure and globals), not its name -- for checkpoints and run
    fingerprints (two lambdas are both called ``"<lambda>"``).
    """

    fn: Callable[[np.ndarray], np.ndarray]
    derivative_fn: Callable[[np.ndarray], np.ndarray] | None = None
    name: str = "user"
    log_fn: Callable[[np.ndarray], np.ndarray] | None = None

    def log(self, u):
        u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
        if self.log_fn is not None:
            return np.asarray(self.log_fn(u), dtype=float) * np.ones_like(u)
        value = self(u)
        with np.errstate(divide="ignore", invalid="ignore"):
            out = np.log(value)
        tiny = (value < 1e-300) & (value >= 0.0) & (u > 0.0)
        if np.any(tiny):
            try:
                with np.errstate(all="ignore"):
                    wide = np.asarray(self.fn(u[tiny].astype(np.longdouble)), dtype=np.longdouble)
                    wide = wide * np.ones(int(tiny.sum()), dtype=np.longdouble)
                    out[tiny] = np.log(wide).astype(float)
            except (TypeError, ValueError):  # fn does not take longdouble: keep float64 logs
                pass
        return out

    def __call__(self, u):
        u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
        return np.asarray(self.fn(u), dtype=float) * np.ones_like(u)

    def derivative(self, u, *, floor: float = 1e-12):
        """``fn'(u)``: ``derivative_fn`` if given, else differences of ``fn`` inside [0, 1].

        With ``derivative_fn``, ``u`` is clipped to [0, 1].  Without it the slope is the best
        of a ladder of five-point differences with exact power-of-2 steps
        (``_differentiate``): centred where the stencil fits in [0, 1], one-sided into the
        interior at the ends (no node is clipped), the step chosen per point where truncation
        and round-off balance, down to ``max(d / 2^12, floor / 2^18)`` at a distance d from
        the nearer end -- so a function whose scale is that distance (``u**a``,
        ``(1 - u)**a``) is resolved, and a smooth one keeps about 12 digits everywhere, the
        ends included.  ``floor``: distances below ``floor / 64`` are not resolved (an ``fn'``
        infinite at the end is finite there, of the order of its value at ``floor / 2^18``;
        the master-equation solver passes its ``atol``).  A state that strayed outside
        [0, 1] gets 0, the slope of the clipped function it sees there (the Jacobian of the
        right-hand side computed).
        """
        if self.derivative_fn is not None:
            u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
            return np.asarray(self.derivative_fn(u), dtype=float) * np.ones_like(u)
        return _differentiate(self, u, 1, floor)

    def second_derivative(self, u, *, floor: float = 1e-12):
        """``fn''(u)``: the ladder of :meth:`derivative` applied to ``derivative_fn`` if
        given, else its second-derivative stencils applied to ``fn`` (about 9 digits for a
        smooth ``fn``, 12 from an exact ``derivative_fn``)."""
        if self.derivative_fn is not None:
            return _differentiate(self.derivative, u, 1, floor)
        return _differentiate(self, u, 2, floor)

    def identity(self) -> dict[str, str | None]:
        """Content digests (SHA-256, hex) of ``fn``, ``derivative_fn`` and ``log_fn`` (None
        where not given): equal digests mean the same code run on the same captured values.

        Raises
        ------
        ValueError
            If a value a function captured can be hashed neither by value nor by pickling
            (e.g. a lock or an open file); the message names it.
        """
        parts = {"fn": self.fn, "derivative_fn": self.derivative_fn, "log_fn": self.log_fn}
        return {
            key: None if value is None else content_digest(value, f"{self.name} ({key})")
            for key, value in parts.items()
        }

    def describe(self) -> dict:
        """Name, the callable's name and the content digest of ``fn`` (None when it cannot
        be identified, see :meth:`identity`)."""
        try:
            digest = content_digest(self.fn, self.name)
        except ValueError:
            digest = None
        return {"kind": "user", "name": self.name, "fn": _callable_name(self.fn), "digest": digest}


def _callable_name(fn: Callable) -> str:
    """``fn.__name__``, or its type's name for a callable object (never a repr holding an
    address, which would differ from run to run)."""
    name = getattr(fn, "__name__", None)
    return name if isinstance(name, str) else type(fn).__qualname__
