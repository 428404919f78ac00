"""Fits of compaction laws and of power laws (physics notes "Compaction").

* Knight et al., PRE 51, 3957 (1995): ``rho(t) = rho_inf - drho / (1 + B ln(1 + t/tau))``.
* Kohlrausch-Williams-Watts stretched exponential: ``rho_inf - drho exp(-(t/tau)^beta)``.
* The exact law of the bottom plane at x = 0 fed by a full plane above it (a single plane has
  no moves; Ben-Naim, Knight, Nowak, Physica D 123, 380 (1998), free volume):
  ``d rho/dt = D0 (1-rho) exp(-alpha/(1-rho))`` gives, with ``w = alpha/(1-rho)``,
  ``Ei(w(t)) = Ei(w0) + D0 t``, hence ``1 - rho ~ alpha/(ln t + ln ln t)`` at long times.

Every fit returns parameters with standard errors from the covariance of ``curve_fit``.
"""

from __future__ import annotations

import warnings

import numpy as np
import pandas as pd
from scipy.optimize import OptimizeWarning, curve_fit
from scipy.special import expi

__all__ = [
    "ei_law",
    "fit_compaction_laws",
    "inverse_ei",
    "knight_law",
    "kww_law",
    "loglog_slope",
]


def loglog_slope(x, y) -> tuple[float, float]:
    """Least-squares slope of log y against log x and its standard error (nan for 2 points)."""
    lx, ly = np.log(np.asarray(x, float)), np.log(np.asarray(y, float))
    if lx.size < 2:
        raise ValueError("loglog_slope needs at least two points")
    if lx.size == 2:
        return float((ly[1] - ly[0]) / (lx[1] - lx[0])), float("nan")
    coeffs, cov = np.polyfit(lx, ly, 1, cov=True)
    return float(coeffs[0]), float(np.sqrt(cov[0, 0]))


def knight_law(t, rho_inf, drho, b, tau):
    return rho_inf - drho / (1.0 + b * np.log1p(t / tau))


def kww_law(t, rho_inf, drho, tau, beta):
    return rho_inf - drho * np.exp(-((t / tau) ** beta))


def inverse_ei(y: np.ndarray) -> np.ndarray:
    """w > 0.3725 (where Ei is increasing and positive) with Ei(w) = y, by bisection in w."""
    y = np.asarray(y, dtype=float)
    lo = np.full(y.shape, 0.3725)
    hi = np.full(y.shape, 750.0)
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        below = expi(mid) < y
        lo = np.where(below, mid, lo)
        hi = np.where(below, hi, mid)
    return 0.5 * (lo + hi)


def ei_law(t, alpha, w0, rate):
    """``rho(t) = 1 - alpha / w(t)`` with ``Ei(w(t)) = Ei(w0) + rate t``."""
    return 1.0 - alpha / inverse_ei(expi(w0) + rate * np.asarray(t, dtype=float))


def _fit(law, t, rho, p0, bounds, names):
    """One curve_fit; ``at_bound`` flags parameters pinned to a bound (stderr meaningless)."""
    low, high = (np.asarray(b, dtype=float) for b in bounds)
    try:
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", OptimizeWarning)
            popt, pcov = curve_fit(law, t, rho, p0=p0, bounds=bounds, maxfev=20000)
        err = np.sqrt(np.clip(np.diag(pcov), 0.0, None))
        resid = float(np.sqrt(np.mean((law(t, *popt) - rho) ** 2)))
        ok = True
    except (RuntimeError, ValueError):
        popt = err = np.full(len(names), np.nan)
        resid, ok = float("nan"), False
    scale = np.maximum(np.abs(popt), 1e-300)
    pinned = (np.abs(popt - low) <= 1e-6 * scale) | (np.abs(popt - high) <= 1e-6 * scale)
    return [
        {"parameter": n, "value": float(v), "stderr": float(e), "rms_residual": resid,
         "converged": ok, "at_bound": bool(b)}
        for n, v, e, b in zip(names, popt, err, pinned, strict=True)
    ]  # fmt: skip


def fit_compaction_laws(t, rho, *, alpha: float | None = None) -> pd.DataFrame:
    """Fit the Knight, KWW and Ei (bottom plane under a full one) laws to a curve rho(t).

    Points with t <= 0 are dropped.  Returns a tidy frame with columns
    ``law, parameter, value, stderr, rms_residual, converged, at_bound, t_min, t_max``.
    """
    t = np.asarray(t, dtype=float)
    rho = np.asarray(rho, dtype=float)
    keep = (t > 0) & np.isfinite(rho)
    t, rho = t[keep], rho[keep]
    if t.size < 5:
        raise ValueError("fit_compaction_laws needs at least 5 points with t > 0")
    top = float(rho.max())
    drho = max(top - float(rho.min()), 1e-6)
    rows = []
    knight = _fit(
        knight_law, t, rho, p0=[min(top + 0.1 * drho, 0.999), drho, 0.5, float(np.median(t))],
        bounds=([0.0, 0.0, 0.0, 1e-12], [1.0, 2.0, np.inf, np.inf]),
        names=["rho_inf", "drho", "B", "tau"],
    )  # fmt: skip
    rows += [{"law": "knight", **r} for r in knight]
    kww = _fit(
        kww_law, t, rho, p0=[min(top + 0.05 * drho, 0.999), drho, float(np.median(t)), 0.3],
        bounds=([0.0, 0.0, 1e-12, 1e-3], [1.0, 2.0, np.inf, 2.0]),
        names=["rho_inf", "drho", "tau", "beta"],
    )  # fmt: skip
    rows += [{"law": "kww", **r} for r in kww]
    a0 = alpha if alpha is not None else 1.0
    w_start = a0 / max(1.0 - float(rho[0]), 1e-6)
    ei = _fit(
        ei_law, t, rho, p0=[a0, max(w_start, 0.5), 1.0],
        bounds=([1e-6, 0.3725, 1e-300], [50.0, 700.0, np.inf]),
        names=["alpha", "w0", "rate"],
    )  # fmt: skip
    rows += [{"law": "ei", **r} for r in ei]
    frame = pd.DataFrame(rows)
    frame["t_min"] = float(t.min())
    frame["t_max"] = float(t.max())
    return frame
