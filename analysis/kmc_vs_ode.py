"""Figure of the kmc_vs_ode study: profiles with error bars over the ODE, and the L scaling."""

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
    """rms discrepancy between KMC mean and ODE against L, with L^-1/2 and L^-1 guides."""
    L = summary["capacity"].to_numpy(float)
    d = summary["rms_discrepancy"].to_numpy(float)
    ax.loglog(L, d, "o-", label="rms |KMC mean - ODE|")
    ax.loglog(L, d[0] * (L / L[0]) ** -0.5, "k--", lw=0.8, label=r"$\propto L^{-1/2}$")
    ax.loglog(L, d[0] * (L / L[0]) ** -1.0, "k:", lw=0.8, label=r"$\propto L^{-1}$")
    ax.set_xticks(L, [f"{c:g}" for c in L])
    ax.minorticks_off()
    ax.set_xlabel("plane capacity L (sites)")
    ax.set_ylabel("rms discrepancy (density)")
    ax.legend(fontsize=8)
    return ax


def plot(outdir: Path) -> list[Path]:
    outdir = Path(outdir)
    profiles = pd.read_csv(outdir / "profiles.csv")
    summary = pd.read_csv(outdir / "summary.csv")
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4.2))
    profiles_axes(left, profiles, int(summary["capacity"].max()))
    scaling_axes(right, summary)
    return save(fig, outdir / "kmc_vs_ode")
