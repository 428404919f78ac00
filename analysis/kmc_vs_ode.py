"""Figure of the kmc_vs_ode study: profiles, the 1/L bias predicted and measured, z-scores,
the replicas' spread against linear noise, and the stationary fluctuations."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from ._common import save


def profiles_axes(ax, profiles: pd.DataFrame, capacity: int):
    """KMC means (error bars: one sem) over ODE lines, one colour per time."""
    data = profiles[profiles["capacity"] == capacity]
    for (time, group), colour in zip(
        data.groupby("time"), plt.cm.viridis(np.linspace(0, 0.9, 8)), strict=False
    ):
        ax.plot(group["plane"], group["ode"], color=colour, lw=1.2, label=f"ODE, t = {time:g}")
        ax.errorbar(
            group["plane"], group["mean"], yerr=group["sem"], fmt="o", ms=3, color=colour, capsize=2
        )
    ax.set_xlabel("plane k")
    ax.set_ylabel(r"density $\rho_k$ (fraction of plane capacity)")
    ax.set_title(f"KMC (points, L = {capacity}) vs master equation (lines)")
    ax.legend(fontsize=7)
    return ax


def scaling_axes(ax, summary: pd.DataFrame):
    """rms discrepancy between KMC mean and ODE (and ODE + 1/L correction) against L."""
    L = summary["capacity"].to_numpy(float)
    d = summary["rms_discrepancy"].to_numpy(float)
    ax.loglog(L, d, "o-", label="rms |KMC mean - ODE|")
    if "rms_discrepancy_corrected" in summary:
        ax.loglog(
            L, summary["rms_discrepancy_corrected"], "s-", label="rms |KMC mean - (ODE + corr.)|"
        )
    ax.loglog(L, d[0] * (L / L[0]) ** -0.5, "k--", lw=0.8, label=r"$\propto L^{-1/2}$")
    ax.loglog(L, d[0] * (L / L[0]) ** -1.0, "k:", lw=0.8, label=r"$\propto L^{-1}$")
    ax.set_xticks(L, [f"{c:g}" for c in L])
    ax.minorticks_off()
    ax.set_xlabel("plane capacity L (sites)")
    ax.set_ylabel("rms discrepancy (density)")
    ax.legend(fontsize=7)
    return ax


def _capacity_ticks(ax, capacities) -> None:
    capacities = np.unique(np.asarray(capacities, float))
    ax.set_xticks(capacities, [f"{c:g}" for c in capacities])
    ax.minorticks_off()


def bias_axes(ax, profiles: pd.DataFrame, n_planes: int = 3):
    """L (KMC mean - ODE) against L at the time of the largest predicted bias, for the planes
    where it is largest; lines: the theory L (ODE + correction - ODE), which tends to the
    correction eps as L grows."""
    top = profiles[profiles["capacity"] == profiles["capacity"].max()]
    time = float(top.loc[top["scaled_correction"].abs().idxmax(), "time"])
    at = profiles[profiles["time"] == time]
    top = at[at["capacity"] == at["capacity"].max()]
    planes = top.reindex(top["scaled_correction"].abs().sort_values().index)["plane"]
    for plane, colour in zip(planes.iloc[-n_planes:], ("C0", "C1", "C2"), strict=False):
        rows = at[at["plane"] == plane].sort_values("capacity")
        L = rows["capacity"].to_numpy(float)
        ax.errorbar(
            L, rows["scaled_bias"], yerr=rows["scaled_bias_sem"], fmt="o", color=colour, capsize=2
        )
        ax.plot(L, rows["scaled_correction"], "-", color=colour, label=f"plane {plane}: theory")
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set_xscale("log")
    _capacity_ticks(ax, at["capacity"])
    ax.set_xlabel("plane capacity L (sites)")
    ax.set_ylabel(r"$L\,(\langle\rho_k\rangle_{KMC} - \rho_k^{ODE})$")
    ax.set_title(f"1/L bias at t = {time:g}: KMC (points, 1 sem) vs theory (lines)")
    ax.legend(fontsize=7)
    return ax


def zscore_axes(ax, summary: pd.DataFrame):
    """Largest |z| over planes and times against L, for the ODE and the corrected mean."""
    L = summary["capacity"].to_numpy(float)
    ax.semilogx(L, summary["max_abs_z"], "o-", label="max |z| vs ODE")
    if "max_abs_z_corrected" in summary:
        ax.semilogx(L, summary["max_abs_z_corrected"], "s-", label="max |z| vs ODE + correction")
    if "max_abs_z_std" in summary:
        ax.semilogx(L, summary["max_abs_z_std"], "^-", label="max |z| of std vs linear noise")
    ax.axhline(3.0, color="k", ls="--", lw=0.8, label="3 standard errors")
    _capacity_ticks(ax, L)
    ax.set_xlabel("plane capacity L (sites)")
    ax.set_ylabel("largest |z| over planes and times")
    ax.legend(fontsize=7)
    return ax


def spread_axes(ax, profiles: pd.DataFrame):
    """sqrt(L) std of the replicas (points) against the linear-noise value (lines), last time."""
    last = profiles[profiles["time"] == profiles["time"].max()]
    colours = plt.cm.plasma(np.linspace(0, 0.8, last["capacity"].nunique()))
    for (capacity, group), colour in zip(last.groupby("capacity"), colours, strict=True):
        ax.plot(group["plane"], group["theory_scaled_std"], "-", color=colour, lw=1)
        ax.plot(
            group["plane"], group["scaled_std"], "o", ms=3, color=colour, label=f"L = {capacity}"
        )
    ax.set_xlabel("plane k")
    ax.set_ylabel(r"$\sqrt{L}\ \mathrm{std}(\rho_k)$")
    ax.set_title(f"spread at t = {last['time'].max():g}: replicas (points), linear noise (lines)")
    ax.legend(fontsize=7)
    return ax


def fluctuations_axes(ax, fluctuations: pd.DataFrame):
    """Stationary L Var and L Cov(k, k+1): exact law (lines), linear noise (black), KMC."""
    colours = plt.cm.plasma(np.linspace(0, 0.8, fluctuations["capacity"].nunique()))
    for (capacity, group), colour in zip(fluctuations.groupby("capacity"), colours, strict=True):
        for quantity, marker in (("var", "o"), ("neighbour_cov", "s")):
            rows = group[group["quantity"] == quantity]
            ax.plot(rows["plane"], rows["exact"], "-", color=colour, lw=1)
            ax.errorbar(
                rows["plane"], rows["kmc"], yerr=rows["kmc_se"], fmt=marker, ms=3,
                color=colour, capsize=2,
                label=f"KMC L = {capacity}, {'Var' if quantity == 'var' else 'Cov(k, k+1)'}",
            )  # fmt: skip
    first = fluctuations[fluctuations["capacity"] == fluctuations["capacity"].min()]
    for quantity in ("var", "neighbour_cov"):
        rows = first[first["quantity"] == quantity]
        ax.plot(rows["plane"], rows["linear_noise"], "k--", lw=1)
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_xlabel("plane k")
    ax.set_ylabel(r"$L\,\mathrm{Var}(\rho_k)$, $L\,\mathrm{Cov}(\rho_k, \rho_{k+1})$")
    ax.set_title("stationary: exact law (lines), linear noise (dashed), KMC")
    ax.legend(fontsize=6)
    return ax


def plot(outdir: Path) -> list[Path]:
    outdir = Path(outdir)
    profiles = pd.read_csv(outdir / "profiles.csv")
    summary = pd.read_csv(outdir / "summary.csv")
    fluctuations_file = outdir / "fluctuations.csv"
    fig, axes = plt.subplots(2, 3, figsize=(16, 8.5))
    profiles_axes(axes[0, 0], profiles, int(summary["capacity"].max()))
    scaling_axes(axes[0, 1], summary)
    if "scaled_bias" in profiles:
        bias_axes(axes[0, 2], profiles)
        spread_axes(axes[1, 1], profiles)
    zscore_axes(axes[1, 0], summary)
    if fluctuations_file.is_file():
        fluctuations_axes(axes[1, 2], pd.read_csv(fluctuations_file))
    else:
        axes[1, 2].set_axis_off()
    return save(fig, outdir / "kmc_vs_ode")
