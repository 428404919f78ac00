"""The one result type shared by every solver."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

if TYPE_CHECKING:
    from .model import Model

__all__ = ["Trajectory"]


@dataclass(frozen=True, eq=False)
class Trajectory:
    """Densities observed at requested times, from any solver.

    Every solver (:func:`kinetic.solve_master`, :func:`kinetic.simulate_kmc`,
    :func:`kinetic.solve_continuum`, the points of a sweep) returns one, with the same
    conventions:

    - ``times`` are the requested observation times, all of them, in the model's time unit;
    - a run that stops early (a wall-clock budget, an integrator failure) still has one row
      per requested time: the rows it reached hold its results, the rows after them hold NaN
      (``density``, ``sem``, ``replicas``, ``tracers`` and per-time ``stats`` alike);
      ``observed`` counts the rows reached, ``status`` says why it stopped and
      ``status_code`` is one of the ``STATUS_*`` codes;
    - a run that is cancelled or interrupted (``cancel``, SIGINT, SIGTERM) raises
      (:class:`kinetic.Cancelled`, :class:`kinetic.Interrupted`) instead of returning; the
      exception's ``result`` is the Trajectory of what was computed (rows as above,
      ``status_code`` :attr:`STATUS_CANCELLED`).

    Attributes
    ----------
    times : ndarray, shape (n_times,)
        The requested observation times.
    density : ndarray, shape (n_times, n_species, n_planes)
        The solution (deterministic solvers) or the ensemble mean (KMC); NaN rows after an
        early stop.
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
    coordinates : ndarray or None
        Position of every column of ``density``, shape (n_planes,): the continuum solver's
        cell centres X (:func:`kinetic.solve_continuum`).  ``None`` for the discrete solvers,
        whose columns are the planes k = 0, ..., n_planes - 1.
    status_code : int
        :attr:`STATUS_SUCCESS` (0) with ``status == "success"`` (the default for that
        status; another status defaults to :attr:`STATUS_FAILED`); otherwise
        :attr:`STATUS_BUDGET` (1, a wall-clock budget ran out), :attr:`STATUS_CANCELLED`
        (2, stopped on request: the ``result`` of a :class:`kinetic.Cancelled` or
        :class:`kinetic.Interrupted`) or :attr:`STATUS_FAILED` (3, the integrator failed).
    """

    #: the run reached every requested time
    STATUS_SUCCESS = 0
    #: a wall-clock budget ran out (``simulate_kmc(max_wall_time=...)``)
    STATUS_BUDGET = 1
    #: stopped on request (``cancel``, SIGINT, SIGTERM): the solvers raise, and this is the
    #: code of the result the exception carries (``exc.result``)
    STATUS_CANCELLED = 2
    #: the integrator failed (step size underflow, a non-finite right-hand side, ...)
    STATUS_FAILED = 3

    times: np.ndarray
    density: np.ndarray
    species: tuple[str, ...]
    status: str = "success"
    metadata: Mapping = field(default_factory=dict)
    sem: np.ndarray | None = None
    replicas: np.ndarray | None = None
    stats: Mapping = field(default_factory=dict)
    tracers: Mapping | None = None
    coordinates: np.ndarray | None = None
    status_code: int | None = None

    def __post_init__(self) -> None:
        if self.status_code is None:  # a hand-made trajectory: inferred from the message
            code = self.STATUS_SUCCESS if self.status == "success" else self.STATUS_FAILED
            object.__setattr__(self, "status_code", code)
        if self.status_code not in _STATUS_CODES:
            raise ValueError(
                f"status_code must be one of {_STATUS_CODES}, got {self.status_code!r}"
            )
        if (self.status_code == 0) != (self.status == "success"):
            raise ValueError(
                f"status_code = {self.status_code} does not match status = {self.status!r}: "
                'code 0 goes with "success" and only with it'
            )
        if np.shape(self.density)[:1] != np.shape(self.times):
            raise ValueError(
                f"density must have one row per time ({np.size(self.times)}), got shape "
                f"{np.shape(self.density)}"
            )

    def __repr__(self) -> str:
        """A few lines a person reads: solver, model, shapes, status and time range (the
        arrays themselves are in the attributes)."""
        model = self.metadata.get("model") if isinstance(self.metadata, Mapping) else None
        if isinstance(model, Mapping):
            shown = ("n_planes", "x", "x_big", "alpha", "d0")
            params = ", ".join(f"{k}={model[k]}" for k in shown if model.get(k) is not None)
            model_text = f"{model.get('kind', 'model')}({params})"
        else:
            model_text = "unknown"
        times = np.asarray(self.times, dtype=float)
        span = f"t = {times[0]:.3g} .. {times[-1]:.3g}" if times.size else "no times"
        shapes = [f"density {tuple(np.shape(self.density))}"]
        if self.replicas is not None:
            shapes.append(f"replicas {tuple(np.shape(self.replicas))}")
        lines = [
            f"Trajectory(solver={self.metadata.get('solver', 'unknown')!r}, model={model_text},",
            f"  species={self.species!r}, {', '.join(shapes)},",
            f"  {times.size} times, {span}, observed {self.observed}/{times.size},",
            f"  status={self.status!r} (code {self.status_code}))",
        ]
        return "\n".join(lines)

    @property
    def success(self) -> bool:
        """True when the run reached every requested time (``status_code == 0``)."""
        return self.status_code == self.STATUS_SUCCESS

    @property
    def observed(self) -> int:
        """Number of leading rows the run reached: ``n_times`` on success, fewer after an
        early stop (the rows after them hold NaN)."""
        if self.success:
            return int(np.size(self.times))
        finite = np.isfinite(np.asarray(self.density, dtype=float)).reshape(len(self.times), -1)
        reached = finite.all(axis=1)
        return int(np.argmin(reached)) if not reached.all() else int(reached.size)

    @property
    def n_planes(self) -> int:
        return self.density.shape[-1]

    @property
    def final(self) -> np.ndarray:
        """Density at the last observation time, shape (n_species, n_planes)."""
        return self.density[-1]

    def to_frame(self, *, replicas: bool = False) -> pd.DataFrame:
        """Tidy long frame with columns ``time, plane, species, density`` (+ ``sem``).

        ``plane`` is the column index k of ``density``.  A trajectory with
        :attr:`coordinates` (the continuum solver's cells) also has the column ``X``, the
        position of each cell, after ``plane``.  With ``replicas=True`` (stochastic runs) one
        row per replica is added with its index in the column ``replica``; the ensemble rows
        then have ``replica = -1``.
        """
        n_k = self.density.shape[-1]
        index = pd.MultiIndex.from_product(
            [self.times, np.arange(n_k)], names=["time", "plane"]
        ).to_frame(index=False)
        if self.coordinates is not None:
            index["X"] = np.asarray(self.coordinates, dtype=float)[index["plane"].to_numpy()]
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

    def observables(
        self, model: Model | None = None, *, lowest: int = 10, replicas: bool = True
    ) -> pd.DataFrame:
        """Every observable per time (and per replica): one tidy frame.

        Parameters
        ----------
        model : Model, optional
            The model the trajectory was computed with (x may differ: the free energy is that
            of ``model``'s x).  Default: rebuilt from ``metadata["model"]`` (monodisperse and
            bidisperse models; a general model's f and g are not stored, so pass it).  A model
            whose species, number of planes or parameters other than x differ raises
            ``ValueError``.
        lowest : int
            Number of planes averaged by ``lowest_planes_density`` (1 <= lowest <= n_planes).
        replicas : bool
            With ``True`` (default) a trajectory that carries ``replicas`` (KMC) gives one row
            per replica and time, with the replica's index in the column ``replica``: average
            those rows for ensemble means (a nonlinear observable of the mean density is not
            the mean of the observable).  Otherwise the rows are those of ``density``.

        Returns
        -------
        DataFrame
            Columns ``time`` (the model's time unit, one move attempt per grain;
            physics notes "Notation and conventions"), ``replica`` (replica rows only), then

            - ``mass_<species>``: grains of each species, in planes' worth (sum_k rho^i_k),
            - ``energy``: sum_k k rho_k over all grains, in plane spacings x planes' worth,
            - ``centre_of_mass_<species>``: mean plane index of each species (0 = bottom),
            - ``bottom_density``, ``lowest_planes_density``, ``bulk_density``: occupied
              volume fractions (dimensionless, in [0, 1]) of plane 0, of the lowest
              ``lowest`` planes and of the packing, M / (2<k> + 1) (physics notes
              "Compaction"),
            - ``segregation_index`` (two species only): dimensionless, in (-1, 1), > 0 when
              big grains sit above small ones,
            - ``free_energy``: the Lyapunov functional F of :func:`kinetic.free_energy`
              (dimensionless, per site), NaN when some x = 0 (F needs log(1/x)).

            Rows after an early stop (``status`` not ``"success"``) hold NaN.
        """
        from . import lyapunov, observables

        if model is None:
            model = _model_from_metadata(self.metadata)
        observables.check_trajectory(model, self)
        per_replica = replicas and self.replicas is not None
        density = np.asarray(self.replicas if per_replica else self.density, dtype=float)
        rows = density.shape[:-2]
        frame: dict[str, np.ndarray] = {"time": np.broadcast_to(self.times, rows).ravel()}
        if per_replica:
            frame["replica"] = np.repeat(np.arange(rows[0]), rows[1])

        def per_species(name: str, values: np.ndarray) -> None:
            for i, label in enumerate(self.species):
                frame[f"{name}_{label}"] = values[..., i].ravel()

        with np.errstate(invalid="ignore", divide="ignore"):
            per_species("mass", observables.mass(model, density))
            frame["energy"] = observables.energy(model, density).ravel()
            per_species("centre_of_mass", observables.centre_of_mass(model, density))
            frame["bottom_density"] = observables.bottom_density(model, density).ravel()
            frame["lowest_planes_density"] = observables.lowest_planes_density(
                model, density, lowest
            ).ravel()
            frame["bulk_density"] = observables.bulk_density(model, density).ravel()
            if model.n_species == 2:
                frame["segregation_index"] = observables.segregation_index(model, density).ravel()
            frame["free_energy"] = (
                lyapunov.free_energy(model, density).ravel()
                if np.all(model.x > 0.0)
                else np.full(int(np.prod(rows)), np.nan)
            )
        return pd.DataFrame(frame)


_STATUS_CODES = (
    Trajectory.STATUS_SUCCESS,
    Trajectory.STATUS_BUDGET,
    Trajectory.STATUS_CANCELLED,
    Trajectory.STATUS_FAILED,
)


def _model_from_metadata(metadata: Mapping) -> Model:
    """The monodisperse or bidisperse model that ``metadata["model"]`` describes."""
    from .model import Model

    described = metadata.get("model") if isinstance(metadata, Mapping) else None
    kind = described.get("kind") if isinstance(described, Mapping) else None
    if kind == "monodisperse":
        return Model.monodisperse(
            described["n_planes"], described["x"], described["alpha"], described["d0"]
        )
    if kind == "bidisperse":
        x_small, x_big = described["x"]
        return Model.bidisperse(described["n_planes"], x_small, described["alpha"], x_big)
    raise ValueError(
        "model: pass the model the trajectory was computed with (its metadata describes "
        f"{'no model' if kind is None else f'a {kind} model, which it cannot rebuild'})"
    )
