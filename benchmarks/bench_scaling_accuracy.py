"""Bond scaling at its default settings against the exact chain: a grid of cases.

For each case, an ensemble of the exact chain and one with ``acceleration="bond-scaling"``
(default settings, independent seeds) are observed at log-spaced times from t = 1; at every
time and for every observable - 1 - <rho_0..9> (the lowest ten planes' empty volume), the bulk
density, the energy and each species' centre of mass - the two-sample z-score

    z = (m_acc - m_exact) / sqrt(sem_acc^2 + sem_exact^2)

is computed from the replicas' standard errors.  Printed per case: the worst |z| (observable and
time), the relative error of the accelerated mean there, the events of both ensembles and
their ratio (accelerated / exact: never above 1 where nothing is scaled, up to the noise of
the trajectory).  Each case is cheap (seconds to a minute on one core); run them one at a time:

    python benchmarks/bench_scaling_accuracy.py --list
    python benchmarks/bench_scaling_accuracy.py --case x0.8 [--replicas 64]
    python benchmarks/bench_scaling_accuracy.py --all   # every case, one after the other
    python benchmarks/bench_scaling_accuracy.py --case x0.8 --per-bond  # the rule before
                                                         # the collective criterion
    python benchmarks/bench_scaling_accuracy.py --case x0.8 --margin 10 --per-bond
    python benchmarks/bench_scaling_accuracy.py --case x0.1 --case x0.8 --markdown  # a table

Each line also gives the scaling-error estimate (``stats["scaling_error*"]``,
:mod:`kinetic.scaling_error`) against the measured difference d: its largest value, the worst
(|d| - 2 estimate) / se, the fraction of comparisons within 2 estimate + 2 se, and its wall
time against the accelerated run's.
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np
from _table import print_table

import kinetic
from kinetic import BondScaling, Model, Protocol, simulate_kmc
from kinetic import observables as obs


def _mono(k, x, alpha=1.0):
    return Model.monodisperse(k, x, alpha=alpha)


def _general(k, x):
    # a general f/g model: saturating activity, algebraic mobility (paper Eq. (16))
    return Model.general(
        k, x, f=lambda r: r * (2.0 - r), g=lambda r: (1.0 - r) ** 2,
        df=lambda r: 2.0 - 2.0 * r, dg=lambda r: -2.0 * (1.0 - r),
    )  # fmt: skip


def _start(model, kind, capacity, mass=15.0):
    k = model.n_planes
    if kind == "uniform":
        rho = np.full(k, mass / k)
    elif kind == "fill":  # planes filled to 0.6 from the bottom up
        rho = np.zeros(k)
        n = round(mass / 0.6)
        rho[:n] = 0.6
    elif kind == "dense":  # a near-jammed block at the bottom
        rho = np.zeros(k)
        n = round(mass / 0.9)
        rho[:n] = 0.9
    else:
        raise ValueError(kind)
    if model.n_species == 2:  # bidisperse: half the volume in big grains, mixed
        size = model.species[1].size
        rho = np.stack([rho / 2.0, rho / (2.0 * size)])
    return kinetic.counts_from_density(model, rho, capacity=capacity)


# name: (model factory, start, capacity, t_end, protocol or None)
CASES = {
    "x0.05": (lambda: _mono(20, 0.05), "uniform", 50, 1e4, None),
    "x0.1": (lambda: _mono(20, 0.1), "uniform", 50, 1e4, None),
    "x0.3": (lambda: _mono(30, 0.3), "uniform", 50, 1e4, None),
    "x0.5": (lambda: _mono(30, 0.5), "uniform", 50, 1e4, None),
    "x0.7": (lambda: _mono(40, 0.7), "uniform", 50, 1e4, None),
    "x0.8": (lambda: _mono(40, 0.8), "uniform", 50, 1e4, None),
    "x0.9": (lambda: _mono(60, 0.9), "uniform", 25, 1e4, None),
    "x0.95": (lambda: _mono(60, 0.95), "uniform", 25, 1e4, None),
    "alpha0.5": (lambda: _mono(30, 0.5, alpha=0.5), "uniform", 50, 1e4, None),
    "alpha2": (lambda: _mono(30, 0.3, alpha=2.0), "uniform", 50, 1e4, None),
    "alpha3": (lambda: _mono(30, 0.3, alpha=3.0), "uniform", 50, 1e4, None),
    "alpha3-x0.8": (lambda: _mono(40, 0.8, alpha=3.0), "uniform", 50, 1e4, None),
    "fill-x0.3": (lambda: _mono(30, 0.3), "fill", 50, 1e4, None),
    "fill-x0.8": (lambda: _mono(40, 0.8), "fill", 50, 1e4, None),
    "dense-x0.5": (lambda: _mono(30, 0.5), "dense", 50, 1e4, None),
    "quench": (lambda: _mono(40, 0.8), "uniform", 50, 1e4, Protocol.steps([100.0], [0.8, 0.1])),
    "ramp": (lambda: _mono(40, 0.1), "uniform", 50, 1e4, Protocol.ramp([0.1, 0.5, 0.9], 300.0)),
    "general-x0.3": (lambda: _general(30, 0.3), "uniform", 50, 1e4, None),
    "general-x0.8": (lambda: _general(40, 0.8), "uniform", 50, 1e4, None),
    "bidisperse-x0.3": (lambda: Model.bidisperse(30, 0.3, alpha=2.0), "uniform", 50, 1e4, None),
    "bidisperse-x0.8": (lambda: Model.bidisperse(40, 0.8, alpha=2.0), "uniform", 50, 1e4, None),
}


def observables(model, density):
    """name -> array (R, T) of the case's observables on the replicas' densities."""
    out = {
        "1-rho0..9": 1.0 - obs.lowest_planes_density(model, density, 10),
        "bulk": obs.bulk_density(model, density),
        "energy": obs.energy(model, density),
    }
    com = obs.centre_of_mass(model, density)
    for i, name in enumerate(model.species_names):
        out[f"com[{name}]"] = com[..., i]
    return out


def compare(model, exact, accel):
    """Worst |z| over observables and times: (z, observable, time index, relative error)."""
    a = observables(model, accel.replicas)
    e = observables(model, exact.replicas)
    worst = (0.0, "", 0, 0.0)
    n_a, n_e = accel.replicas.shape[0], exact.replicas.shape[0]
    for name in a:
        ma, me = a[name].mean(axis=0), e[name].mean(axis=0)
        sa = a[name].std(axis=0, ddof=1) / np.sqrt(n_a)
        se = e[name].std(axis=0, ddof=1) / np.sqrt(n_e)
        with np.errstate(invalid="ignore", divide="ignore"):
            z = (ma - me) / np.sqrt(sa**2 + se**2)
        z = np.where(np.isfinite(z), z, 0.0)  # both ensembles identical there (e.g. t = 0)
        j = int(np.argmax(np.abs(z)))
        if abs(z[j]) > abs(worst[0]):
            worst = (float(z[j]), name, j, float((ma[j] - me[j]) / me[j]))
    return worst


def run_case(name, replicas, seed=2026, n_times=16, acceleration="bond-scaling", quiet=False):
    factory, start, capacity, t_end, protocol = CASES[name]
    model = factory()
    counts = _start(model, start, capacity)
    times = np.logspace(0, np.log10(t_end), n_times)
    kw = dict(capacity=capacity, replicas=replicas, workers=1, protocol=protocol)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t0 = time.perf_counter()
        exact = simulate_kmc(model, counts=counts, times=times, seed=seed, **kw)
        t1 = time.perf_counter()
        accel = simulate_kmc(
            model, counts=counts, times=times, seed=seed + 1, acceleration=acceleration, **kw
        )
        t2 = time.perf_counter()
    z, what, j, rel = compare(model, exact, accel)
    ev_e, ev_a = exact.stats["events"], accel.stats["events"]
    excess, coverage = calibration(model, exact, accel)
    est_wall = accel.stats["scaling_error_wall_time"]
    est_max = np.nanmax(accel.stats["scaling_error"])
    if not quiet:
        print(
            f"{name:16s} K={model.n_planes:3d} L={capacity:4d} |z|max={abs(z):6.2f} on "
            f"{what:12s} at t={times[j]:8.3g} rel={rel:+.3%}  events acc/exact="
            f"{ev_a / ev_e:.3f} trips={accel.stats['guard_trips']} wall {t1 - t0:.1f}+"
            f"{t2 - t1:.1f} s | estimate max {est_max:.2g}, worst (|d| - 2 est)/se "
            f"{excess:5.2f}, within 2 est + 2 se {coverage:.0%}, its wall {est_wall:.2f} s "
            f"({est_wall / (t2 - t1):.1%} of the accelerated run)",
            flush=True,
        )
    return [
        name, model.n_planes, capacity, f"{abs(z):.2f}", what, f"{times[j]:.3g}", f"{rel:+.3%}",
        f"{ev_a / ev_e:.3f}", accel.stats["guard_trips"], f"{t1 - t0:.1f}", f"{t2 - t1:.1f}",
        f"{est_max:.2g}", f"{excess:.2f}", f"{coverage:.0%}", f"{est_wall:.2f}",
        f"{est_wall / (t2 - t1):.1%}",
    ]  # fmt: skip


HEADER = (
    "case", "K", "L", "worst \\|z\\|", "on", "at t", "rel. error there", "events acc/exact",
    "guard trips", "exact s", "accel s", "estimate max", "worst (\\|d\\| - 2 est)/se",
    "within 2 est + 2 se", "estimate s", "estimate / accel",
)  # fmt: skip


def calibration(model, exact, accel):
    """The scaling-error estimate against the measured difference d = accelerated - exact:
    the worst (|d| - 2 |estimate|) / se over observables and times, and the fraction of
    comparisons with |d| <= 2 |estimate| + 2 se (kinetic.scaling_error)."""
    keys = {
        "1-rho0..9": "lowest_planes_density", "bulk": "bulk_density", "energy": "energy",
    }  # fmt: skip
    a, e = observables(model, accel.replicas), observables(model, exact.replicas)
    com = accel.stats["scaling_error_centre_of_mass"]
    excess = []
    for name in a:
        if name in keys:
            est = accel.stats[f"scaling_error_{keys[name]}"]
            est = -est if name == "1-rho0..9" else est
        else:  # com[species]
            est = com[:, model.species_names.index(name[4:-1])]
        d = a[name].mean(axis=0) - e[name].mean(axis=0)
        se = np.sqrt(a[name].var(axis=0, ddof=1) / a[name].shape[0]
                     + e[name].var(axis=0, ddof=1) / e[name].shape[0])  # fmt: skip
        moved = se > 0
        excess.append((np.abs(d) - 2.0 * np.abs(est))[moved] / se[moved])
    excess = np.concatenate(excess)
    return float(excess.max()), float(np.mean(excess <= 2.0))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--case", action="append", choices=sorted(CASES))
    parser.add_argument("--all", action="store_true")
    parser.add_argument("--list", action="store_true")
    parser.add_argument("--replicas", type=int, default=64)
    parser.add_argument("--seed", type=int, default=2026)
    parser.add_argument(
        "--per-bond", action="store_true", help="BondScaling(collective=False): the old rule"
    )
    parser.add_argument("--margin", type=float, default=BondScaling.margin)
    parser.add_argument("--markdown", action="store_true", help="print one markdown table")
    args = parser.parse_args()
    if args.list:
        print("\n".join(CASES))
        return
    names = list(CASES) if args.all else (args.case or ["x0.8"])
    acceleration = BondScaling(margin=args.margin, collective=not args.per_bond)
    rows = [run_case(name, args.replicas, args.seed, acceleration=acceleration,
                     quiet=args.markdown) for name in names]  # fmt: skip
    if args.markdown:
        print(f"# {args.replicas} replicas per ensemble, seed {args.seed}, {acceleration}")
        print_table(HEADER, rows, markdown=True)


if __name__ == "__main__":
    main()
