"""Figure of the annealing study: bulk density against x along every branch of the ramp.

Panels: (a) bulk density against x, master equation (lines, arrows along the traversal) and KMC
(markers, one sem), with the stationary state; (b) the same minus the stationary bulk density,
which opens the hysteresis loop at low x; (c) the master equation's distance from the last
cycle's branch, on a log axis: the first up branch is irreversible, every later branch retraces
the last one; (d) the same test for the KMC, in standard errors of the per-replica difference.

Each branch has its own style: cycle 1 up (thick, vermillion) and down (orange), later cycles in
their own colours, wide and pale for earlier cycles under thin ones for later cycles, so that
coinciding branches stay visible (a thin line inside a band).  Up branches are solid, down
branches dashed; KMC markers point right while x rises and left while it falls.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from kinetic.comparison import standard_error, z_score

from ._common import DENSITY, GRAVITY, legend, save

_FIRST = {"up": "#D55E00", "down": "#E69F00"}
_LATER = ("#0072B2", "#009E73", "#CC79A7", "#56B4E9", "#000000")


def branch_style(cycle: int, direction: str, cycles: int) -> dict:
    """Line and marker style of branch (``cycle``, ``direction``) of a ramp with ``cycles``.

    Returns a dict with ``color, ls, lw, alpha, zorder, ms`` (``ms``: KMC marker size) and
    ``label``.  Cycle 1 is drawn on top; later cycles get a width that decreases with the
    cycle, the widest pale, so that a later branch drawn over an earlier one leaves it visible.
    """
    ls = "-" if direction == "up" else "--"
    if cycle == 1:
        first = direction == "up"
        return {
            "color": _FIRST[direction], "ls": ls, "lw": 2.6 if first else 1.6, "alpha": 1.0,
            "zorder": 6 if first else 5, "ms": 5,
            "label": f"cycle 1 {direction}" + (" (irreversible)" if first else ""),
        }  # fmt: skip
    later = max(cycles - 2, 1)
    width = 1.3 + 4.0 * (cycles - cycle) / later
    return {
        "color": _LATER[(cycle - 2) % len(_LATER)], "ls": ls, "lw": width,
        "alpha": 0.45 if width > 2.0 else 1.0, "zorder": 2 + cycle - 2,
        "ms": 3.5 + 3.0 * (cycles - cycle) / later, "label": f"cycle {cycle} {direction}",
    }  # fmt: skip


def _arrows(ax, x, y, colour, zorder):
    """Arrow heads at the middle of every segment, pointing along the branch."""
    for x0, y0, x1, y1 in zip(x[:-1], y[:-1], x[1:], y[1:], strict=True):
        xm, ym = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
        ax.annotate(
            "", xy=(xm + 0.05 * (x1 - x0), ym + 0.05 * (y1 - y0)), xytext=(xm, ym),
            arrowprops={"arrowstyle": "-|>", "color": colour, "lw": 0, "mutation_scale": 9},
            zorder=zorder,
        )  # fmt: skip


def _branches(frame: pd.DataFrame):
    """(cycle, direction, rows in traversal order) of every branch, in traversal order."""
    groups = frame[frame["cycle"] > 0].groupby(["cycle", "direction"])
    for (cycle, direction), group in sorted(groups, key=lambda item: item[1]["time"].min()):
        yield int(cycle), str(direction), group.sort_values("time")


def branches_axes(ax, branches: pd.DataFrame, *, relative: bool = False):
    """ODE branches (lines, arrows along the traversal), KMC (markers, one sem), stationary.

    With ``relative`` the stationary bulk density at the same x is subtracted, which shows
    the hysteresis loop at low x.
    """
    eq = branches[branches["solver"] == "stationary"].set_index("x")["bulk_density"]

    def shift(frame):
        return frame["bulk_density"].to_numpy() - (
            eq.reindex(frame["x"]).to_numpy() if relative else 0.0
        )

    ode = branches[branches["solver"] == "ode"]
    kmc = branches[branches["solver"] == "kmc"]
    cycles = int(ode["cycle"].max())
    for cycle, direction, group in _branches(ode):
        style = branch_style(cycle, direction, cycles)
        y = shift(group)
        ax.plot(group["x"], y, ls=style["ls"], color=style["color"], lw=style["lw"],
                alpha=style["alpha"], zorder=style["zorder"], label=style["label"],
                solid_capstyle="butt")  # fmt: skip
        _arrows(ax, group["x"].to_numpy(), y, style["color"], style["zorder"])
    for cycle, direction, group in _branches(kmc):
        style = branch_style(cycle, direction, cycles)
        ax.errorbar(
            group["x"], shift(group), yerr=group["sem"], fmt=">" if direction == "up" else "<",
            ms=style["ms"], color=style["color"], mfc="none", capsize=1.5, lw=0.8,
            zorder=style["zorder"] + 0.5,
        )  # fmt: skip
    if relative:
        ax.axhline(0.0, color="k", ls=":", lw=1, label="stationary state")
        ax.set_ylabel(f"bulk density minus the stationary one\n{DENSITY}")
        ax.set_title("(b) departure from the stationary state: hysteresis at low x", fontsize=10)
    else:
        stat = branches[branches["solver"] == "stationary"].sort_values("x")
        ax.plot(stat["x"], stat["bulk_density"], "ko:", ms=4, mfc="none", lw=1,
                label="stationary state at each x")  # fmt: skip
        start = ode[ode["direction"] == "initial"]
        end = ode[(ode["cycle"] == 1) & (ode["direction"] == "up")].sort_values("time").iloc[0]
        ax.plot(start["x"], start["bulk_density"], "k*", ms=10, label="loose start")
        ax.annotate(
            "", xy=(end["x"], end["bulk_density"]),
            xytext=(float(start["x"].iloc[0]), float(start["bulk_density"].iloc[0])),
            arrowprops={"arrowstyle": "->", "color": _FIRST["up"], "lw": 1.2},
        )  # fmt: skip
        ax.plot([], [], "k>", mfc="none", ms=4, label="KMC while x rises (mean, 1 sem)")
        ax.plot([], [], "k<", mfc="none", ms=4, label="KMC while x falls")
        ax.set_ylabel(r"bulk density $M/(2\langle k\rangle+1)$" f"\n{DENSITY}")
        dwell = float(ode.loc[ode["time"] > 0, "time"].min())
        ax.set_title(
            f"(a) bulk density at the end of each dwell of {dwell:g} attempts per grain;"
            "\nlines: master equation, markers: KMC",
            fontsize=10,
        )
        legend(ax, loc="lower left", bbox_to_anchor=(0.1, 0.0), ncol=2)
    ax.set_xlabel(GRAVITY)
    return ax


def _kmc_differences(outdir: Path, kmc: pd.DataFrame) -> pd.DataFrame | None:
    """Per-replica bulk densities of the KMC parts as (replica x time), or None if absent."""
    files = sorted((outdir / "parts").glob("kmc_batch*.csv"))
    if not files:
        return None
    samples = pd.concat([pd.read_csv(f) for f in files], ignore_index=True)
    table = samples.pivot(index="replica", columns="time", values="bulk_density")
    times = kmc["time"].to_numpy(float)
    columns = table.columns.to_numpy(float)
    nearest = np.abs(columns[None, :] - times[:, None]).argmin(axis=1)
    if not np.allclose(columns[nearest], times):
        return None
    return table


def memory_axes(ax, branches: pd.DataFrame, samples: pd.DataFrame | None = None, *, kmc=False):
    """Each branch against the last cycle's branch of the same direction, at every x.

    Master equation (``kmc=False``): ``|rho(cycle c) - rho(last cycle)|`` on a log axis.  KMC:
    the mean difference over replicas in units of its standard error, from the per-replica
    ``samples`` (replica x time) when given (paired: the replicas are the same trajectories),
    else from the two sems as if independent.
    """
    data = branches[branches["solver"] == ("kmc" if kmc else "ode")]
    cycles = int(data["cycle"].max())
    last = {d: g.set_index("x") for c, d, g in _branches(data) if c == cycles}
    for cycle, direction, group in _branches(data):
        if cycle == cycles:
            continue
        style = branch_style(cycle, direction, cycles)
        ref = last[direction].reindex(group["x"])
        x = group["x"].to_numpy()
        if not kmc:
            gap = np.abs(group["bulk_density"].to_numpy() - ref["bulk_density"].to_numpy())
            ax.semilogy(x, np.where(gap > 0, gap, np.nan), ls=style["ls"], marker="o",
                        ms=4, color=style["color"], lw=min(style["lw"], 2.0),
                        label=style["label"])  # fmt: skip
            continue
        if samples is not None:
            cols = samples.columns.to_numpy(float)

            def col(t, cols=cols):
                return samples.iloc[:, int(np.abs(cols - t).argmin())].to_numpy()

            diff = np.stack([
                col(t) - col(u) for t, u in zip(group["time"], ref["time"], strict=True)
            ])  # fmt: skip
            sem = standard_error(diff, axis=1)
            mean = diff.mean(axis=1)
            replicas = diff.shape[1]
        else:
            mean = group["bulk_density"].to_numpy() - ref["bulk_density"].to_numpy()
            sem = np.hypot(group["sem"].to_numpy(), ref["sem"].to_numpy())
            replicas = None  # (each branch's sem has its own ensemble)
        z = z_score(mean, 0.0, sem, replicas=replicas)
        ax.plot(x, z, ls=style["ls"], marker=">" if direction == "up" else "<", ms=5,
                color=style["color"], lw=min(style["lw"], 2.0), label=style["label"])  # fmt: skip
    ax.set_xlabel(GRAVITY)
    if kmc:
        ax.axhspan(-2.0, 2.0, color="0.88", zorder=0, label="within 2 standard errors")
        ax.axhline(0.0, color="k", lw=0.6)
        paired = "paired over replicas" if samples is not None else "sems combined"
        ax.set_ylabel(f"(branch - cycle {cycles}) / standard error\n({paired})")
        ax.set_title(f"(d) KMC: each branch against cycle {cycles}'s, in standard errors",
                     fontsize=10)  # fmt: skip
    else:
        ax.set_ylabel(f"|bulk density - cycle {cycles}'s at the same x|\n{DENSITY}")
        ax.set_title(
            f"(c) master equation: distance from cycle {cycles}'s branch (log axis)", fontsize=10
        )
    legend(ax, loc="best")
    return ax


def plot(outdir: Path) -> list[Path]:
    outdir = Path(outdir)
    branches = pd.read_csv(outdir / "branches.csv")
    kmc = branches[(branches["solver"] == "kmc") & (branches["cycle"] > 0)]
    samples = _kmc_differences(outdir, kmc)
    fig, axes = plt.subplots(2, 2, figsize=(13, 10))
    branches_axes(axes[0, 0], branches)
    branches_axes(axes[0, 1], branches, relative=True)
    memory_axes(axes[1, 0], branches)
    memory_axes(axes[1, 1], branches, samples, kmc=True)
    return save(fig, outdir / "annealing")
