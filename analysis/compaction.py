"""Figure of the compaction study: the KMC on the ODE's curve over fifteen decades at small x.

Panels: (a) 1 - mean density of the lowest planes against time (fixed x and x = 0; ODE lines,
exact KMC as far as its budget reached - a dotted line where it stopped -, accelerated KMC in
its own colour to the end, error bars one sem; this panel's legend serves (b) and (c) too),
(b) bulk density with Knight et al.'s fit, (c) energy and the Lyapunov functional F, (d) the
KMC's relative deviation from the ODE in (a) with the predicted one (linear noise: ODE + its
1/L correction at the KMC's L) as a line, (e) tracer mean-square displacement and mean height
of the grains, (f) bulk density against the number of taps.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from kinetic.fits import knight_law

from ._common import TIME, legend, save

COLOURS = {"fixed_x": "C0", "x_zero": "C3", "taps": "C2"}
ACCELERATED = "C1"  # the accelerated KMC (fixed x only), apart from the exact chain's colour
LABELS = {"fixed_x": "fixed x", "x_zero": "x = 0", "taps": "taps"}
MARKERS = {"kmc": ("o", "exact KMC"), "kmc_accelerated": ("s", "accelerated KMC")}


def _colour(protocol: str, solver: str) -> str:
    return ACCELERATED if solver == "kmc_accelerated" else COLOURS[protocol]


def exact_stops(outdir: Path) -> dict[str, float]:
    """Protocol -> time the exact KMC reached, for the runs that stopped before the end."""
    reach = pd.read_csv(outdir / "kmc_reach.csv")
    rows = reach[(reach.solver == "kmc") & (reach.time_reached < reach.time_requested)]
    return dict(zip(rows.protocol, rows.time_reached.astype(float), strict=True))


def mark_stops(ax, data, stops: dict[str, float], protocols, clock="time"):
    """A dotted vertical line where each exact run stopped (its budget spent)."""
    for protocol in protocols:
        if protocol not in stops:
            continue
        at = stops[protocol]
        if clock == "tap":  # the last tap the run reached
            kmc = _select(data, protocol, "kmc")
            if kmc.empty:
                continue
            at = float(kmc.tap.max())
        label = f"exact KMC stopped (budget), {LABELS[protocol]}"
        ax.axvline(at, color=COLOURS[protocol], ls=":", lw=1.2, label=label)


def _select(data: pd.DataFrame, protocol: str, solver: str) -> pd.DataFrame:
    return data[(data.protocol == protocol) & (data.solver == solver)]


def curve_axes(ax, data, observable, protocols, clock="time", transform=None, show_legend=True):
    """ODE lines and KMC points (error bars: one sem) of one observable against ``clock``.

    ``transform`` maps values (and leaves sems alone: it must be a shift or a sign change).
    """
    transform = transform or (lambda v: v)
    for protocol in protocols:
        colour = COLOURS[protocol]
        ode = _select(data, protocol, "ode")
        ax.plot(ode[clock], transform(ode[observable]), color=colour, lw=1.5,
                label=f"ODE, {LABELS[protocol]}")  # fmt: skip
        for solver, (marker, name) in MARKERS.items():
            kmc = _select(data, protocol, solver)
            if kmc.empty:
                continue
            shade = _colour(protocol, solver)
            ax.errorbar(
                kmc[clock], transform(kmc[observable]), yerr=kmc.get(f"{observable}_sem"),
                fmt=marker, ms=3.5, color=shade, mfc="none" if solver == "kmc" else shade,
                alpha=0.8, capsize=2, elinewidth=0.8, label=f"{name}, {LABELS[protocol]}",
            )  # fmt: skip
    if clock == "time":
        ax.set_xscale("log")
    if show_legend:
        legend(ax)
    return ax


def _legend_of(ax, *words, **kwargs):
    """A legend of the entries whose label contains one of ``words``."""
    handles, labels = ax.get_legend_handles_labels()
    keep = [
        (h, lab) for h, lab in zip(handles, labels, strict=True) if any(w in lab for w in words)
    ]
    if keep:
        legend(ax, [h for h, _ in keep], [lab for _, lab in keep], **kwargs)


def deviation_axes(ax, data, observable, stops=None, capacity="L"):
    """(KMC - ODE) / ODE of ``1 - observable`` in percent at fixed x, one sem error bars, and
    the same for the chain's predicted mean at capacity L (``<observable>_linear_noise``: ODE +
    its 1/L correction), the line the KMC should sit on."""
    ode = _select(data, "fixed_x", "ode").set_index("time")
    theory = f"{observable}_linear_noise"
    if theory in ode and ode[theory].notna().any():
        reference = 1.0 - ode[observable].to_numpy()
        predicted = 1.0 - ode[theory].to_numpy()
        ax.plot(ode.index, 100 * (predicted - reference) / reference, color="k", lw=1.3,
                label=f"ODE + correction/L (linear noise, L = {capacity})")  # fmt: skip
    for solver, (marker, name) in MARKERS.items():
        kmc = _select(data, "fixed_x", solver)
        if kmc.empty:
            continue
        reference = 1.0 - ode.loc[kmc.time, observable].to_numpy()
        value = 1.0 - kmc[observable].to_numpy()
        sem = kmc[f"{observable}_sem"].to_numpy()
        shade = _colour("fixed_x", solver)
        ax.errorbar(
            kmc.time, 100 * (value - reference) / reference, yerr=100 * sem / reference,
            fmt=marker, ms=3.5, color=shade, mfc="none" if solver == "kmc" else shade,
            capsize=2, elinewidth=0.8, label=name,
        )  # fmt: skip
    mark_stops(ax, data, stops or {}, ("fixed_x",))
    ax.axhline(0.0, color="0.5", lw=0.8, label="ODE (L = infinity)")
    ax.set_xscale("log")
    ax.set_xlabel(TIME)
    ax.set_ylabel("relative deviation from the ODE of\n1 - mean density, lowest planes (%)")
    legend(ax)
    return ax


def tracer_axes(ax, tracers: pd.DataFrame):
    """Tracer mean-square displacement (left axis) and mean height (right axis) at fixed x."""
    twin = ax.twinx()
    for solver, (marker, name) in MARKERS.items():
        rows = tracers[tracers.solver == solver]
        if rows.empty:
            continue
        fill = "none" if solver == "kmc" else None
        ax.errorbar(rows.time, rows.msd, yerr=rows.msd_sem, fmt=marker, ms=3, color="C4",
                    mfc=fill, capsize=2, elinewidth=0.8, label=f"MSD, {name}")  # fmt: skip
        twin.errorbar(rows.time, rows.mean_height, yerr=rows.mean_height_sem, fmt=marker, ms=3,
                      color="C1", mfc=fill, capsize=2, elinewidth=0.8,
                      label=f"mean height, {name}")  # fmt: skip
    ode = tracers[tracers.solver == "ode"]
    twin.plot(ode.time, ode.mean_height, color="C1", lw=1.2, label="centre of mass, ODE")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(TIME)
    ax.set_ylabel("tracer mean-square displacement (planes$^2$)", color="C4")
    twin.set_ylabel("mean height of the grains (planes)", color="C1")
    lines, labels = ax.get_legend_handles_labels()
    more, names = twin.get_legend_handles_labels()
    legend(ax, lines + more, labels + names, loc="center right")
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
        label="Knight et al.'s law fitted to the ODE",
    )
    return ax


def _capacity(outdir: Path) -> str:
    """The plane capacity L of the KMC runs, from kmc_reach.csv ("?" if it does not say)."""
    reach = pd.read_csv(outdir / "kmc_reach.csv")
    values = reach["capacity"].unique() if "capacity" in reach else []
    return str(int(values[0])) if len(values) == 1 else "?"


def plot(outdir: Path) -> list[Path]:
    outdir = Path(outdir)
    data = pd.read_csv(outdir / "observables.csv")
    fits = pd.read_csv(outdir / "fits.csv")
    tracers = pd.read_csv(outdir / "tracers.csv")
    fig, axes = plt.subplots(2, 3, figsize=(16, 9))
    t = np.sort(_select(data, "fixed_x", "ode").time.unique())

    stops = exact_stops(outdir)
    ax = curve_axes(axes[0, 0], data, "lowest_planes_density", ("fixed_x", "x_zero"),
                    transform=lambda v: 1.0 - v, show_legend=False)  # fmt: skip
    mark_stops(ax, data, stops, ("fixed_x", "x_zero"))
    legend(ax)
    ax.set_yscale("log")
    ax.set_xlabel(TIME)
    ax.set_ylabel("1 - mean density of the 10 lowest planes\n(empty fraction, log axis)")
    ax.set_title("(a) compaction over fifteen decades (legend also for (b), (c))", fontsize=9)

    ax = curve_axes(axes[0, 1], data, "bulk_density", ("fixed_x", "x_zero"), show_legend=False)
    knight_overlay(ax, fits, "fixed_x", "bulk_density", t)
    _legend_of(ax, "Knight", loc="lower right")
    ax.set_xlabel(TIME)
    ax.set_ylabel(r"bulk density $M/(2\langle k\rangle+1)$ (occupied fraction of a plane)")
    ax.set_title("(b) bulk density", fontsize=9)

    ax = curve_axes(axes[0, 2], data, "energy", ("fixed_x", "x_zero"), show_legend=False)
    ax.set_xlabel(TIME)
    ax.set_ylabel(r"energy $E=\sum_k k\rho_k$ (planes)")
    twin = ax.twinx()
    fixed = _select(data, "fixed_x", "ode")
    twin.plot(fixed.time, fixed.free_energy, color="k", lw=1, ls=":", label="F (ODE, fixed x)")
    twin.set_ylabel("Lyapunov functional F (dimensionless)")
    legend(twin, loc="upper right")
    ax.set_title("(c) energy (markers and coloured lines) and F (dotted)", fontsize=9)

    capacity = _capacity(outdir)
    ax = deviation_axes(axes[1, 0], data, "lowest_planes_density", stops, capacity)
    ax.set_title(f"(d) fixed x: KMC (L = {capacity}) and its predicted finite-L mean,"
                 " against the ODE in (a)", fontsize=9)  # fmt: skip

    ax = tracer_axes(axes[1, 1], tracers)
    ax.set_title("(e) tracers at fixed x", fontsize=9)

    ax = curve_axes(axes[1, 2], data, "bulk_density", ("taps",), clock="tap", show_legend=False)
    mark_stops(ax, data, stops, ("taps",), clock="tap")
    legend(ax)
    ax.set_xscale("log")
    ax.set_xlabel("number of taps")
    ax.set_ylabel("bulk density at the end of each rest\n(occupied fraction of a plane)")
    ax.set_title("(f) taps", fontsize=9)
    return save(fig, outdir / "compaction")
