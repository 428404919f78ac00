"""Figures of the sweep study: final observables across the grid, and their time series."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from ._common import save

_FIXED = {"time", "observable", "species", "kmc", "kmc_sem", "ode", "z", "replicas"}


def final_axes(ax, summary: pd.DataFrame, observable: str, species: str = "all"):
    """The observable at the last time against the first swept key: KMC +- sem over the ODE,
    one colour per combination of the other swept keys."""
    keys = [c for c in summary.columns if c not in _FIXED]
    data = summary[(summary["observable"] == observable) & (summary["species"] == species)]
    data = data[data["time"] == data["time"].max()]
    if not keys:
        ax.errorbar([0], data["kmc"], yerr=data["kmc_sem"], fmt="o", label="KMC")
        ax.plot([0], data["ode"], "k_", ms=20, label="ODE")
        ax.set_xlabel("single point")
    else:
        first, rest = keys[0], keys[1:]
        groups = data.groupby(rest) if rest else [((), data)]
        colours = plt.cm.viridis(np.linspace(0, 0.9, max(1, len(groups))))
        for (label, group), colour in zip(groups, colours, strict=False):
            group = group.sort_values(first)
            text = ", ".join(f"{k} = {v}" for k, v in zip(rest, np.atleast_1d(label), strict=False))
            ax.plot(group[first], group["ode"], "-", color=colour, lw=1.0)
            ax.errorbar(group[first], group["kmc"], yerr=group["kmc_sem"], fmt="o", ms=4,
                        color=colour, capsize=2, label=text or "KMC")  # fmt: skip
        ax.set_xlabel(first)
    name = observable.replace("_", " ") + ("" if species == "all" else f" ({species})")
    ax.set_ylabel(name)
    ax.set_title(f"{name} at t = {data['time'].max():g}: KMC (points) vs ODE (lines)")
    ax.legend(fontsize=7)
    return ax


def series_axes(ax, summary: pd.DataFrame, observable: str = "bulk_density"):
    """The observable against time at every point (KMC points, ODE lines)."""
    keys = [c for c in summary.columns if c not in _FIXED]
    data = summary[(summary["observable"] == observable) & (summary["species"] == "all")]
    groups = data.groupby(keys) if keys else [((), data)]
    colours = plt.cm.plasma(np.linspace(0, 0.9, max(1, len(groups))))
    for (label, group), colour in zip(groups, colours, strict=False):
        text = ", ".join(f"{k} = {v}" for k, v in zip(keys, np.atleast_1d(label), strict=False))
        ax.plot(group["time"], group["ode"], "-", color=colour, lw=1.0)
        ax.errorbar(group["time"], group["kmc"], yerr=group["kmc_sem"], fmt="o", ms=3,
                    color=colour, capsize=2, label=text)  # fmt: skip
    ax.set_xscale("log")
    ax.set_xlabel("time t")
    ax.set_ylabel(observable.replace("_", " "))
    ax.legend(fontsize=6)
    return ax


def plot(outdir: Path) -> list[Path]:
    outdir = Path(outdir)
    summary = pd.read_csv(outdir / "summary.csv")
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4.2))
    final_axes(left, summary, "bulk_density")
    series_axes(right, summary, "bulk_density")
    return save(fig, outdir / "sweep")
