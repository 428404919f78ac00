"""Run by tests/test_kernel_cache.py in a subprocess, on a copy of the package: one short KMC
run per algorithm (tree, composition), printed as JSON (events executed and a digest of the
per-replica densities), plus where Numba looked for the kernels' cache."""

import hashlib
import json

import numpy as np

import kinetic
from kinetic import Model, simulate_kmc
from kinetic._kernels import kmc_composition

model = Model.monodisperse(8, 0.5)
out = {"package": kinetic.__file__}
for algorithm in ("tree", "composition"):
    run = simulate_kmc(
        model, np.full(8, 0.5), [1.0, 5.0], capacity=16, replicas=2, workers=1, seed=7,
        algorithm=algorithm,
    )  # fmt: skip
    digest = hashlib.sha256(np.ascontiguousarray(run.replicas).tobytes()).hexdigest()
    out[algorithm] = [int(run.stats["events"]), digest]
out["cache"] = str(kmc_composition.advance_composition._cache.cache_path)
print(json.dumps(out))
