"""Figure of the annealing study: bulk density against x along the up and down branches."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import pandas as pd

from ._common import save

# The first cycle (irreversible up branch) and the later cycles (which retrace one loop).
_FIRST = {"up": "tab:red", "down": "tab:orange"}
_LATER = {"up": "tab:blue", "down": "tab:cyan"}


def _colour(cycle: int, direction: str) -> str:
    return (_FIRST if cycle == 1 else _LATER)[direction]


def _arrows(ax, x, y, colour):
    """Arrow heads at the middle of every segment, pointing along the branch."""
    for x0, y0, x1, y1 in zip(x[:-1], y[:-1], x[1:], y[1:], strict=True):
        xm, ym = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
        ax.annotate(
            "", xy=(xm + 0.05 * (x1 - x0), ym + 0.05 * (y1 - y0)), xytext=(xm, ym),
            arrowprops={"arrowstyle": "-|>", "color": colour, "lw": 0, "mutation_scale": 10},
        )  # fmt: skip


def branches_axes(ax, branches: pd.DataFrame, *, relative: bool = False):
    """ODE branches (lines, arrows along the traversal), KMC (markers, one sem), stationary.

    With ``relative`` the stationary bulk density at the same x is subtracted, which shows
    the hysteresis loop at low x.
    """
    eq = branches[branches["solver"] == "stationary"].set_index("x")["bulk_density"]

    def shift(frame):
        return frame["bulk_density"] - (eq.reindex(frame["x"]).to_numpy() if relative else 0.0)

    ode = branches[branches["solver"] == "ode"]
    kmc = branches[branches["solver"] == "kmc"]
    last = int(ode["cycle"].max())
    labelled = set()
    for (cycle, direction), group in ode[ode["cycle"] > 0].groupby(["cycle", "direction"]):
        group = group.sort_values("time")
        colour = _colour(cycle, direction)
        first = cycle == 1 and direction == "up"
        if cycle == 1:
            label = f"cycle 1 {direction}" + (" (irreversible)" if first else "")
        else:
            label = f"cycles 2-{last} {direction}" if last > 2 else f"cycle 2 {direction}"
        y = shift(group).to_numpy()
        ax.plot(group["x"], y, "-" if direction == "up" else "--", color=colour,
                lw=2.2 if first else 1.2, label=None if label in labelled else label)  # fmt: skip
        labelled.add(label)
        _arrows(ax, group["x"].to_numpy(), y, colour)
    for (cycle, direction), group in kmc[kmc["cycle"] > 0].groupby(["cycle", "direction"]):
        ax.errorbar(
            group["x"], shift(group), yerr=group["sem"], fmt=">" if direction == "up" else "<",
            ms=4, color=_colour(cycle, direction), mfc="none", capsize=1.5, lw=0.8,
        )  # fmt: skip
    if not relative:
        stat = branches[branches["solver"] == "stationary"].sort_values("x")
        ax.plot(stat["x"], stat["bulk_density"], "ko:", ms=4, mfc="none", lw=1,
                label="stationary state")  # fmt: skip
        start = ode[ode["direction"] == "initial"]
        end = ode[(ode["cycle"] == 1) & (ode["direction"] == "up")].sort_values("time").iloc[0]
        ax.plot(start["x"], start["bulk_density"], "k*", ms=10, label="loose start")
        ax.annotate(
            "", xy=(end["x"], end["bulk_density"]),
            xytext=(float(start["x"].iloc[0]), float(start["bulk_density"].iloc[0])),
            arrowprops={"arrowstyle": "->", "color": "tab:red", "lw": 1.2},
        )  # fmt: skip
    else:
        ax.axhline(0.0, color="k", ls=":", lw=1, label="stationary state")
    ax.plot([], [], "k>", mfc="none", ms=4, label="KMC, x rising (mean ± sem)")
    ax.plot([], [], "k<", mfc="none", ms=4, label="KMC, x falling")
    ax.set_xlabel(r"$x = p_{up}/p_{down}$ (shaking intensity)")
    if relative:
        ax.set_ylabel(r"$\rho_{bulk} - \rho_{bulk}^{stationary}$ (fraction of plane capacity)")
        ax.set_title("departure from the stationary state: hysteresis at low x")
    else:
        ax.set_ylabel(r"bulk density $M/(2\langle k\rangle+1)$ (fraction of plane capacity)")
        dwell = float(ode.loc[ode["time"] > 0, "time"].min())
        ax.set_title(f"bulk density at the end of each dwell ({dwell:g} attempts per grain)")
    ax.legend(fontsize=7, loc="lower right" if relative else "upper right")
    return ax


def plot(outdir: Path) -> list[Path]:
    outdir = Path(outdir)
    branches = pd.read_csv(outdir / "branches.csv")
    fig, (left, right) = plt.subplots(1, 2, figsize=(13, 5.2))
    branches_axes(left, branches)
    branches_axes(right, branches, relative=True)
    return save(fig, outdir / "annealing")
