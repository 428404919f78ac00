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


class Function:
    """Abstract vectorised function of a density in [0, 1]."""

    def __call__(self, u: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def derivative(self, u: np.ndarray) -> np.ndarray:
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
        return np.where(hole > 0.0, out, 0.0)

    def describe(self) -> dict:
        return {"kind": "frustrated", "d0": self.d0, "alpha": self.alpha, "power": self.power}


@dataclass(frozen=True, eq=False)
class UserFunction(Function):
    """A user-supplied vectorised function, with an optional exact derivative and logarithm.

    Without ``derivative_fn`` the derivative is a centred finite difference whose step is
    relative to the distance from the nearer end of [0, 1] (see :meth:`derivative`); supply the
    exact derivative for the best Jacobian.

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
        """``fn'(u)``: ``derivative_fn`` if given, else a centred difference.

        The step is ``eps^(1/3) * max(min(|u|, |1 - u|), floor)``, at least 16 ulps of ``u``:
        relative to the distance from the nearer end of [0, 1], taken at the unclipped ``u``
        (a state that strayed below 0 gets the slope of the clipped function it sees there).
        A fixed step is wrong by orders of magnitude where ``fn`` is steep near an end: for
        ``fn = u**a``, a < 1, a step 1e-7 gives ``(u + 1e-7)**(a - 1)`` on a plane holding
        ``u << 1e-7``, and the stiff solvers' Newton iterations then diverge.  ``floor``: the
        smallest distance resolved (the master-equation solver passes its ``atol``).
        """
        if self.derivative_fn is not None:
            u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
            return np.asarray(self.derivative_fn(u), dtype=float) * np.ones_like(u)
        u = np.asarray(u, dtype=float)
        h = _FD_STEP * np.maximum(np.minimum(np.abs(u), np.abs(1.0 - u)), floor)
        h = np.maximum(h, 16.0 * np.finfo(float).eps * np.abs(u))  # a few ulps of u, near 1
        hi, lo = u + h, u - h
        return (self(hi) - self(lo)) / (hi - lo)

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
