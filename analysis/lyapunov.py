"""Figure of the lyapunov study: F(t) and -dF/dt for ODE and KMC; dS/dE = log(1/x).

Panels: (a) F(t) - F_stationary, master equation and KMC (mean of F over replicas, with its
predicted equipartition excess, and F of the mean density); (b) the dissipation rate -dF/dt;
(c) the residual of the stationary identity dS/dE = log(1/x), max over bonds, against x for
both species; (d) the same residual along the master equation in time.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from ._common import GRAVITY, PALETTE, TIME, legend, save

_SPECIES = (("small", PALETTE[0], "o"), ("big", PALETTE[1], "s"))


def free_energy_axes(ax, frame: pd.DataFrame, summary: pd.DataFrame):
    """F(t) - F_stationary on log axes: ODE line, KMC <F> (filled) and F(<rho>) (open)."""
    f_inf = float(summary["F_stationary"].iloc[0])
    ode = frame[frame["source"] == "ode"]
    gap = ode["F"] - f_inf
    ax.loglog(ode["time"], gap.where(gap > 0), color="k", lw=1.5, label="master equation")
    floor = np.inf
    for (capacity, group), colour in zip(
        frame[frame["source"] == "kmc"].groupby("capacity"),
        PALETTE[2:],
        strict=False,
    ):
        row = summary[summary["capacity"] == capacity].iloc[0]
        ax.errorbar(
            group["time"],
            group["F"] - f_inf,
            yerr=group["F_sem"],
            fmt="o",
            ms=3.5,
            color=colour,
            capsize=1.5,
            label=rf"KMC L = {capacity:g}: " r"$\langle F\rangle$",
        )
        ax.plot(
            group["time"],
            (group["F_of_mean"] - f_inf).where(group["F_of_mean"] > f_inf),
            "o",
            ms=3.5,
            mfc="white",
            color=colour,
            label=rf"KMC L = {capacity:g}: $F(\langle\rho\rangle)$",
        )
        level = row["excess_predicted"] / capacity
        ax.axhline(level, color=colour, ls="--", lw=0.9)
        floor = min(floor, level)
    if np.isfinite(floor):
        ax.set_ylim(floor / 30.0, None)
    ax.plot([], [], "k--", lw=0.9, label=r"predicted excess of $\langle F\rangle$ (equipartition)")
    ax.set_xlabel(TIME)
    ax.set_ylabel(r"$F(t) - F_\infty$ (dimensionless, per site of a plane)")
    ax.set_title("(a) the Lyapunov functional relaxes to its stationary minimum", fontsize=10)
    legend(ax, loc="lower left", ncol=2)
    return ax


def rate_axes(ax, frame: pd.DataFrame):
    """-dF/dt on log axes: the exact ODE rate and finite differences of the KMC F(<rho>)."""
    ode = frame[frame["source"] == "ode"]
    rate = -ode["dF_dt"]
    ax.loglog(
        ode["time"],
        rate.where(rate > 0),
        color="k",
        lw=1.5,
        label=r"master equation: $\sum (A-B)\log(A/B)$",
    )
    for (capacity, group), colour in zip(
        frame[frame["source"] == "kmc"].groupby("capacity"),
        PALETTE[2:],
        strict=False,
    ):
        keep = -group["dF_dt"] > 2.0 * group["dF_dt_sem"]
        ax.errorbar(
            group["time"][keep],
            -group["dF_dt"][keep],
            yerr=group["dF_dt_sem"][keep],
            fmt="o",
            ms=3.5,
            mfc="white",
            color=colour,
            capsize=1.5,
            label=rf"KMC L = {capacity:g}: " r"$-dF(\langle\rho\rangle)/dt$ (> 2 sem)",
        )
    positive = rate[rate > 0]
    if len(positive):
        ax.set_ylim(max(float(positive.min()), float(positive.max()) * 1e-12), None)
    ax.set_xlabel(TIME)
    ax.set_ylabel(r"$-dF/dt$ (per site and unit time)")
    ax.set_title("(b) F never increases: $-dF/dt \\geq 0$ along the dynamics", fontsize=10)
    legend(ax, loc="lower left")
    return ax


def _residual(rows: pd.DataFrame) -> np.ndarray:
    """max over bonds |dS/dE - log(1/x)| from the min and max columns (NaN where zero)."""
    gamma = rows["log_inv_x"].to_numpy(float)
    worst = np.maximum(np.abs(rows["dS_dE_min"] - gamma), np.abs(rows["dS_dE_max"] - gamma))
    return np.where(worst > 0, worst, np.nan)


def slope_axes(ax, slopes: pd.DataFrame):
    """Stationary residual max over bonds |dS/dE - log(1/x)| against x, per species and source."""
    styles = {  # (marker, size, filled, line): overlapping points stay visible
        ("stationary", "small"): ("o", 9, False, "-"),
        ("stationary", "big"): ("s", 5, True, "-"),
        ("ode", "small"): ("+", 11, False, ":"),
        ("ode", "big"): ("x", 8, False, ":"),
    }
    names = {"stationary": "exact stationary profile", "ode": "master equation at long t"}
    for source in ("stationary", "ode"):
        data = slopes[slopes["source"] == source]
        for species, colour, _ in _SPECIES:
            rows = data[data["species"] == species].sort_values("x")
            marker, size, filled, line = styles[(source, species)]
            ax.semilogy(rows["x"], _residual(rows), ls=line, marker=marker, color=colour, ms=size,
                        mfc=colour if filled else "none", mew=1.5, lw=0.8,
                        label=f"{species} grains, {names[source]}")  # fmt: skip
    ax.set_xlabel(GRAVITY + " (both species)")
    ax.set_ylabel(r"max over bonds $|dS/dE - \log(1/x)|$ (dimensionless)")
    ax.set_title("(c) at stationarity dS/dE = log(1/x) on every bond, both species:\n"
                 "the residual is at round-off level", fontsize=10)  # fmt: skip
    legend(ax, loc="upper right")
    return ax


def slope_time_axes(ax, series: pd.DataFrame):
    """max over bonds |dS/dE - log(1/x)| along the master equation, per species (log-log)."""
    gamma = float(series["log_inv_x"].iloc[0])
    for species, colour, _ in _SPECIES:
        rows = series[series["species"] == species]
        ax.loglog(rows["time"], _residual(rows), color=colour, lw=1.5,
                  label=f"{species} grains: max over bonds")  # fmt: skip
        gap = np.abs(rows["dS_dE_mean"] - gamma).to_numpy()
        ax.loglog(rows["time"], np.where(gap > 0, gap, np.nan), color=colour, lw=1.0, ls="--",
                  label=f"{species} grains: bond mean")  # fmt: skip
    ax.set_xlabel(TIME)
    ax.set_ylabel(rf"$|dS/dE - \log(1/x)|$, $\log(1/x) = {gamma:.3f}$")
    ax.set_title("(d) relaxation makes dS/dE = log(1/x) on every bond (master equation)",
                 fontsize=10)  # fmt: skip
    legend(ax, loc="lower left")
    return ax


def plot(outdir: Path) -> list[Path]:
    outdir = Path(outdir)
    frame = pd.read_csv(outdir / "free_energy.csv")
    summary = pd.read_csv(outdir / "summary.csv")
    slopes = pd.read_csv(outdir / "entropy_slope.csv")
    series = pd.read_csv(outdir / "entropy_slope_time.csv")
    fig, axes = plt.subplots(2, 2, figsize=(12, 9))
    free_energy_axes(axes[0, 0], frame, summary)
    rate_axes(axes[0, 1], frame)
    slope_axes(axes[1, 0], slopes)
    slope_time_axes(axes[1, 1], series)
    return save(fig, outdir / "lyapunov")
