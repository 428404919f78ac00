"""Figure of the continuum study: profiles collapsing on the PDE, F(tau), O(eps^2) convergence."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from ._common import DENSITY, MARKERS, legend, ordered_colours, power_law_guides, save, value_ticks


def _eps_styles(eps_values):
    colours = ordered_colours(len(eps_values))
    return {e: (colours[i], MARKERS[i % len(MARKERS)]) for i, e in enumerate(eps_values)}


def profiles_axes(ax, profiles: pd.DataFrame):
    """PDE u(X, tau) (lines, one colour per tau) and discrete rho_k at X = eps (k + 1/2)."""
    eps_values = sorted(profiles["eps"].unique(), reverse=True)
    fine = profiles[profiles["eps"] == eps_values[-1]]
    taus = sorted(profiles["tau"].unique())
    colours = ordered_colours(len(taus), "viridis", 0.75)
    markers = {e: MARKERS[i % len(MARKERS)] for i, e in enumerate(eps_values)}
    for tau, colour in zip(taus, colours, strict=False):
        line = fine[fine["tau"] == tau]
        ax.plot(
            line["X"], line["u_pde"], "-", color=colour, lw=1.3, label=rf"PDE, $\tau$ = {tau:g}"
        )
        for eps in eps_values[:3]:
            pts = profiles[(profiles["tau"] == tau) & (profiles["eps"] == eps)]
            ax.plot(pts["X"], pts["u_discrete"], markers[eps], color=colour, ms=3.5, mfc="none")
    for eps in eps_values[:3]:
        ax.plot([], [], markers[eps], color="k", mfc="none", ms=4,
                label=rf"master eq., $\epsilon$ = {eps:g}")  # fmt: skip
    ax.set_xlabel(r"height $X = \epsilon (k + 1/2)$ (column height units)")
    ax.set_ylabel(f"density $u$ {DENSITY}")
    ax.set_title("(a) master-equation profiles (markers) collapse on the PDE (lines)")
    legend(ax)
    return ax


def scaled_error_axes(ax, profiles: pd.DataFrame):
    """(u_discrete - u_pde) / eps^2 at one tau: the curves coincide at second order."""
    taus = sorted(t for t in profiles["tau"].unique() if t > 0)
    tau = taus[len(taus) // 2]
    eps_values = sorted(profiles["eps"].unique(), reverse=True)
    styles = _eps_styles(eps_values)
    for eps in eps_values:
        pts = profiles[(profiles["tau"] == tau) & (profiles["eps"] == eps)]
        colour, marker = styles[eps]
        ax.plot(pts["X"], (pts["u_discrete"] - pts["u_pde"]) / eps**2, "-", marker=marker,
                ms=3, color=colour, lw=0.8, markevery=max(1, len(pts) // 25),
                label=rf"$\epsilon$ = {eps:g}")  # fmt: skip
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_xlabel(r"height $X$ (column height units)")
    ax.set_ylabel(r"$(\rho_k - u(X_k, \tau)) / \epsilon^2$ (density / spacing$^2$)")
    ax.set_title(rf"(b) error scaled by $\epsilon^2$ at $\tau$ = {tau:g}: one curve, second order")
    legend(ax)
    return ax


def free_energy_axes(ax, energy: pd.DataFrame):
    """F(tau): the mapped discrete Lyapunov functional per eps and the PDE's F[u]."""
    master = energy[energy["solver"] == "master"]
    eps_values = sorted(master["eps"].unique(), reverse=True)
    styles = _eps_styles(eps_values)
    pde = energy[(energy["solver"] == "pde") & (energy["tau"] > 0)]
    ax.plot(pde["tau"], pde["F"], "k-", lw=2.0, label=r"PDE $F[u]$")
    for eps in eps_values:
        data = master[(master["eps"] == eps) & (master["tau"] > 0)]
        colour, marker = styles[eps]
        ax.plot(data["tau"], data["F"], "--", marker=marker, ms=3, color=colour, lw=0.8,
                markevery=3, label=rf"master, $\epsilon$ = {eps:g}")  # fmt: skip
    ax.set_xscale("log")
    ax.set_xlabel(r"continuum time $\tau = \epsilon^2 t / 2$ ($t$ in move attempts per grain)")
    ax.set_ylabel(r"free energy $F$ ($\epsilon F_K + \gamma\epsilon M/2$ for the master eq.)")
    ax.set_title(r"(c) the free energy $F(\tau)$ never increases; master eq. $\to$ PDE")
    legend(ax)
    return ax


def convergence_axes(ax, convergence: pd.DataFrame):
    """max |rho_k - u| and max |F_mapped - F| against eps, with the fitted log-log slopes."""
    eps = convergence["eps"].to_numpy(float)
    for column, slope_col, marker, label in (
        ("max_error", "slope", "o", "profiles: max $|\\rho_k - u(X_k)|$"),
        ("f_error", "f_slope", "s", "free energy: max $|F_{mapped} - F|$"),
    ):
        err = convergence[column].to_numpy(float)
        slope = float(convergence[slope_col].iloc[0])
        line = ax.loglog(eps, err, marker + "-", label=f"{label}, slope {slope:.2f}")[0]
        power, log_prefactor = np.polyfit(np.log(eps), np.log(err), 1)
        ax.loglog(eps, np.exp(log_prefactor) * eps**power, ":", color=line.get_color(), lw=1.2)
    power_law_guides(ax, eps, float(convergence["max_error"].iloc[0]), (2.0,), r"\epsilon")
    value_ticks(ax, eps)
    ax.set_xlabel(r"plane spacing $\epsilon$ (column height / number of planes)")
    ax.set_ylabel("largest error (density; free energy)")
    ax.set_title(r"(d) master equation $\to$ PDE at second order in $\epsilon$")
    legend(ax)
    return ax


def plot(outdir: Path) -> list[Path]:
    outdir = Path(outdir)
    profiles = pd.read_csv(outdir / "profiles.csv")
    energy = pd.read_csv(outdir / "free_energy.csv")
    convergence = pd.read_csv(outdir / "convergence.csv")
    fig, axes = plt.subplots(2, 2, figsize=(12, 9))
    profiles_axes(axes[0, 0], profiles)
    scaled_error_axes(axes[0, 1], profiles)
    free_energy_axes(axes[1, 0], energy)
    convergence_axes(axes[1, 1], convergence)
    return save(fig, outdir / "continuum")
