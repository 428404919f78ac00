"""Run every Python example of the README and draw its result: the documentation's gallery.

Writes ``docs/gallery/example_<i>.png`` (small PNGs, committed) and ``docs/gallery.md`` (the
page: each example's code, exactly as the README prints it, and its figure).  The examples run
KMC ensembles (about 3 minutes on one core), so the site build does not run them: rerun this
script after changing a README example (``tests/test_site.py`` checks the page still holds
the README's code); ``--page-only`` rewrites the page and keeps the figures, ``--only I``
reruns those examples alone::

    python docs/gallery/make_gallery.py [--page-only | --only 5]
"""

from __future__ import annotations

import argparse
import re
import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

import kinetic

REPO = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent
BLOCK = re.compile(r"```python\n(.*?)```", re.S)
DPI = 80


def _profiles(ax, ns):
    """Example 0: the master equation and the KMC ensemble, plane by plane."""
    ode, kmc, times = ns["ode"], ns["kmc"], ns["times"]
    for i, colour in zip((0, 16, 24, 29), ("C0", "C1", "C2", "C3"), strict=True):
        ax.plot(ode.density[i, 0], color=colour, label=f"t = {times[i]:.3g}")
        ax.errorbar(np.arange(kmc.n_planes), kmc.density[i, 0], kmc.sem[i, 0], fmt=".",
                    color=colour, ms=3)  # fmt: skip
    ax.plot(ns["stationary"][0], "k--", lw=1, label="stationary")
    ax.set(xlabel="plane k", ylabel="density rho_k", xlim=(0, 45))
    ax.legend(fontsize=7)
    ax.set_title("ODE (lines) and KMC, L = 1000, 8 replicas (dots)", fontsize=9)


def _continuum(ax, ns):
    """Example 1: the continuum PDE read at the planes against the master equation."""
    planes, master, pde = ns["planes"], ns["master"], ns["pde"]
    ax.plot(pde.coordinates, pde.density[-1, 0], label="PDE, tau = 0.5")
    ax.plot(planes.coordinates, master.density[-1, 0], ".", label="master equation, K = 40")
    ax.plot(pde.coordinates, pde.density[0, 0], ":", color="grey", label="start u0(X)")
    ax.set(xlabel="height X", ylabel="density")
    ax.legend(fontsize=7)
    gap = np.abs(ns["gap"][-1]).max()
    ax.set_title(f"continuum limit: max |gap| = {gap:.1e}", fontsize=9)


def _fits(ax, ns):
    """Example 2: a compaction curve and its fitted laws."""
    run, rho, fits = ns["run"], ns["rho"], ns["fits"]
    ax.semilogx(run.times, rho, "k.", label="KMC, bond-scaling")
    value = fits.set_index(["law", "parameter"])["value"]
    t = run.times
    ax.semilogx(t, kinetic.knight_law(t, *(value["knight"][p] for p in
                ("rho_inf", "drho", "B", "tau"))), label="Knight et al.")  # fmt: skip
    ax.semilogx(t, kinetic.kww_law(t, *(value["kww"][p] for p in
                ("rho_inf", "drho", "tau", "beta"))), "--", label="KWW")  # fmt: skip
    ax.semilogx(t, kinetic.ei_law(t, *(value["ei"][p] for p in
                ("alpha", "w0", "rate"))), ":", label="Ei law")  # fmt: skip
    ax.set(xlabel="time t", ylabel="<rho_0..9>")
    ax.legend(fontsize=7)
    ax.set_title("compaction at x = 0.1 and its fits", fontsize=9)


def _long_run(ax, ns):
    """Example 3: the accelerated KMC against the master equation over twelve decades."""
    run, ode, model = ns["run"], ns["ode"], ns["model"]
    kmc = kinetic.lowest_planes_density(model, run)
    ax.semilogx(ode.times, 1 - kinetic.lowest_planes_density(model, ode), label="ODE")
    ax.semilogx(run.times, 1 - kmc, ".", label="KMC, bond-scaling, 16 replicas")
    ax.set(xlabel="time t", ylabel="1 - <rho_0..9>")
    ax.legend(fontsize=7)
    ax.set_title(f"K = 40, L = 1000, x = 0.1: {run.stats['events']:.2g} events", fontsize=9)


def _finite_capacity(ax, ns):
    """Example 4: the 1/L correction of the mean and the exact stationary law."""
    kmc, theory = ns["kmc"], ns["theory"]
    k = np.arange(kmc.n_planes)
    ax.errorbar(k, kmc.density[-1, 0] - theory.mean_field[-1, 0], kmc.sem[-1, 0], fmt="k.",
                label="KMC - ODE, 10 000 replicas")  # fmt: skip
    ax.plot(k, theory.mean[-1, 0] - theory.mean_field[-1, 0], label="1/L correction")
    ax.axhline(0, color="grey", lw=0.5)
    ax.set(xlabel="plane k", ylabel="density difference")
    ax.legend(fontsize=7)
    ax.set_title("L = 20 sites per plane, t = 20", fontsize=9)


def _labelled(ax, ns):
    """Example 6: the replicas' spread per plane, read from the labelled Dataset."""
    spread = ns["spread"]
    ax.plot(spread["plane"], spread.values, "k.-")
    ax.set(xlabel="plane k", ylabel="std over replicas")
    ax.set_title("ds.replicas.std('replica') at t = 10 (4 replicas, L = 100)", fontsize=9)


PLOTS = (_profiles, _continuum, _fits, _long_run, _finite_capacity, _labelled)
CAPTIONS = (
    "Density profiles of the master equation and of the KMC ensemble at four times, and the "
    "stationary profile of the same mass.",
    "The continuum PDE at tau = 0.5 and the master equation of a 40-plane column read at the "
    "planes X = eps (k + 1/2): they agree to O(eps^2).",
    "The lowest ten planes' density of the accelerated KMC and the three fitted laws.",
    "The lowest ten planes' empty volume of the accelerated KMC and of the master equation "
    "from the same start, to t = 1e12.",
    "KMC minus ODE at capacity L = 20, with the ensemble's standard errors: the 1/L "
    "correction of linear noise accounts for it.",
    "The spread of the replicas' densities per plane, selected by name from the run's "
    "xarray Dataset (the same numbers come back from the saved netCDF file).",
)


def page(blocks: list[str]) -> str:
    """The gallery page: every README example's code, exactly, and its figure."""
    parts = [
        "# Gallery\n",
        "The Python examples of the guide (the README), each with a figure of its result.  The "
        "figures are small PNGs made by `python docs/gallery/make_gallery.py`, which runs "
        "every example (KMC ensembles: minutes, so the site build does not) and writes this "
        "page.\n",
    ]
    for i, (code, caption) in enumerate(zip(blocks, CAPTIONS, strict=True)):
        parts.append(f"## Example {i + 1}\n\n```python\n{code}```\n")
        parts.append(f"![Example {i + 1}](gallery/example_{i}.png)\n\n{caption}\n")
    return "\n".join(parts)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--page-only", action="store_true", help="rewrite the page only")
    parser.add_argument(
        "--only", type=int, nargs="+", metavar="I", help="rerun these examples (0-based) only"
    )
    args = parser.parse_args()
    blocks = BLOCK.findall((REPO / "README.md").read_text())
    if len(blocks) != len(PLOTS):
        sys.exit(f"the README has {len(blocks)} Python examples, the gallery draws {len(PLOTS)}")
    for i, (code, plot) in enumerate(zip(blocks, PLOTS, strict=True)):
        if args.page_only:
            break
        if args.only is not None and i not in args.only:
            continue
        start = time.perf_counter()
        namespace: dict = {}
        exec(compile(code, f"README.md python block {i}", "exec"), namespace)
        fig, ax = plt.subplots(figsize=(6, 3.4), layout="constrained")
        plot(ax, namespace)
        fig.savefig(HERE / f"example_{i}.png", dpi=DPI)
        plt.close(fig)
        print(f"example {i}: {time.perf_counter() - start:.1f} s", flush=True)
    (REPO / "docs" / "gallery.md").write_text(page(blocks))


if __name__ == "__main__":
    main()
