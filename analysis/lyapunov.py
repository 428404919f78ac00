"""Figure of the lyapunov study: F(t) and -dF/dt for ODE and KMC; dS/dE against log(1/x)."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from ._common import save

_SPECIES = (("small", "C0", "o"), ("big", "C3", "s"))


def free_energy_axes(ax, frame: pd.DataFrame, summary: pd.DataFrame):
    """F(t) - F_stationary on log axes: ODE line, KMC <F> (filled) and F(<rho>) (open)."""
    f_inf = float(summary["F_stationary"].iloc[0])
    ode = frame[frame["source"] == "ode"]
    gap = ode["F"] - f_inf
    ax.loglog(ode["time"], gap.where(gap > 0), color="k", lw=1.5, label="master equation")
    floor = np.inf
    for (capacity, group), colour in zip(
        frame[frame["source"] == "kmc"].groupby("capacity"),
        ("C1", "C2", "C4", "C5", "C6"),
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
    ax.set_xlabel("time t (move attempts per grain)")
    ax.set_ylabel(r"$F(t) - F_\infty$ (dimensionless, per site of a plane)")
    ax.set_title(
        r"Lyapunov functional; dashed: equipartition excess of $\langle F\rangle$", fontsize=10
    )
    ax.legend(fontsize=7, loc="lower left", ncol=2)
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
        ("C1", "C2", "C4", "C5", "C6"),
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
    ax.set_xlabel("time t (move attempts per grain)")
    ax.set_ylabel(r"$-dF/dt$ (per site and unit time)")
    ax.set_title(r"$dF/dt \leq 0$ (Eq. functional2)", fontsize=10)
    ax.legend(fontsize=7, loc="lower left")
    return ax


def slope_axes(ax, slopes: pd.DataFrame):
    """Stationary dS/dE of both species against log(1/x) with the identity line."""
    styles = {  # (marker, size, filled): overlapping points stay visible
        ("stationary", "small"): ("o", 10, True),
        ("stationary", "big"): ("s", 5, True),
        ("ode", "small"): ("+", 12, False),
        ("ode", "big"): ("x", 9, False),
    }
    names = {"stationary": "exact stationary profile", "ode": "master equation, long t"}
    for source in ("stationary", "ode"):
        data = slopes[slopes["source"] == source]
        for species, colour, _ in _SPECIES:
            rows = data[data["species"] == species]
            marker, size, filled = styles[(source, species)]
            err = [rows["dS_dE_mean"] - rows["dS_dE_min"], rows["dS_dE_max"] - rows["dS_dE_mean"]]
            ax.errorbar(
                rows["log_inv_x"],
                rows["dS_dE_mean"],
                yerr=err,
                fmt=marker,
                color=colour,
                ms=size,
                mfc=colour if filled else "none",
                mew=1.5,
                capsize=2,
                label=f"{species}, {names[source]}",
            )
    span = np.array([0.0, float(slopes["log_inv_x"].max()) * 1.08])
    ax.plot(span, span, "k--", lw=1, label=r"$dS/dE = \log(1/x)$ (Eq. temp2)")
    worst = float(
        np.max(
            np.abs(slopes[["dS_dE_min", "dS_dE_max"]].to_numpy() - slopes[["log_inv_x"]].to_numpy())
        )
    )
    ax.text(
        0.97,
        0.04,
        rf"max $|dS/dE - \log(1/x)|$ over bonds = {worst:.1e}",
        transform=ax.transAxes,
        ha="right",
        fontsize=8,
    )
    ax.set_xlim(0, span[1])
    ax.set_ylim(0, span[1])
    ax.set_xlabel(r"$\log(1/x)$ (inverse temperature of the tapping)")
    ax.set_ylabel(r"$dS/dE$ at stationarity (bond mean, bar: min-max)")
    ax.set_title("Both species share one temperature (Eqs. temp, temp2)", fontsize=10)
    ax.legend(fontsize=7, loc="upper left")
    return ax


def slope_time_axes(ax, series: pd.DataFrame):
    """dS/dE along the master equation: bond mean and min-max band, per species."""
    gamma = float(series["log_inv_x"].iloc[0])
    for species, colour, _ in _SPECIES:
        rows = series[series["species"] == species]
        ax.fill_between(
            rows["time"],
            rows["dS_dE_min"],
            rows["dS_dE_max"],
            color=colour,
            alpha=0.2,
            lw=0,
            label=f"{species}: min-max over bonds",
        )
        ax.semilogx(
            rows["time"],
            rows["dS_dE_mean"],
            color=colour,
            lw=1.4,
            label=f"{species}: mean over bonds",
        )
    ax.axhline(gamma, color="k", ls="--", lw=1, label=rf"$\log(1/x) = {gamma:.3f}$")
    ax.set_ylim(0, 4.0 * gamma)
    ax.set_xlabel("time t (move attempts per grain)")
    ax.set_ylabel(r"$dS/dE = S'_i(k+1) - S'_i(k)$")
    ax.set_title("Relaxation makes dS/dE uniform (master equation)", fontsize=10)
    ax.legend(fontsize=7, loc="upper right")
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
