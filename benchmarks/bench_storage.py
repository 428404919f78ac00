"""Cost of keeping a KMC ensemble as netCDF: :func:`kinetic.save` and :func:`kinetic.load`
against ``numpy.save``/``numpy.load`` of the same replica array (the reference, measured in
the same run), and the file sizes.

The replicas are those of a real KMC run tiled to the sizes below (compressible as real
ensembles are: whole grains over L, many empty planes).  Prints medians of alternating
repeats (no timed assertions).  Run: ``python benchmarks/bench_storage.py``.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

import kinetic

REPEATS = 5


def _ensemble(replicas: int, n_times: int, n_planes: int) -> kinetic.Trajectory:
    model = kinetic.Model.monodisperse(n_planes, 0.3)
    rho = np.where(np.arange(n_planes) < n_planes // 2, 0.6, 0.0)
    times = np.geomspace(0.1, 10.0, n_times)
    run = kinetic.simulate_kmc(model, rho, times, capacity=200, replicas=2, seed=1)
    reps = np.resize(run.replicas, (replicas, *run.replicas.shape[1:]))
    return replace(run, replicas=reps)


def main() -> None:
    print(f"{'replicas x times x planes':>26} {'MB':>6} {'save/np.save':>13} "
          f"{'load/np.load':>13} {'nc MB':>7} {'npy MB':>7} {'save [s]':>9}")  # fmt: skip
    for shape in ((16, 61, 40), (64, 100, 200), (256, 100, 400)):
        traj = _ensemble(*shape)
        with tempfile.TemporaryDirectory() as folder:
            nc, npy = Path(folder) / "run.nc", Path(folder) / "run.npy"
            ours, ref, ours_load, ref_load = [], [], [], []
            for _ in range(REPEATS):  # alternate, so that load on the machine hits both alike
                start = time.perf_counter()
                kinetic.save(traj, nc)
                ours.append(time.perf_counter() - start)
                start = time.perf_counter()
                np.save(npy, traj.replicas)
                ref.append(time.perf_counter() - start)
                start = time.perf_counter()
                kinetic.load(nc)
                ours_load.append(time.perf_counter() - start)
                start = time.perf_counter()
                np.load(npy)
                ref_load.append(time.perf_counter() - start)
            med = statistics.median
            label = " x ".join(str(n) for n in shape)
            print(
                f"{label:>26} {traj.replicas.nbytes / 1e6:>6.1f} "
                f"{med(ours) / med(ref):>13.1f} {med(ours_load) / med(ref_load):>13.1f} "
                f"{nc.stat().st_size / 1e6:>7.2f} {npy.stat().st_size / 1e6:>7.2f} "
                f"{med(ours):>9.3f}"
            )


if __name__ == "__main__":
    main()
