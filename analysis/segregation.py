"""Figure of the segregation study: the paper's Fig. 1, the index in time, the gravity map."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.colors import TwoSlopeNorm

from ._common import DENSITY, PALETTE, TIME, save

_SPECIES = (("rho_big", "big", PALETTE[1]), ("rho_small", "small", PALETTE[0]))


def profile_axes(ax, profiles: pd.DataFrame):
    """rho^b_k, rho^s_k against rho_k: exact stationary solution (lines), ODE (+), KMC (points)."""
    curve = profiles[profiles["source"] == "solution"]
    stationary = profiles[profiles["source"] == "stationary"]
    ode = profiles[profiles["source"] == "ode"]
    kmc = profiles[(profiles["source"] == "kmc") & (profiles["rho_total"] > 0)]
    for column, name, colour in _SPECIES:
        symbol = r"\rho^b_k" if name == "big" else r"\rho^s_k"
        if len(curve):
            ax.plot(
                curve["rho_total"],
                curve[column],
                color=colour,
                lw=1.4,
                label=f"${symbol}$ ({name} grains), exact stationary solution",
            )
        else:
            ax.plot(
                stationary["rho_total"],
                stationary[column],
                color=colour,
                lw=1.4,
                label=f"${symbol}$ ({name} grains), exact stationary profile",
            )
        ax.plot(
            ode["rho_total"],
            ode[column],
            "+",
            color=colour,
            ms=7,
            mew=1.0,
            label=f"{name} grains, master equation at long t",
        )
        ax.errorbar(
            kmc["rho_total"],
            kmc[column],
            xerr=kmc["rho_total_sem"],
            yerr=kmc[f"{column}_sem"],
            fmt="o",
            ms=3,
            color=colour,
            mfc="white",
            capsize=1.5,
            elinewidth=0.8,
            label=f"{name} grains, KMC ensemble (1 sem)",
        )
    ax.set_xlabel(r"total density $\rho_k = \rho^s_k + \alpha\,\rho^b_k$ " + DENSITY)
    ax.set_ylabel(f"species density {DENSITY}")
    ax.set_title("(a) the paper's Fig. 1: big grains fill the dilute (upper) planes", fontsize=10)
    ax.set_xlim(0, None)
    ax.set_ylim(0, None)
    ax.annotate(
        "",
        xy=(0.97, 0.04),
        xytext=(0.55, 0.04),
        xycoords="axes fraction",
        arrowprops={"arrowstyle": "->", "color": "grey"},
    )
    ax.text(
        0.76,
        0.055,
        "towards the bottom plane",
        transform=ax.transAxes,
        ha="center",
        fontsize=7,
        color="grey",
    )
    ax.legend(fontsize=7, loc="upper left")
    return ax


def index_time_axes(ax, series: pd.DataFrame, summary: pd.DataFrame):
    """Segregation index against time: ODE line, KMC points, stationary value dashed."""
    ode = series[series["source"] == "ode"]
    kmc = series[series["source"] == "kmc"]
    ax.semilogx(ode["time"], ode["segregation_index"], color="k", lw=1.4, label="master equation")
    ax.errorbar(
        kmc["time"],
        kmc["segregation_index"],
        yerr=kmc["sem"],
        fmt="o",
        ms=3.5,
        color=PALETTE[2],
        capsize=2,
        label=f"KMC, L = {int(summary['kmc_capacity'].iloc[0])}, "
        f"{int(summary['kmc_replicas'].iloc[0])} replicas (1 sem)",
    )
    value = float(summary["stationary_index"].iloc[0])
    ax.axhline(value, color="grey", ls="--", lw=1, label=f"stationary: {value:.3f}")
    ax.set_xlabel(TIME)
    ax.set_ylabel(
        r"segregation index $(\langle k\rangle_b-\langle k\rangle_s)"
        r"/(\langle k\rangle_b+\langle k\rangle_s+1)$"
    )
    ax.set_title("(b) from a mixed start to the segregated state", fontsize=10)
    ax.legend(fontsize=7, loc="upper left")
    return ax


def gravity_grid_axes(ax, grid: pd.DataFrame):
    """Stationary index over (x_small, x_big) as a heat map with its zero contour."""
    table = grid.pivot(index="x_big", columns="x_small", values="segregation_index")
    xs, ys, values = table.columns.to_numpy(), table.index.to_numpy(), table.to_numpy()
    bound = max(float(np.nanmax(np.abs(values))), 1e-6)
    mesh = ax.pcolormesh(
        xs, ys, values, shading="nearest", cmap="RdBu_r", norm=TwoSlopeNorm(0.0, -bound, bound)
    )
    if min(values.shape) >= 2 and np.nanmin(values) < 0 < np.nanmax(values):
        ax.contour(xs, ys, values, levels=[0.0], colors="k", linewidths=1.5)
    low, high = min(xs.min(), ys.min()), max(xs.max(), ys.max())
    ax.plot([low, high], [low, high], "k:", lw=1, label=r"$x_b = x_s$")
    if values.size <= 100:
        for j, y in enumerate(ys):
            for i, x in enumerate(xs):
                ax.text(x, y, f"{values[j, i]:.2f}", ha="center", va="center", fontsize=7,
                        color="white" if abs(values[j, i]) > 0.6 * bound else "black")  # fmt: skip
    ax.figure.colorbar(mesh, ax=ax, label="stationary segregation index (> 0: big on top)")
    ax.set_xlabel(r"gravity ratio of small grains $x_s = p_{up}/p_{down}$")
    ax.set_ylabel(r"gravity ratio of big grains $x_b = p_{up}/p_{down}$")
    ax.set_title("(c) big grains on top (red) or at the bottom (blue); black: index = 0",
                 fontsize=10)  # fmt: skip
    ax.legend(fontsize=7, loc="lower right")
    return ax


def plot(outdir: Path) -> list[Path]:
    outdir = Path(outdir)
    profiles = pd.read_csv(outdir / "profiles.csv")
    series = pd.read_csv(outdir / "segregation_time.csv")
    grid = pd.read_csv(outdir / "gravity_grid.csv")
    summary = pd.read_csv(outdir / "summary.csv")
    fig, (left, middle, right) = plt.subplots(1, 3, figsize=(17, 5.0))
    profile_axes(left, profiles)
    index_time_axes(middle, series, summary)
    gravity_grid_axes(right, grid)
    return save(fig, outdir / "segregation")
