"""Stationary profiles from x = 0.9 to the step limit, against the paper's asymptotics.

Reproduces the stationary-state discussion of the paper (after paper Eq. (4)): the exact
minimum of the Lyapunov functional at fixed mass M solves ``phi(rho_k) = phi(rho_0) x^k`` with
``phi = f/g = rho / ((1-rho) D(rho))`` (:func:`kinetic.stationary_profile`); as x -> 0 it tends
to the step ``theta(M - k)`` (:func:`kinetic.step_profile`; the paper prints ``theta(k - M)``).
Beside it the explicit forms of paper Eq. (8) with the corrections of the physics notes: with
``lambda = log phi(rho_0)``, ``gamma = log(1/x)`` and ``M* = lambda / gamma``,

    deep (k < M*):  rho_k ~ 1 - alpha / ((M* - k) gamma)      (the paper's form for alpha = 1)
    tail (k > M*):  rho_k ~ D0 e^{-alpha} e^{(M* - k) gamma}

and the tail ratio ``rho_{k+1}/rho_k``, which tends to x exactly; to first order in the tail
density ``rho_{k+1}/(x rho_k) - 1 = (1 + alpha)(rho_k - rho_{k+1})``.

Outputs: ``profiles.csv`` (x, plane, exact, deep_asymptotic, tail_asymptotic, step; the
asymptotic columns are NaN outside their regime), ``tail_ratio.csv`` (x, plane, density,
ratio, ratio_over_x, first_order, reference: every tail plane with rho_k <= tail_density above
M*; ``reference`` marks the lowest one), ``summary.csv`` (per x: gamma, lambda, m_star, rho_0,
mass_error, l1_from_step, max_from_step).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from kinetic import Model, stationary_profile, step_profile
from kinetic.workflow.config import ModelTable, StudyConfig
from kinetic.workflow.runs import RunContext
from kinetic.workflow.schema import setting

DESCRIPTION = "Stationary profiles from x = 0.9 to the step limit; asymptotics and tail ratio -> x"

# Densities below this are left out of the tail ratio (subnormal numbers lose precision).
_TINY = 1e-280


def multiplier(model: Model, rho: np.ndarray) -> tuple[float, float]:
    """``lambda = log phi(rho_0)`` and ``M* = lambda / gamma`` of a stationary profile.

    Every plane obeys ``log phi(rho_k) = lambda - gamma k`` (detailed balance on every bond,
    paper after paper Eq. (4)); lambda is read off the best-conditioned plane, the one with the
    largest ``rho (1 - rho)``, so that neither ``log rho`` nor ``log(1 - rho)`` loses digits.

    Parameters
    ----------
    model : Model
        A one-species model with x in (0, 1).
    rho : ndarray, shape (n_planes,)
        Its stationary profile (:func:`kinetic.stationary_profile`).

    Returns
    -------
    lam, m_star : float
    """
    gamma = float(model.gamma[0])
    k = int(np.argmax(rho * (1.0 - rho)))
    species = model.species[0]
    value = np.array([rho[k]])
    log_phi = float(species.activity.log(value)[0] - species.mobility.log(value)[0])
    lam = log_phi + gamma * k
    return lam, lam / gamma


def asymptotic_forms(model: Model, m_star: float) -> tuple[np.ndarray, np.ndarray]:
    """The deep and tail forms of paper Eq. (8), corrected as in the physics notes.

    Parameters
    ----------
    model : Model
        A monodisperse model (``alpha`` and ``d0`` are read from its parameters).
    m_star : float
        ``M* = lambda / gamma`` from :func:`multiplier`; the paper's M (the mass) is only its
        leading order.

    Returns
    -------
    deep, tail : ndarray, shape (n_planes,)
        ``deep = 1 - alpha/((M* - k) gamma)`` where ``k < M*`` and the value is positive (the
        leading order of ``alpha/(1 - rho) = gamma (M* - k)``), ``tail = D0 e^{-alpha}
        e^{(M* - k) gamma}`` where ``k > M*`` (``log phi(rho) = log rho - log D0 + alpha +
        O(rho)``); NaN elsewhere.
    """
    gamma = float(model.gamma[0])
    alpha, d0 = float(model.parameters["alpha"]), float(model.parameters["d0"])
    k = np.arange(model.n_planes, dtype=float)
    depth = m_star - k
    deep = np.full(k.shape, np.nan)
    below = depth > 0
    deep[below] = 1.0 - alpha / (depth[below] * gamma)
    deep[deep <= 0.0] = np.nan
    tail = np.full(k.shape, np.nan)
    above = depth < 0
    tail[above] = np.exp(np.log(d0) - alpha + depth[above] * gamma)
    return deep, tail


def tail_ratio(model: Model, rho: np.ndarray, m_star: float, tail_density: float) -> pd.DataFrame:
    """``rho_{k+1}/rho_k`` on the tail planes (``k > M*``, ``rho_k <= tail_density``).

    Parameters
    ----------
    model : Model
        A monodisperse model.
    rho : ndarray, shape (n_planes,)
        Its stationary profile.
    m_star : float
        ``M*`` of the profile (:func:`multiplier`).
    tail_density : float
        Largest ``rho_k`` counted as tail.

    Returns
    -------
    DataFrame
        Columns ``x, plane, density, ratio, ratio_over_x, first_order, reference``.
        ``first_order = (1 + alpha)(rho_k - rho_{k+1})`` is the leading deviation of
        ``ratio / x - 1`` from zero (``log((1-rho) D(rho)) = log D0 - alpha - (1 + alpha) rho +
        O(rho^2)``); ``reference`` marks the lowest tail plane.
    """
    x = float(model.x[0])
    alpha = float(model.parameters["alpha"])
    k = np.arange(model.n_planes - 1)
    low, high = rho[:-1], rho[1:]
    keep = (k > m_star) & (low <= tail_density) & (high >= _TINY) & (low >= _TINY)
    ratio = high[keep] / low[keep]
    frame = pd.DataFrame({
        "x": x,
        "plane": k[keep],
        "density": low[keep],
        "ratio": ratio,
        "ratio_over_x": ratio / x,
        "first_order": (1.0 + alpha) * (low[keep] - high[keep]),
    })  # fmt: skip
    frame["reference"] = frame["plane"] == frame["plane"].min()
    return frame


@dataclass(frozen=True, kw_only=True)
class StationaryTable:
    """``[stationary]``: the masses, gravities and tail of the stationary profiles."""

    mass: float | None = setting(
        None, "M = sum_k rho_k, in planes, in (0, n_planes) (default: n_planes / 10)", gt=0.0
    )
    profile_x: tuple[float, ...] = setting(
        (0.9, 0.1, 1e-4, 1e-16), "gravities x of the profiles written out", gt=0.0, lt=1.0
    )
    ratio_x_max: float = setting(0.9, "tail ratio on a log grid of x from here", gt=0.0, lt=1.0)
    ratio_x_min: float = setting(1e-16, "... down to here", gt=0.0, lt=1.0)
    ratio_x_count: int = setting(25, "... with this many points", ge=2)
    tail_density: float = setting(
        1e-3, "tail planes: rho_k <= this, above the filled height M*", gt=0.0, lt=1.0
    )

    def validate(self) -> None:
        if not self.ratio_x_min < self.ratio_x_max:
            raise ValueError("needs ratio_x_min < ratio_x_max")


@dataclass(frozen=True, kw_only=True)
class Config(StudyConfig):
    """The stationary study's config."""

    model: ModelTable = setting(doc="the model (n_planes, alpha, d0; x is swept)")
    stationary: StationaryTable = setting(factory=StationaryTable, doc="what is computed")

    def validate(self) -> None:
        super().validate()
        if self.model.kind != "monodisperse":
            raise ValueError("[model] the stationary study takes kind = 'monodisperse'")
        mass = self.stationary.mass
        if mass is not None and not mass < self.model.n_planes:
            raise ValueError(
                f"[stationary] mass must be in (0, n_planes = {self.model.n_planes}), got {mass}"
            )


def _settings(cfg: Config) -> dict:
    table = cfg.stationary
    mass = cfg.model.n_planes / 10 if table.mass is None else table.mass
    ratio_x = np.geomspace(table.ratio_x_max, table.ratio_x_min, table.ratio_x_count)
    return {
        "mass": mass,
        "profile_x": list(table.profile_x),
        "all_x": sorted(set(table.profile_x) | set(ratio_x.tolist()), reverse=True),
        "tail_density": table.tail_density,
    }


def run(ctx: RunContext) -> None:
    """Exact profiles, asymptotic forms and tail ratios for every x of the config.

    Parameters
    ----------
    ctx : RunContext
        Reads ``[model]`` (n_planes, alpha, d0; x is swept) and ``[stationary]`` (mass,
        profile_x, ratio_x_max, ratio_x_min, ratio_x_count, tail_density).
    """
    cfg: Config = ctx.settings
    settings = _settings(cfg)
    mass = settings["mass"]
    profile_x = set(settings["profile_x"])
    profiles, ratios, summary = [], [], []
    ctx.begin()
    for x in settings["all_x"]:
        model = cfg.model.build(x=x)
        rho = stationary_profile(model, mass)[0]
        step = step_profile(model.n_planes, mass)[0]
        lam, m_star = multiplier(model, rho)
        if x in profile_x:
            deep, tail = asymptotic_forms(model, m_star)
            profiles.append(pd.DataFrame({
                "x": x,
                "plane": np.arange(model.n_planes),
                "exact": rho,
                "deep_asymptotic": deep,
                "tail_asymptotic": tail,
                "step": step,
            }))  # fmt: skip
        ratios.append(tail_ratio(model, rho, m_star, settings["tail_density"]))
        summary.append({
            "x": x,
            "gamma": float(model.gamma[0]),
            "lambda": lam,
            "m_star": m_star,
            "rho_0": float(rho[0]),
            "mass_error": float(rho.sum() - mass),
            "l1_from_step": float(np.abs(rho - step).sum()),
            "max_from_step": float(np.abs(rho - step).max()),
        })  # fmt: skip
    ctx.write_csv("profiles.csv", pd.concat(profiles, ignore_index=True))
    ctx.write_csv("tail_ratio.csv", pd.concat(ratios, ignore_index=True))
    ctx.write_csv("summary.csv", pd.DataFrame(summary))
    ctx.info["mass"] = mass
    ctx.info["n_planes"] = cfg.model.n_planes
