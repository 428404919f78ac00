"""Figure of the sweep study: KMC ensembles against the master equation over the grid.

Panels: (a) the z-score of the final bulk density, (KMC mean - master equation) / sem, over the
grid (a heat map for two swept keys, a line for one); (b) the z-scores of every plane and time
at each grid point, with the +-2 lines; (c) the final bulk density against the first swept key
(KMC points with one-sem error bars, master-equation lines); (d) the bulk density in time at
every point.  Swept config keys are named in words (``KEY_WORDS``).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.colors import TwoSlopeNorm

from ._common import DENSITY, TIME, legend, ordered_colours, save

_FIXED = {"time", "observable", "species", "kmc", "kmc_sem", "ode", "z", "replicas"}

KEY_WORDS = {
    "model.x": r"gravity ratio $x = p_{up}/p_{down}$",
    "model.x_big": r"gravity ratio of big grains $x_b$",
    "model.alpha": r"frustration $\alpha$",
    "model.d0": r"mobility prefactor $D_0$",
    "model.n_planes": "number of planes K",
    "kmc.capacity": "plane capacity L (sites per plane)",
    "initial.density": "initial density (occupied fraction)",
    "initial.fill": "initially filled fraction of the column",
}
SHORT_WORDS = {
    "model.x": "x",
    "model.x_big": r"$x_b$",
    "model.alpha": r"$\alpha$",
    "model.d0": r"$D_0$",
    "model.n_planes": "K",
    "kmc.capacity": "L",
}
OBSERVABLE_WORDS = {
    "bulk_density": rf"bulk density $M/(2\langle k\rangle+1)$ {DENSITY}",
    "centre_of_mass": r"centre of mass $\langle k\rangle$ (planes)",
    "segregation_index": "segregation index",
}


def key_words(key: str) -> str:
    """A swept config key in words, e.g. ``model.x`` -> gravity ratio x = p_up/p_down."""
    return KEY_WORDS.get(key, key.rsplit(".", 1)[-1].replace("_", " "))


def _short(key: str) -> str:
    return SHORT_WORDS.get(key, key.rsplit(".", 1)[-1].replace("_", " "))


def swept_keys(summary: pd.DataFrame) -> list[str]:
    """The swept config keys: the columns that are not observables or statistics."""
    return [c for c in summary.columns if c not in _FIXED]


def _point_label(keys, values) -> str:
    return ", ".join(f"{_short(k)} = {v:g}" if isinstance(v, float) else f"{_short(k)} = {v}"
                     for k, v in zip(keys, values, strict=True))  # fmt: skip


def _final(summary: pd.DataFrame, observable: str, species: str = "all") -> pd.DataFrame:
    data = summary[(summary["observable"] == observable) & (summary["species"] == species)]
    return data[data["time"] == data["time"].max()]


def z_grid_axes(ax, summary: pd.DataFrame, observable: str = "bulk_density"):
    """z of the observable at the last time over the grid: heat map (two keys) or line."""
    keys = swept_keys(summary)
    data = _final(summary, observable)
    name = observable.replace("_", " ")
    title = f"(a) z-score of the final {name}, (KMC - master eq.) / sem"
    if len(keys) >= 2:
        first, second = keys[0], keys[1]
        table = data.groupby([second, first])["z"].agg(_signed_largest)
        table = table.unstack(first)  # fmt: skip
        values = table.to_numpy(float)
        bound = max(3.0, float(np.nanmax(np.abs(values), initial=0.0)))
        mesh = ax.imshow(values, origin="lower", cmap="RdBu_r", aspect="auto",
                         norm=TwoSlopeNorm(0.0, -bound, bound))  # fmt: skip
        for (j, i), z in np.ndenumerate(values):
            ax.text(i, j, f"{z:+.1f}", ha="center", va="center", fontsize=9,
                    color="white" if abs(z) > 0.6 * bound else "black")  # fmt: skip
        ax.set_xticks(range(table.shape[1]), [f"{v:g}" for v in table.columns])
        ax.set_yticks(range(table.shape[0]), [f"{v:g}" for v in table.index])
        ax.set_xlabel(key_words(first))
        ax.set_ylabel(key_words(second))
        label = "z (|z| < 2: agreement)"
        if len(keys) > 2:
            label += "; largest |z| over " + ", ".join(_short(k) for k in keys[2:])
        ax.figure.colorbar(mesh, ax=ax, label=label)
    else:
        x = data[keys[0]].to_numpy(float) if keys else np.zeros(len(data))
        ax.plot(x, data["z"], "o-", color="#0072B2", label="z of the final value")
        ax.axhspan(-2.0, 2.0, color="0.88", zorder=0, label="|z| < 2")
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_xlabel(key_words(keys[0]) if keys else "single point")
        ax.set_ylabel("z = (KMC mean - master equation) / sem")
        legend(ax)
    ax.set_title(title, fontsize=10)
    return ax


def _signed_largest(z: pd.Series) -> float:
    """The z of largest magnitude, with its sign; NaN if every z is (too few replicas)."""
    z = z.dropna()
    return float(z.iloc[z.abs().argmax()]) if len(z) else np.nan


def plane_z_axes(ax, outdir: Path, keys: list[str]):
    """The z-scores of every plane (sem > 0) and time at each point (points/<slug>.csv)."""
    points = pd.read_csv(outdir / "points.csv")
    labels = []
    for i, row in points.iterrows():
        frame = pd.read_csv(outdir / "points" / f"{row['slug']}.csv")
        z = frame.loc[(frame["sem"] > 0) & frame["z"].notna(), "z"].to_numpy(float)
        spread = np.linspace(-0.3, 0.3, z.size) if z.size > 1 else np.zeros(z.size)
        ax.plot(i + spread, z, "o", ms=2.5, mfc="none", color="#0072B2", alpha=0.7)
        rms = float(np.sqrt(np.mean(z**2))) if z.size else np.nan
        ax.plot([i - 0.35, i + 0.35], [rms, rms], color="#D55E00", lw=2)
        labels.append(_point_label(keys, [row[k] for k in keys]).replace(", ", "\n"))
    ax.plot([], [], "o", ms=3, mfc="none", color="#0072B2", label="one plane at one time")
    ax.plot([], [], color="#D55E00", lw=2, label="rms z of the point (expected about 1)")
    for level in (-2.0, 2.0):
        ax.axhline(level, color="k", ls="--", lw=0.8)
    ax.plot([], [], "k--", lw=0.8, label="z = -2, +2")
    ax.set_xticks(range(len(labels)), labels, fontsize=8)
    ax.set_xlabel("grid point")
    ax.set_ylabel("z = (KMC mean - master equation) / sem")
    ax.set_title("(b) z-scores of every plane and time at each grid point", fontsize=10)
    legend(ax, loc="upper right")
    return ax


def final_axes(ax, summary: pd.DataFrame, observable: str, species: str = "all"):
    """The observable at the last time against the first swept key: KMC +- sem over the ODE,
    one colour per combination of the other swept keys."""
    keys = swept_keys(summary)
    data = _final(summary, observable, species)
    if not keys:
        ax.errorbar([0], data["kmc"], yerr=data["kmc_sem"], fmt="o", label="KMC (1 sem)")
        ax.plot([0], data["ode"], "k_", ms=20, label="master equation")
        ax.set_xlabel("single point")
    else:
        first, rest = keys[0], keys[1:]
        groups = list(data.groupby(rest)) if rest else [((), data)]
        for (label, group), colour in zip(groups, ordered_colours(len(groups)), strict=True):
            group = group.sort_values(first)
            text = _point_label(rest, np.atleast_1d(label)) if rest else "KMC"
            ax.plot(group[first], group["ode"], "-", color=colour, lw=1.0)
            ax.errorbar(group[first], group["kmc"], yerr=group["kmc_sem"], fmt="o", ms=4,
                        color=colour, capsize=3, label=f"{text} (1 sem)")  # fmt: skip
        ax.plot([], [], "k-", lw=1.0, label="master equation")
        ax.set_xlabel(key_words(first))
    name = OBSERVABLE_WORDS.get(observable, observable.replace("_", " "))
    ax.set_ylabel(name + ("" if species == "all" else f" ({species})"))
    ax.set_title(f"(c) at t = {data['time'].max():g}: KMC (points), master equation (lines)",
                 fontsize=10)  # fmt: skip
    legend(ax)
    return ax


def series_axes(ax, summary: pd.DataFrame, observable: str = "bulk_density"):
    """The observable against time at every point (KMC points, ODE lines)."""
    keys = swept_keys(summary)
    data = summary[(summary["observable"] == observable) & (summary["species"] == "all")]
    groups = list(data.groupby(keys)) if keys else [((), data)]
    for (label, group), colour in zip(groups, ordered_colours(len(groups)), strict=True):
        text = _point_label(keys, np.atleast_1d(label)) if keys else "KMC"
        ax.plot(group["time"], group["ode"], "-", color=colour, lw=1.0)
        ax.errorbar(group["time"], group["kmc"], yerr=group["kmc_sem"], fmt="o", ms=3,
                    color=colour, capsize=2, label=text)  # fmt: skip
    ax.plot([], [], "k-", lw=1.0, label="master equation")
    ax.set_xscale("log")
    ax.set_xlabel(TIME)
    ax.set_ylabel(OBSERVABLE_WORDS.get(observable, observable.replace("_", " ")))
    ax.set_title("(d) in time at every grid point: KMC (points, 1 sem), master eq. (lines)",
                 fontsize=10)  # fmt: skip
    legend(ax, fontsize=6, ncol=2 if len(groups) > 4 else 1)
    return ax


def plot(outdir: Path) -> list[Path]:
    outdir = Path(outdir)
    summary = pd.read_csv(outdir / "summary.csv")
    keys = swept_keys(summary)
    fig, axes = plt.subplots(2, 2, figsize=(13, 10))
    z_grid_axes(axes[0, 0], summary, "bulk_density")
    if (outdir / "points.csv").is_file():
        plane_z_axes(axes[0, 1], outdir, keys)
    else:
        axes[0, 1].set_axis_off()
    final_axes(axes[1, 0], summary, "bulk_density")
    series_axes(axes[1, 1], summary, "bulk_density")
    return save(fig, outdir / "sweep")
