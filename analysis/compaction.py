"""Figure of the compaction study: rho_0, bulk density, energy and F on log-time axes; taps."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from kinetic.fits import knight_law

from ._common import save

STYLE = {"fixed_x": ("C0", "fixed x"), "x_zero": ("C3", "x = 0"), "taps": ("C2", "taps")}


def curve_axes(ax, data: pd.DataFrame, observable: str, protocols, clock: str = "time"):
    """ODE lines and KMC points (error bars: one sem) of one observable against log time."""
    for protocol in protocols:
        colour, label = STYLE[protocol]
        ode = data[(data.protocol == protocol) & (data.solver == "ode")]
        kmc = data[(data.protocol == protocol) & (data.solver == "kmc")]
        ax.plot(ode[clock], ode[observable], color=colour, lw=1.5, label=f"ODE, {label}")
        if len(kmc):
            sem = kmc.get(f"{observable}_sem")
            ax.errorbar(
                kmc[clock],
                kmc[observable],
                yerr=sem,
                fmt="o",
                ms=3,
                color=colour,
                alpha=0.7,
                capsize=2,
                label=f"KMC, {label}",
            )
    ax.set_xscale("log")
    ax.legend(fontsize=7)
    return ax


def knight_overlay(ax, fits: pd.DataFrame, protocol: str, observable: str, t: np.ndarray):
    """Dashed Knight-law fit of the ODE curve over its fit window."""
    rows = fits[
        (fits.protocol == protocol)
        & (fits.solver == "ode")
        & (fits.observable == observable)
        & (fits.law == "knight")
    ]
    if rows.empty or not rows.converged.all():
        return ax
    p = dict(zip(rows.parameter, rows.value, strict=True))
    window = t[(t >= rows.t_min.iloc[0]) & (t <= rows.t_max.iloc[0])]
    ax.plot(
        window,
        knight_law(window, p["rho_inf"], p["drho"], p["B"], p["tau"]),
        "k--",
        lw=0.9,
        label="Knight fit (ODE)",
    )
    ax.legend(fontsize=7)
    return ax


def plot(outdir: Path) -> list[Path]:
    outdir = Path(outdir)
    data = pd.read_csv(outdir / "observables.csv")
    fits = pd.read_csv(outdir / "fits.csv")
    fig, axes = plt.subplots(2, 2, figsize=(11, 8))
    t = np.sort(data[data.protocol == "fixed_x"].time.unique())
    ax = curve_axes(axes[0, 0], data, "bottom_density", ("fixed_x", "x_zero"))
    knight_overlay(ax, fits, "fixed_x", "bottom_density", t)
    ax.set_xlabel("time t (attempts per grain)")
    ax.set_ylabel(r"bottom density $\rho_0$ (fraction of capacity)")
    ax = curve_axes(axes[0, 1], data, "bulk_density", ("fixed_x", "x_zero"))
    knight_overlay(ax, fits, "fixed_x", "bulk_density", t)
    ax.set_xlabel("time t (attempts per grain)")
    ax.set_ylabel(r"bulk density $M/(2\langle k\rangle+1)$")
    ax = curve_axes(axes[1, 0], data, "energy", ("fixed_x", "x_zero"))
    ax.set_xlabel("time t (attempts per grain)")
    ax.set_ylabel(r"energy $E=\sum_k k\rho_k$ (planes)")
    twin = ax.twinx()
    fixed = data[(data.protocol == "fixed_x") & (data.solver == "ode")]
    twin.plot(fixed.time, fixed.free_energy, color="k", lw=1, ls=":", label="F (ODE, fixed x)")
    twin.set_ylabel("Lyapunov functional F (dimensionless)")
    twin.legend(fontsize=7, loc="lower left")
    ax = curve_axes(axes[1, 1], data, "bulk_density", ("taps",), clock="tap")
    ax.set_xlabel("number of taps")
    ax.set_ylabel("bulk density at the end of each rest")
    return save(fig, outdir / "compaction")
