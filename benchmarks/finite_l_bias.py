"""The exact chain's own finite-L bias against the ODE, as a function of time, from theory.

The KMC at plane capacity L does not sit on the mean-field ODE: its mean is
``ODE + correction / L + O(1/L^2)`` (``kinetic.linear_noise``, the system-size expansion).
This script prints the predicted relative bias ``(KMC - ODE) / ODE`` of the lowest ten
planes' empty volume 1 - <rho_0..9> for the long-run column of ``bench_reach.py`` (K = 40,
M = 15 uniform start, alpha = 1) at log-spaced times, for each x and L asked::

    python benchmarks/finite_l_bias.py [--xs 0.1 0.18 0.3] [--capacities 100 1000]
"""

from __future__ import annotations

import argparse

import numpy as np

from kinetic import Model, counts_from_density, linear_noise


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--xs", type=float, nargs="+", default=[0.1, 0.18, 0.3])
    parser.add_argument("--capacities", type=int, nargs="+", default=[100, 1000])
    args = parser.parse_args()
    times = np.logspace(2, 12, 6)
    print("relative bias of 1 - <rho_0..9>, (ODE + correction/L) / ODE - 1, K = 40, M = 15")
    print("x     L      " + "".join(f"t={t:<8.0e}" for t in times))
    for x in args.xs:
        model = Model.monodisperse(40, x, alpha=1.0)
        for capacity in args.capacities:
            counts = counts_from_density(model, np.full(40, 15 / 40), capacity=capacity)
            ln = linear_noise(model, counts=counts, times=times, capacity=capacity)
            ode = 1.0 - ln.mean_field[:, 0, :10].mean(axis=-1)
            kmc = 1.0 - (ln.mean_field + ln.correction)[:, 0, :10].mean(axis=-1)
            row = "".join(f"{100 * (k / o - 1):+8.2f} % " for k, o in zip(kmc, ode, strict=True))
            print(f"{x:<5g} {capacity:<6d} {row}")


if __name__ == "__main__":
    main()
