"""Stationary profiles from x = 0.9 to the step limit, against the paper's asymptotics.

Reproduces the stationary-state discussion of the paper (paper Eqs. (5)-(8)): the exact
minimum of the Lyapunov functional at fixed mass M solves ``phi(rho_k) = phi(rho_0) x^k`` with
``phi = f/g = rho / ((1-rho) D(rho))`` (:func:`kinetic.stationary_profile`); as x -> 0 it tends
to the step ``theta(M - k)`` (:func:`kinetic.step_profile`; the paper prints ``theta(k - M)``).
Beside it the explicit forms of paper Eqs. (7), (8) with the corrections of the physics notes: with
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

The paper's Fig. 1 (``[paper_figure]``): the bidisperse stationary state (paper Eq. (12)) at the
paper's own numbers, x = 0.82, alpha = 2, bottom density rho_0 = 0.9 and bottom ratio
rho^b_0 / rho^s_0 = 1.5e-3.  The two species' masses are built from these (``rho^i_k = c_i x^k
D^i(rho_k)`` with c_i fixed by plane 0, every plane solved for rho_k), the profile is then
solved from the masses alone by :func:`kinetic.stationary_profile`, and rho^b_k, rho^s_k are
written against rho_k beside the paper's curve, Eq. (12) with h0 from Eq. (13) and with the
caption's h0 = 1e3 (Eq. (13) gives 330 at these numbers).  Outputs ``paper_figure.csv``
(source, plane, rho_total, rho_small, rho_big, h0) and ``paper_figure_summary.csv`` (x, alpha,
n_planes, m_small, m_big, volume, rho_0, bottom_ratio, h0, h0_rel_spread, h0_eq13, h0_caption,
implied_c, crossover_density, crossover_plane, centre_small, centre_big, top_density).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy.optimize import brentq

from kinetic import Model, stationary_profile, step_profile
from kinetic.workflow.config import ModelTable, StudyConfig
from kinetic.workflow.runs import RunContext
from kinetic.workflow.schema import setting

DESCRIPTION = (
    "Stationary profiles from x = 0.9 to the step limit; asymptotics and tail ratio -> x; "
    "the paper's Fig. 1 (bidisperse) at its own parameters"
)

# Densities below this are left out of the tail ratio (subnormal numbers lose precision).
_TINY = 1e-280


def multiplier(model: Model, rho: np.ndarray) -> tuple[float, float]:
    """``lambda = log phi(rho_0)`` and ``M* = lambda / gamma`` of a stationary profile.

    Every plane obeys ``log phi(rho_k) = lambda - gamma k`` (detailed balance on every bond,
    paper Eqs. (5), (6)); lambda is read off the best-conditioned plane, the one with the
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
    """The deep and tail forms of paper Eqs. (7), (8), corrected as in the physics notes.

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
class PaperFigureTable:
    """``[paper_figure]``: the paper's Fig. 1, the bidisperse stationary state at its numbers."""

    x: float = setting(0.82, "gravity ratio of both species", gt=0.0, lt=1.0)
    alpha: float = setting(2.0, "size (sites) and frustration of a big grain", gt=1.0)
    bottom_density: float = setting(0.9, "rho_0 = rho^s_0 + alpha rho^b_0", gt=0.0, lt=1.0)
    bottom_ratio: float = setting(1.5e-3, "rho^b_0 / rho^s_0 on the bottom plane", gt=0.0)
    n_planes: int = setting(200, "column height, tall enough for an empty top plane", ge=2)
    caption_h0: float = setting(1e3, "the h0 the paper quotes, drawn for comparison", gt=0.0)
    curve_points: int = setting(200, "points of each continuous curve of paper Eq. (12)", ge=2)


def _big_over_small_mobility(rho: np.ndarray, alpha: float) -> np.ndarray:
    """``h(rho) = D^b / D^s = (1 - rho)^(alpha - 1) exp(-(alpha - 1)/(1 - rho))``."""
    return (1.0 - rho) ** (alpha - 1.0) * np.exp(-(alpha - 1.0) / (1.0 - rho))


def solution_curve(h0: float, alpha: float, rho: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Paper Eq. (12): ``rho^b = rho h0 h / (1 + alpha h0 h)``, ``rho^s = rho - alpha rho^b``.

    Parameters
    ----------
    h0 : float
        The constant of paper Eq. (13), ``rho^b_k / rho^s_k = h0 h(rho_k)`` on every plane.
    alpha : float
        Size of a big grain (sites).
    rho : ndarray
        Total (occupied-volume) densities.

    Returns
    -------
    small, big : ndarray
        ``rho^s`` and ``rho^b`` (grains per site) at each ``rho``.
    """
    weight = h0 * _big_over_small_mobility(rho, alpha)
    big = rho * weight / (1.0 + alpha * weight)
    return rho - alpha * big, big


def paper_masses(table: PaperFigureTable) -> tuple[float, float]:
    """The species' masses whose stationary state has the paper's bottom density and ratio.

    Plane 0 fixes ``c_i = rho^i_0 / D^i(rho_0)``; every plane k then solves ``rho_k = x^k (c_s
    D^s(rho_k) + alpha c_b D^b(rho_k))`` (one root: the left side increases, the right side
    decreases), and ``m_i = sum_k c_i x^k D^i(rho_k)``.  Independent of
    :func:`kinetic.stationary_profile`, which is then asked for the profile of these masses.

    Returns
    -------
    m_small, m_big : float
        Grains per plane capacity.
    """
    x, alpha, rho0 = table.x, table.alpha, table.bottom_density

    def d_small(u):
        return (1.0 - u) * np.exp(-1.0 / (1.0 - u))

    def d_big(u):
        return (1.0 - u) ** alpha * np.exp(-alpha / (1.0 - u))

    small0 = rho0 / (1.0 + alpha * table.bottom_ratio)
    c_small, c_big = small0 / d_small(rho0), table.bottom_ratio * small0 / d_big(rho0)
    m_small = m_big = 0.0
    for k in range(table.n_planes):
        weight = x**k
        rho = rho0 if k == 0 else brentq(
            lambda u, w=weight: u - w * (c_small * d_small(u) + alpha * c_big * d_big(u)),
            0.0, 1.0 - 1e-15, xtol=1e-300, rtol=4 * np.finfo(float).eps,
        )  # fmt: skip
        m_small += c_small * weight * d_small(rho)
        m_big += c_big * weight * d_big(rho)
    return m_small, m_big


def paper_figure(table: PaperFigureTable) -> tuple[pd.DataFrame, dict]:
    """The stationary profile at the paper's Fig. 1 numbers and the curves of paper Eq. (12).

    Returns
    -------
    frame : DataFrame
        ``source`` (stationary: one row per plane; eq12_h0_eq13, eq12_h0_caption: the
        continuous curves for rho in (0, rho_0]), ``plane`` (NaN on the curves),
        ``rho_total``, ``rho_small``, ``rho_big`` and ``h0`` (on a plane ``rho^b_k /
        (rho^s_k h(rho_k))``, constant by paper Eq. (12); on a curve its h0).
    summary : dict
        One row of ``paper_figure_summary.csv`` (see the module docstring).
    """
    alpha = table.alpha
    model = Model.bidisperse(table.n_planes, table.x, alpha)
    m_small, m_big = paper_masses(table)
    small, big = stationary_profile(model, (m_small, m_big))
    total = small + alpha * big
    with np.errstate(divide="ignore", invalid="ignore"):
        h0_planes = big / (small * _big_over_small_mobility(total, alpha))
    busy = total > 1e-12
    rho0 = float(total[0])
    # paper Eq. (13): h0 from the bottom plane's density and ratio
    h0_eq13 = (1.0 - rho0) ** (1.0 - alpha) * np.exp((alpha - 1.0) / (1.0 - rho0))
    h0_eq13 *= float(big[0] / small[0])
    frames = [pd.DataFrame({
        "source": "stationary", "plane": np.arange(table.n_planes, dtype=float),
        "rho_total": total, "rho_small": small, "rho_big": big, "h0": h0_planes,
    })]  # fmt: skip
    grid = np.linspace(0.0, rho0, table.curve_points + 1)[1:]
    for source, h0 in (("eq12_h0_eq13", h0_eq13), ("eq12_h0_caption", table.caption_h0)):
        curve_small, curve_big = solution_curve(h0, alpha, grid)
        frames.append(pd.DataFrame({
            "source": source, "plane": np.nan, "rho_total": grid, "rho_small": curve_small,
            "rho_big": curve_big, "h0": h0,
        }))  # fmt: skip
    crossing = np.flatnonzero(big > small)
    k = np.arange(table.n_planes)
    h0_values = h0_planes[busy]
    summary = {
        "x": table.x,
        "alpha": alpha,
        "n_planes": table.n_planes,
        "m_small": m_small,
        "m_big": m_big,
        "volume": float(total.sum()),
        "rho_0": rho0,
        "bottom_ratio": float(big[0] / small[0]),
        "h0": float(np.median(h0_values)),
        "h0_rel_spread": float(np.ptp(h0_values) / np.median(h0_values)),
        "h0_eq13": float(h0_eq13),
        "h0_caption": table.caption_h0,
        # the paper writes rho_0 = 1 - c / (M log(1/x)) without giving c
        "implied_c": float((1.0 - rho0) * total.sum() * np.log(1.0 / table.x)),
        "crossover_density": float(total[crossing[0]]) if crossing.size else np.nan,
        "crossover_plane": int(crossing[0]) if crossing.size else -1,
        "centre_small": float(k @ small / small.sum()),
        "centre_big": float(k @ big / big.sum()),
        "top_density": float(total[-1]),
    }
    return pd.concat(frames, ignore_index=True), summary


@dataclass(frozen=True, kw_only=True)
class Config(StudyConfig):
    """The stationary study's config."""

    model: ModelTable = setting(doc="the model (n_planes, alpha, d0; x is swept)")
    stationary: StationaryTable = setting(factory=StationaryTable, doc="what is computed")
    paper_figure: PaperFigureTable = setting(
        factory=PaperFigureTable, doc="the paper's Fig. 1: bidisperse, at its own numbers"
    )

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
        step = step_profile(model, mass)[0]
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
    frame, figure_summary = paper_figure(cfg.paper_figure)
    ctx.write_csv("paper_figure.csv", frame)
    ctx.write_csv("paper_figure_summary.csv", pd.DataFrame([figure_summary]))
    ctx.info["mass"] = mass
    ctx.info["n_planes"] = cfg.model.n_planes
