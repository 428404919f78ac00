"""Figures of the stationary study.

``stationary.png``: profiles (linear and log axes) and the tail ratio against x.
``stationary_paper_fig1.png``: the paper's Fig. 1, the bidisperse stationary state at the
paper's numbers: rho^b_k and rho^s_k against rho_k with paper Eq. (12), and the same against
the height k.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from ._common import DENSITY, GRAVITY, PALETTE, legend, ordered_colours, save, truncated_cmap


def profiles_axes(ax, profiles: pd.DataFrame, *, log: bool = False, max_plane: float | None = None):
    """Exact profiles (lines), deep / tail asymptotics (dashed / dotted) and the step."""
    groups = list(profiles.groupby("x", sort=False))
    groups.sort(key=lambda item: -item[0])
    for (x, group), colour in zip(groups, ordered_colours(len(groups)), strict=True):
        k = group["plane"].to_numpy()
        exact = group["exact"].to_numpy()
        if log:
            exact = np.where(exact > 0, exact, np.nan)
        ax.plot(k, exact, "-", color=colour, lw=1.4, label=f"x = {x:.3g}")
        ax.plot(k, group["deep_asymptotic"], "--", color=colour, lw=0.9)
        ax.plot(k, group["tail_asymptotic"], ":", color=colour, lw=1.2)
    first = groups[0][1]
    ax.step(first["plane"], first["step"], where="mid", color="0.6", lw=3.0, zorder=0,
            label=r"step $\theta(M-k)$ (the limit x -> 0)")  # fmt: skip
    ax.plot([], [], "k--", lw=0.9, label=r"dense planes: $1-\alpha/((M^*-k)\log(1/x))$")
    ax.plot([], [], "k:", lw=1.2, label=r"dilute tail: $D_0 e^{-\alpha} e^{(M^*-k)\log(1/x)}$")
    ax.set_xlabel("plane k (0 = bottom)")
    ax.set_ylabel(rf"density $\rho_k$ {DENSITY}")
    if log:
        ax.set_yscale("log")
        ax.set_ylim(1e-20, 3.0)
        ax.set_title("(b) the same profiles on a log density axis")
    else:
        ax.set_ylim(-0.02, 1.05)
        ax.set_title(
            f"(a) exact stationary profiles at mass M = {first['step'].sum():g} planes"
            "\nand their asymptotic forms, $M^* = \\log\\phi(\\rho_0)/\\log(1/x)$"
        )
        legend(ax, loc="upper right")
    if max_plane is not None:
        ax.set_xlim(0, max_plane)
    return ax


def ratio_axes(ax, ratios: pd.DataFrame):
    """rho_{k+1}/rho_k on the lowest tail plane (rho_k <= tail density) against x."""
    ref = ratios[ratios["reference"]].sort_values("x")
    ax.loglog(
        ref["x"],
        ref["ratio"],
        "o",
        ms=4,
        color="#0072B2",
        label=r"exact $\rho_{k+1}/\rho_k$, lowest tail plane",
    )
    grid = np.geomspace(ref["x"].min(), ref["x"].max(), 50)
    ax.loglog(grid, grid, "k--", lw=0.8, label=r"$x$")
    ax.set_xlabel(GRAVITY)
    ax.set_ylabel(r"tail ratio $\rho_{k+1}/\rho_k$ (dimensionless)")
    worst = float((ref["ratio_over_x"] - 1.0).abs().max())
    ax.set_title(
        rf"(c) tail ratio $\to x$; largest $|\rho_{{k+1}}/(x\rho_k) - 1|$ = {worst:.1e}",
        fontsize=10,
    )
    legend(ax, fontsize=8)
    return ax


def deviation_axes(ax, ratios: pd.DataFrame):
    """|ratio/x - 1| on every tail plane against rho_k, with the first-order prediction."""
    data = ratios[(ratios["density"] >= 1e-20) & (ratios["ratio_over_x"] != 1.0)]
    dev = (data["ratio_over_x"] - 1.0).abs()
    points = ax.scatter(data["density"], dev, c=np.log10(data["x"]), s=6, cmap=truncated_cmap())
    ax.plot(data["density"], data["first_order"].abs(), "k+", ms=3, mew=0.5,
            label=r"first order $(1+\alpha)(\rho_k-\rho_{k+1})$")  # fmt: skip
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(rf"tail density $\rho_k$ {DENSITY}")
    ax.set_ylabel(r"$|\rho_{k+1}/(x\rho_k) - 1|$")
    ax.set_ylim(1e-17, 1e-1)
    ax.set_title(
        r"(d) approach of the tail ratio to x (floor $\sim 10^{-14}$: round-off)", fontsize=10
    )
    ax.figure.colorbar(points, ax=ax, label=r"$\log_{10} x$ (gravity ratio)")
    legend(ax, fontsize=8, loc="upper left")
    return ax


def paper_figure_axes(ax, frame: pd.DataFrame, summary: pd.Series):
    """The paper's Fig. 1: rho^b_k and rho^s_k against rho_k, planes on paper Eq. (12)."""
    planes = frame[(frame["source"] == "stationary") & (frame["rho_total"] > 1e-6)]
    ax.plot(planes["rho_total"], planes["rho_small"], "o", ms=3.5, mfc="none", color=PALETTE[0],
            label=r"small $\rho^s_k$, stationary planes")  # fmt: skip
    ax.plot(planes["rho_total"], planes["rho_big"], "s", ms=3.5, mfc="none", color=PALETTE[1],
            label=r"big $\rho^b_k$, stationary planes")  # fmt: skip
    for source, style, what in (
        ("eq12_h0_eq13", "-", f"h0 = {summary['h0_eq13']:.0f} (paper Eq. (13))"),
        ("eq12_h0_caption", "--", f"h0 = {summary['h0_caption']:.0f} (the paper's text)"),
    ):
        curve = frame[frame["source"] == source]
        ax.plot(curve["rho_total"], curve["rho_small"], style, color=PALETTE[0], lw=1.0)
        ax.plot(curve["rho_total"], curve["rho_big"], style, color=PALETTE[1], lw=1.0)
        ax.plot([], [], "k", ls=style, lw=1.0, label=f"paper Eq. (12), {what}")
    ax.set_xlabel(rf"total density $\rho_k = \rho^s_k + \alpha\rho^b_k$ {DENSITY}")
    ax.set_ylabel("grains per site of each species")
    ax.set_title(
        f"(a) the paper's Fig. 1: x = {summary['x']:g}, alpha = {summary['alpha']:g}, "
        f"$\\rho_0$ = {summary['rho_0']:.2f},\n"
        f"$\\rho^b_0/\\rho^s_0$ = {summary['bottom_ratio']:.2g}: big grains on the dilute "
        "(top) planes",
        fontsize=10,
    )
    legend(ax, loc="upper left")
    return ax


def paper_profile_axes(ax, frame: pd.DataFrame, summary: pd.Series):
    """The same stationary state against the height: small grains low, big grains on top."""
    planes = frame[frame["source"] == "stationary"]
    k = planes["plane"].to_numpy()
    alpha = float(summary["alpha"])
    ax.plot(k, planes["rho_total"], "k-", lw=1.4, label=r"total $\rho_k$")
    ax.plot(k, planes["rho_small"], "-", color=PALETTE[0], lw=1.2, label=r"small $\rho^s_k$")
    ax.plot(k, alpha * planes["rho_big"], "--", color=PALETTE[1], lw=1.2,
            label=r"big, volume $\alpha\rho^b_k$")  # fmt: skip
    for centre, colour, name in (
        (summary["centre_small"], PALETTE[0], "small"),
        (summary["centre_big"], PALETTE[1], "big"),
    ):
        ax.axvline(centre, color=colour, ls=":", lw=1.0, label=f"centre of mass, {name}")
    ax.set_xlim(0, float(k[planes["rho_total"] > 1e-4].max()) + 1)
    ax.set_xlabel("plane k (0 = bottom)")
    ax.set_ylabel(f"occupied volume {DENSITY}")
    ax.set_title(
        f"(b) the same against height; masses {summary['m_small']:.1f} (small) and\n"
        f"{summary['m_big']:.1f} (big) planes' worth of grains",
        fontsize=10,
    )
    legend(ax, loc="upper right")
    return ax


def plot(outdir: Path) -> list[Path]:
    outdir = Path(outdir)
    profiles = pd.read_csv(outdir / "profiles.csv")
    ratios = pd.read_csv(outdir / "tail_ratio.csv")
    mass = float(profiles.groupby("x")["step"].sum().iloc[0])
    fig, axes = plt.subplots(2, 2, figsize=(12, 9))
    profiles_axes(axes[0, 0], profiles, max_plane=3 * mass)
    profiles_axes(axes[0, 1], profiles, log=True, max_plane=3 * mass)
    ratio_axes(axes[1, 0], ratios)
    deviation_axes(axes[1, 1], ratios)
    paths = save(fig, outdir / "stationary")
    figure_file = outdir / "paper_figure.csv"
    if figure_file.is_file():
        frame = pd.read_csv(figure_file)
        summary = pd.read_csv(outdir / "paper_figure_summary.csv").iloc[0]
        fig, axes = plt.subplots(1, 2, figsize=(12, 5))
        paper_figure_axes(axes[0], frame, summary)
        paper_profile_axes(axes[1], frame, summary)
        paths += save(fig, outdir / "stationary_paper_fig1")
    return paths
