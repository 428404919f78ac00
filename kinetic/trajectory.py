"""The one result type shared by every solver."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

__all__ = ["Trajectory"]


@dataclass(frozen=True, eq=False)
class Trajectory:
    """Densities observed at requested times, from any solver.

    Attributes
    ----------
    times : ndarray, shape (n_times,)
    density : ndarray, shape (n_times, n_species, n_planes)
        The solution (deterministic solvers) or the ensemble mean (KMC).
    species : tuple of str
    status : str
        ``"success"``, or a message saying why the run stopped early (later rows are NaN).
    metadata : mapping
        Model parameters, solver settings, seeds: everything needed to reproduce the run.
    sem : ndarray or None
        Standard error of the ensemble mean, shape of ``density`` (stochastic solvers).
    replicas : ndarray or None
        Per-replica densities, shape (n_replicas, n_times, n_species, n_planes).
    stats : mapping
        Solver statistics (function evaluations, events, wall time, ...).
    tracers : mapping or None
        Tracer observables of tracked grains (KMC with ``track_grains``): arrays of shape
        (n_times, n_species) named ``msd``, ``mean_height`` and their ``*_sem``.
    """

    times: np.ndarray
    density: np.ndarray
    species: tuple[str, ...]
    status: str = "success"
    metadata: Mapping = field(default_factory=dict)
    sem: np.ndarray | None = None
    replicas: np.ndarray | None = None
    stats: Mapping = field(default_factory=dict)
    tracers: Mapping | None = None

    @property
    def success(self) -> bool:
        return self.status == "success"

    @property
    def n_planes(self) -> int:
        return self.density.shape[-1]

    @property
    def final(self) -> np.ndarray:
        """Density at the last observation time, shape (n_species, n_planes)."""
        return self.density[-1]

    def to_frame(self, *, replicas: bool = False) -> pd.DataFrame:
        """Tidy long frame with columns ``time, plane, species, density`` (+ ``sem``).

        With ``replicas=True`` (stochastic runs) one row per replica is added with its index in
        the column ``replica``; the ensemble rows then have ``replica = -1``.
        """
        n_k = self.density.shape[-1]
        index = pd.MultiIndex.from_product(
            [self.times, np.arange(n_k)], names=["time", "plane"]
        ).to_frame(index=False)
        blocks = []
        for i, name in enumerate(self.species):
            block = index.copy()
            block["species"] = name
            block["density"] = self.density[:, i, :].ravel()
            if self.sem is not None:
                block["sem"] = self.sem[:, i, :].ravel()
            blocks.append(block)
        frame = pd.concat(blocks, ignore_index=True)
        if replicas and self.replicas is not None:
            frame["replica"] = -1
            per = []
            for r in range(self.replicas.shape[0]):
                for i, name in enumerate(self.species):
                    block = index.copy()
                    block["species"] = name
                    block["density"] = self.replicas[r, :, i, :].ravel()
                    block["replica"] = r
                    per.append(block)
            frame = pd.concat([frame, *per], ignore_index=True)
        return frame
