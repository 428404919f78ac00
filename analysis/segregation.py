"""Figure of the segregation study: profiles as in the paper's Fig. 1, the index in time, the
gravity map, and the small-x protocol over all decades (index, centres of mass, accelerated -
exact KMC)."""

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
    ax.set_title("(a) as in the paper's Fig. 1: big grains fill the dilute (upper) planes",
                 fontsize=10)  # fmt: skip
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


_LONG_SOLVERS = (  # source, label, colour, marker, filled
    ("kmc", "exact KMC", PALETTE[2], "o", False),
    ("kmc_accelerated", "accelerated KMC", PALETTE[4], "s", True),
)


def _long_label(name: str, reach: pd.DataFrame, source: str) -> str:
    row = reach[reach["solver"] == source].iloc[0]
    return f"{name}, L = {int(row['capacity'])}, {int(row['replicas'])} replicas (1 sem)"


def _budget_line(ax, reach: pd.DataFrame) -> None:
    """A dotted vertical line where the exact run stopped (its wall budget spent)."""
    exact = reach[reach["solver"] == "kmc"].iloc[0]
    if exact["time_reached"] < exact["time_requested"]:
        ax.axvline(exact["time_reached"], color=PALETTE[2], ls=":", lw=1.2,
                   label="exact KMC stopped (wall budget)")  # fmt: skip


def long_index_axes(ax, long: pd.DataFrame, reach: pd.DataFrame, summary: pd.DataFrame):
    """The small-x protocol's segregation index over all decades: ODE line, both KMC runs."""
    ode = long[long["source"] == "ode"]
    ax.semilogx(ode["time"], ode["segregation_index"], color="k", lw=1.4, label="master equation")
    for source, name, colour, marker, filled in _LONG_SOLVERS:
        run = long[long["source"] == source]
        ax.errorbar(run["time"], run["segregation_index"], yerr=run["segregation_index_sem"],
                    fmt=marker, ms=3.5, color=colour, mfc=colour if filled else "white",
                    capsize=2, label=_long_label(name, reach, source))  # fmt: skip
    value = float(summary["long_stationary_index"].iloc[0])
    ax.axhline(value, color="grey", ls="--", lw=1, label=f"stationary: {value:.3f}")
    finite = float(summary["long_linear_noise_segregation_index"].iloc[0])
    capacity = int(summary["long_capacity"].iloc[0])
    ax.axhline(finite, color="grey", ls=":", lw=1.2,
               label=f"stationary at L = {capacity} (linear noise): {finite:.3f}")  # fmt: skip
    _budget_line(ax, reach)
    x = float(summary["long_x"].iloc[0])
    ax.set_xlabel(TIME)
    ax.set_ylabel("segregation index")
    ax.set_title(f"(d) small x = {x:g}: the segregation index over all decades", fontsize=10)
    ax.legend(fontsize=7, loc="upper left")
    return ax


def long_centre_axes(ax, long: pd.DataFrame, reach: pd.DataFrame, summary: pd.DataFrame):
    """Both species' centres of mass over all decades: ODE lines, both KMC runs, and the
    stationary value at the KMC's L (linear noise) dotted."""
    ode = long[long["source"] == "ode"]
    for column, colour in (("centre_big", PALETTE[1]), ("centre_small", PALETTE[0])):
        ax.axhline(float(summary[f"long_linear_noise_{column}"].iloc[0]), color=colour,
                   ls=":", lw=1.2)  # fmt: skip
    for column, species, colour in (("centre_big", "big", PALETTE[1]),
                                    ("centre_small", "small", PALETTE[0])):  # fmt: skip
        ax.semilogx(ode["time"], ode[column], color=colour, lw=1.4,
                    label=f"{species} grains, master equation")  # fmt: skip
        for source, name, _, marker, filled in _LONG_SOLVERS:
            run = long[long["source"] == source]
            ax.errorbar(run["time"], run[column], yerr=run[f"{column}_sem"], fmt=marker, ms=3.5,
                        color=colour, mfc=colour if filled else "white", capsize=2,
                        label=f"{species} grains, {name} (1 sem)")  # fmt: skip
    _budget_line(ax, reach)
    ax.set_xlabel(TIME)
    ax.set_ylabel(r"centre of mass $\langle k\rangle_i = \sum_k k\,\rho^i_k / M_i$ (planes)")
    ax.set_title("(e) big grains rise, small grains sink (dotted: stationary at the KMC's L)",
                 fontsize=10)  # fmt: skip
    ax.legend(fontsize=7, loc="center left")
    return ax


def scaling_error_axes(ax, error: pd.DataFrame, capacity: int):
    """Accelerated - exact KMC where both reached, per observable, with 1/L for scale."""
    styles = {"segregation_index": ("segregation index", "k", "o"),
              "centre_small": ("centre of mass, small", PALETTE[0], "s"),
              "centre_big": ("centre of mass, big", PALETTE[1], "^")}  # fmt: skip
    for i, (key, (name, colour, marker)) in enumerate(styles.items()):
        rows = error[error["observable"] == key]
        shift = 1.0 + 0.06 * (i - 1)  # side by side, not on top of each other
        ax.errorbar(rows["time"] * shift, rows["difference"], yerr=rows["sem"], fmt=marker,
                    ms=3.5, color=colour, capsize=2, label=name)  # fmt: skip
    ax.axhline(0.0, color="grey", lw=1)
    for sign in (1, -1):
        ax.axhline(
            sign / capacity,
            color="grey",
            ls="--",
            lw=1,
            label=f"$\\pm 1/L$ = $\\pm${1 / capacity:.3g}" if sign > 0 else None,
        )
    ax.set_xscale("log")
    ax.set_xlabel(TIME)
    ax.set_ylabel("accelerated - exact KMC (index; planes)")
    ax.set_title("(f) error of bond scaling where both KMC runs reach (1 sem)", fontsize=10)
    ax.legend(fontsize=7, loc="best")
    return ax


def plot(outdir: Path) -> list[Path]:
    outdir = Path(outdir)
    profiles = pd.read_csv(outdir / "profiles.csv")
    series = pd.read_csv(outdir / "segregation_time.csv")
    grid = pd.read_csv(outdir / "gravity_grid.csv")
    summary = pd.read_csv(outdir / "summary.csv")
    long = pd.read_csv(outdir / "long_time.csv")
    reach = pd.read_csv(outdir / "kmc_reach.csv")
    error = pd.read_csv(outdir / "scaling_error.csv")
    fig, axes = plt.subplots(2, 3, figsize=(17, 10.0))
    profile_axes(axes[0, 0], profiles)
    index_time_axes(axes[0, 1], series, summary)
    gravity_grid_axes(axes[0, 2], grid)
    long_index_axes(axes[1, 0], long, reach, summary)
    long_centre_axes(axes[1, 1], long, reach, summary)
    scaling_error_axes(axes[1, 2], error, int(summary["long_capacity"].iloc[0]))
    return save(fig, outdir / "segregation")
