"""Figure of the kmc_vs_ode study: the KMC ensemble mean against the master equation.

Every plane axis spans the column with integer ticks. Panels: (a) profiles, KMC on the master
equation; (b) the deviation KMC mean - master equation per plane with one-sem error bars and the
predicted 1/L correction; (c) z-scores against the master equation and (d) against the master
equation plus its 1/L correction, every plane and time, with the +-2 lines; (e) the largest |z|
against L, with the range chance gives the largest of that many unbiased |z|; (f) the rms
discrepancy against L with L^-1/2 and L^-1 guides; (g) the 1/L bias, L (KMC mean - master
equation), against its theory; (h) the replicas' spread against linear noise; (i) stationary
variances and neighbour covariances: exact finite-L law, linear noise and KMC.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.lines import Line2D
from matplotlib.ticker import MaxNLocator
from scipy.stats import norm

from ._common import (
    DENSITY,
    MARKERS,
    PALETTE,
    legend,
    ordered_colours,
    palette,
    power_law_guides,
    save,
    value_ticks,
)

PLANE = "plane k (0 = bottom)"
CAPACITY = "plane capacity L (sites per plane)"


def _capacity_colours(capacities) -> dict:
    values = sorted(np.unique(np.asarray(capacities)).tolist())
    return dict(zip(values, palette(len(values)), strict=True))


def plane_axis(ax, n_planes: int) -> None:
    """Integer plane ticks over the whole column, k = 0 ... n_planes - 1."""
    ax.set_xlim(-0.5, n_planes - 0.5)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True, steps=[1, 2, 5, 10]))
    ax.set_xlabel(PLANE)


def profiles_axes(ax, profiles: pd.DataFrame, capacity: int):
    """KMC means (error bars: one sem) over ODE lines, one colour per time."""
    data = profiles[profiles["capacity"] == capacity]
    groups = list(data.groupby("time"))
    for (time, group), colour in zip(groups, ordered_colours(len(groups)), strict=True):
        ax.plot(group["plane"], group["ode"], color=colour, lw=1.2, label=f"t = {time:g}")
        ax.errorbar(group["plane"], group["mean"], yerr=group["sem"], fmt="o", ms=3,
                    color=colour, capsize=2)  # fmt: skip
    ax.plot([], [], "ko", ms=3, label=f"KMC, L = {capacity} (mean, 1 sem)")
    ax.plot([], [], "k-", lw=1.2, label="master equation")
    plane_axis(ax, int(profiles["plane"].max()) + 1)
    ax.set_ylabel(rf"density $\rho_k$ {DENSITY}")
    ax.set_title(f"(a) profiles: KMC (points, L = {capacity}), master equation (lines)")
    legend(ax)
    return ax


def deviation_axes(ax, profiles: pd.DataFrame, capacity: int):
    """KMC mean - ODE per busy plane (one-sem error bars) and the predicted 1/L correction."""
    data = profiles[(profiles["capacity"] == capacity) & (profiles["sem"] > 0)]
    groups = list(data.groupby("time"))
    n = len(groups)
    for i, ((time, group), colour) in enumerate(zip(groups, ordered_colours(n), strict=True)):
        offset = 0.6 * (i - (n - 1) / 2) / n  # side by side within a plane
        ax.errorbar(group["plane"] + offset, group["mean"] - group["ode"], yerr=group["sem"],
                    fmt="o",
                    ms=3.5, color=colour, capsize=2.5, elinewidth=1.0,
                    label=f"t = {time:g}")  # fmt: skip
        if "corrected" in group:
            ax.plot(group["plane"], group["corrected"] - group["ode"], "-", color=colour, lw=1.0)
    if "corrected" in data:
        ax.plot([], [], "k-", lw=1.0, label="predicted 1/L correction (line in its time's colour)")
    ax.axhline(0.0, color="k", lw=0.6)
    plane_axis(ax, int(profiles["plane"].max()) + 1)
    ax.set_ylabel(f"KMC mean - master equation\n{DENSITY}")
    ax.set_title(f"(b) deviation at L = {capacity} (points, 1 sem), 1/L theory (lines)")
    legend(ax)
    return ax


def z_axes(ax, profiles: pd.DataFrame, column: str = "z"):
    """z-scores of every plane with sem > 0 at every time, one colour per L, +-2 lines."""
    data = profiles[profiles["sem"] > 0]
    colours = _capacity_colours(data["capacity"])
    n = len(colours)
    for i, (capacity, colour) in enumerate(colours.items()):
        rows = data[data["capacity"] == capacity]
        offset = 0.6 * (i - (n - 1) / 2) / n  # side by side within a plane
        ax.plot(rows["plane"] + offset, rows[column], MARKERS[i % len(MARKERS)], ms=3.5,
                color=colour, mfc="none", label=f"L = {capacity}")  # fmt: skip
    for level in (-2.0, 2.0):
        ax.axhline(level, color="k", ls="--", lw=0.8)
    ax.axhline(0.0, color="k", lw=0.5)
    ax.plot([], [], "k--", lw=0.8, label="z = -2, +2")
    plane_axis(ax, int(profiles["plane"].max()) + 1)
    ax.set_xlabel(f"{PLANE}; every observation time")
    reference = "master equation" if column == "z" else "master eq. + 1/L correction"
    ax.set_ylabel(f"z = (KMC mean - {reference}) / sem")
    if column == "z":
        ax.set_title(f"(c) z-scores against the {reference}")
        legend(ax, ncol=2)
    else:
        ax.set_title(f"(d) z-scores against the {reference} (markers as in (c))")
    return ax


def max_abs_z_quantile(n: np.ndarray | float, q: float) -> np.ndarray:
    """The q-quantile of the largest of n independent |z|, z standard normal.

    ``P(max |z| <= m) = (1 - 2 Phi(-m))^n``, so ``m_q = Phi^-1(1 - (1 - q^(1/n)) / 2)``: what the
    largest |z| of an unbiased comparison reaches by chance.  The z of one time are positively
    correlated across neighbouring planes, which makes the true maximum slightly smaller.
    """
    n = np.asarray(n, dtype=float)
    return norm.isf(-np.expm1(np.log(q) / n) / 2.0)


def max_z_axes(ax, summary: pd.DataFrame, profiles: pd.DataFrame | None = None):
    """Largest |z| over planes and times against L, for the ODE and the corrected mean.

    With ``profiles``, the band where the largest of that L's n values of |z| (n = the planes
    and times with sem > 0) falls with 90 % probability when the KMC agrees (the largest |z|
    grows with n, it does not shrink with more replicas), and beside a corrected maximum above
    the band the probability P of one so large by chance.
    """
    L = summary["capacity"].to_numpy(float)
    if profiles is not None:
        counts = profiles[profiles["sem"] > 0].groupby("capacity").size()
        n = counts.reindex(summary["capacity"]).to_numpy(float)
        ax.fill_between(L, max_abs_z_quantile(n, 0.05), max_abs_z_quantile(n, 0.95),
                        color="0.85", zorder=0,
                        label="90 % range of the largest of n unbiased |z|")  # fmt: skip
        ax.semilogx(L, max_abs_z_quantile(n, 0.5), color="0.45", ls=":", lw=1.0,
                    label=f"its median (n = {int(n.min())} to {int(n.max())} per L)")  # fmt: skip
    ax.semilogx(L, summary["max_abs_z"], "o-", color=PALETTE[0], label="mean vs master equation")
    if "max_abs_z_corrected" in summary:
        worst = summary["max_abs_z_corrected"].to_numpy(float)
        ax.semilogx(L, worst, "s-", color=PALETTE[1],
                    label="mean vs master eq. + 1/L correction")  # fmt: skip
        if profiles is not None:
            # the chance of so large a maximum when the KMC agrees, where it leaves the band
            chance = -np.expm1(n * np.log1p(-2.0 * norm.sf(worst)))
            high = max_abs_z_quantile(n, 0.95)
            for capacity, value, p, top in zip(L, worst, chance, high, strict=True):
                if value > top:
                    ax.annotate(
                        f"P = {100 * p:.1g} %", (capacity, value), xytext=(6, 4),
                        textcoords="offset points", fontsize=7, color=PALETTE[1],
                    )  # fmt: skip
    if "max_abs_z_std" in summary:
        ax.semilogx(L, summary["max_abs_z_std"], "^-", color=PALETTE[2],
                    label="replicas' std vs linear noise")  # fmt: skip
    value_ticks(ax, L)
    ax.set_xlabel(CAPACITY)
    ax.set_ylabel("largest |z| over planes and times")
    ax.set_title("(e) worst z-score against L, and where chance puts it")
    legend(ax)
    return ax


def scaling_axes(ax, summary: pd.DataFrame):
    """rms discrepancy between KMC mean and ODE (and ODE + 1/L correction) against L."""
    L = summary["capacity"].to_numpy(float)
    d = summary["rms_discrepancy"].to_numpy(float)
    ax.loglog(L, d, "o-", color=PALETTE[0], label="KMC mean - master equation")
    if "rms_discrepancy_corrected" in summary:
        ax.loglog(L, summary["rms_discrepancy_corrected"], "s-", color=PALETTE[1],
                  label="KMC mean - (master eq. + 1/L correction)")  # fmt: skip
    power_law_guides(ax, L, d[0], (-0.5, -1.0), "L")
    value_ticks(ax, L)
    ax.set_xlabel(CAPACITY)
    ax.set_ylabel(f"rms discrepancy over planes and times\n{DENSITY}")
    ax.set_title("(f) discrepancy against L")
    legend(ax)
    return ax


def bias_axes(ax, profiles: pd.DataFrame, n_planes: int = 3):
    """L (KMC mean - ODE) against L at the time of the largest predicted bias, for the planes
    where it is largest; lines: the theory L (ODE + correction - ODE), which tends to the
    correction eps as L grows."""
    top = profiles[profiles["capacity"] == profiles["capacity"].max()]
    time = float(top.loc[top["scaled_correction"].abs().idxmax(), "time"])
    at = profiles[profiles["time"] == time]
    top = at[at["capacity"] == at["capacity"].max()]
    planes = top.reindex(top["scaled_correction"].abs().sort_values().index)["plane"]
    for plane, colour in zip(planes.iloc[-n_planes:], PALETTE, strict=False):
        rows = at[at["plane"] == plane].sort_values("capacity")
        L = rows["capacity"].to_numpy(float)
        ax.errorbar(L, rows["scaled_bias"], yerr=rows["scaled_bias_sem"], fmt="o", color=colour,
                    capsize=3, label=f"plane {plane}: KMC (1 sem)")  # fmt: skip
        ax.plot(L, rows["scaled_correction"], "-", color=colour, label=f"plane {plane}: theory")
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set_xscale("log")
    value_ticks(ax, at["capacity"])
    ax.set_xlabel(CAPACITY)
    ax.set_ylabel(r"$L\,(\langle\rho_k\rangle_{KMC} - \rho_k^{ODE})$ (density times sites)")
    ax.set_title(f"(g) 1/L bias at t = {time:g}: KMC (points) vs theory (lines)")
    legend(ax, ncol=2)
    return ax


def spread_axes(ax, profiles: pd.DataFrame):
    """sqrt(L) std of the replicas (points) against the linear-noise value (lines), last time.

    One colour, marker and line style per L; each legend entry shows that L's marker on its
    line, so the legend's colours are those of the lines.
    """
    last = profiles[profiles["time"] == profiles["time"].max()]
    colours = _capacity_colours(last["capacity"])
    handles = []
    for i, (capacity, group) in enumerate(last.groupby("capacity")):
        colour, style = colours[capacity], ("-", "--", ":", "-.")[i % 4]
        marker = MARKERS[i % len(MARKERS)]
        # the lines nearly coincide: wide under narrow, so that every L's line stays visible
        width = max(3.2 - 1.0 * i, 0.8)
        ax.plot(group["plane"], group["theory_scaled_std"], color=colour, ls=style, lw=width)
        ax.plot(group["plane"], group["scaled_std"], marker, ms=3.5, color=colour, mfc="none")
        handles.append(Line2D([], [], color=colour, ls=style, lw=1.2, marker=marker, ms=3.5,
                              mfc="none", label=f"L = {capacity}"))  # fmt: skip
    plane_axis(ax, int(profiles["plane"].max()) + 1)
    ax.set_ylabel(r"$\sqrt{L}\ \mathrm{std}(\rho_k)$ over replicas")
    ax.set_title(
        f"(h) spread at t = {last['time'].max():g}: replicas (points), linear noise (lines)"
    )
    legend(ax, handles, [h.get_label() for h in handles])
    return ax


def fluctuations_axes(ax, fluctuations: pd.DataFrame):
    """Stationary L Var and L Cov(k, k+1): exact law (lines), linear noise (black), KMC."""
    colours = _capacity_colours(fluctuations["capacity"])
    for capacity, group in fluctuations.groupby("capacity"):
        colour = colours[capacity]
        for quantity, marker in (("var", "o"), ("neighbour_cov", "s")):
            rows = group[group["quantity"] == quantity]
            ax.plot(rows["plane"], rows["exact"], "-", color=colour, lw=1.2,
                    label=f"exact finite-L law, L = {capacity}")  # fmt: skip
            ax.errorbar(
                rows["plane"], rows["kmc"], yerr=rows["kmc_se"], fmt=marker, ms=3.5,
                color=colour, mfc="none", capsize=2,
                label=f"KMC L = {capacity}, {'Var' if quantity == 'var' else 'Cov(k, k+1)'}",
            )  # fmt: skip
    first = fluctuations[fluctuations["capacity"] == fluctuations["capacity"].min()]
    for quantity in ("var", "neighbour_cov"):
        rows = first[first["quantity"] == quantity]
        ax.plot(rows["plane"], rows["linear_noise"], "k--", lw=1, label="linear noise (L -> inf)")
    ax.axhline(0.0, color="k", lw=0.5)
    plane_axis(ax, int(fluctuations["plane"].max()) + 1)
    ax.set_ylabel(
        r"$L\,\mathrm{Var}(\rho_k)$ (upper), $L\,\mathrm{Cov}(\rho_k, \rho_{k+1})$ (lower)"
    )
    ax.set_title("(i) stationary fluctuations")
    legend(ax)
    return ax


def plot(outdir: Path) -> list[Path]:
    outdir = Path(outdir)
    profiles = pd.read_csv(outdir / "profiles.csv")
    summary = pd.read_csv(outdir / "summary.csv")
    fluctuations_file = outdir / "fluctuations.csv"
    fig, axes = plt.subplots(3, 3, figsize=(17, 14))
    profiles_axes(axes[0, 0], profiles, int(summary["capacity"].max()))
    deviation_axes(axes[0, 1], profiles, int(summary["capacity"].min()))
    z_axes(axes[0, 2], profiles, "z")
    if "z_corrected" in profiles:
        z_axes(axes[1, 0], profiles, "z_corrected")
    else:
        axes[1, 0].set_axis_off()
    max_z_axes(axes[1, 1], summary, profiles)
    scaling_axes(axes[1, 2], summary)
    if "scaled_bias" in profiles:
        bias_axes(axes[2, 0], profiles)
        spread_axes(axes[2, 1], profiles)
    else:
        axes[2, 0].set_axis_off()
        axes[2, 1].set_axis_off()
    if fluctuations_file.is_file():
        fluctuations_axes(axes[2, 2], pd.read_csv(fluctuations_file))
    else:
        axes[2, 2].set_axis_off()
    return save(fig, outdir / "kmc_vs_ode")
