"""The one result type shared by every solver."""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from . import lyapunov, observables
from .model import Model
from .solver_stats import from_record

if TYPE_CHECKING:
    import xarray as xr

__all__ = ["Status", "Trajectory"]


class Status(enum.IntEnum):
    """How a run ended: :attr:`Trajectory.status_code` (an ``int`` too: ``Status.BUDGET == 1``).

    The text of a status is derived from it (:attr:`label`); a Trajectory's ``status`` message
    is ``"success"`` exactly when its code is :attr:`SUCCESS`.
    """

    #: the run reached every requested time
    SUCCESS = 0
    #: a wall-clock budget ran out (``simulate_kmc(max_wall_time=...)``)
    BUDGET = 1
    #: stopped on request (``cancel``, SIGINT, SIGTERM): the solvers raise, and this is the
    #: code of the result the exception carries (``exc.result``)
    CANCELLED = 2
    #: the integrator failed (step size underflow, a non-finite right-hand side, ...)
    FAILED = 3

    @property
    def label(self) -> str:
        """``"success"``, ``"budget"``, ``"cancelled"`` or ``"failed"``."""
        return self.name.lower()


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
        ``"success"``, or a message saying why the run stopped early (later rows are NaN);
        left out, the label of ``status_code`` (``"budget"``, ...).
    metadata : mapping
        Model parameters, solver settings, seeds: everything needed to reproduce the run.
    sem : ndarray or None
        Standard error of the ensemble mean, shape of ``density`` (stochastic solvers).
    replicas : ndarray or None
        Per-replica densities, shape (n_replicas, n_times, n_species, n_planes).
    stats : mapping
        Solver statistics: a :class:`kinetic.KMCStats`, :class:`kinetic.SweepPointStats` (a
        sweep's point), :class:`kinetic.MasterStats` or :class:`kinetic.ContinuumStats`
        (fields documented there, read as attributes or as keys, ``stats.events`` or
        ``stats["events"]``); any mapping for a hand-made trajectory (a plain mapping of a
        solver's keys becomes its type).
    tracers : mapping or None
        Tracer observables of tracked grains (KMC with ``track_grains``): arrays of shape
        (n_times, n_species) named ``msd``, ``mean_height`` and their ``*_sem``.
    coordinates : ndarray or None
        Position of every column of ``density``, shape (n_planes,): the continuum solver's
        cell centres X (:func:`kinetic.solve_continuum`).  ``None`` for the discrete solvers,
        whose columns are the planes k = 0, ..., n_planes - 1.
    status_code : Status
        How the run ended, a :class:`Status` (an ``int``): ``SUCCESS`` (0) with
        ``status == "success"`` (the default for that status; another status message
        defaults to ``FAILED``); otherwise ``BUDGET`` (1, a wall-clock budget ran out),
        ``CANCELLED`` (2, stopped on request: the ``result`` of a :class:`kinetic.Cancelled`
        or :class:`kinetic.Interrupted`) or ``FAILED`` (3, the integrator failed).  The
        ``STATUS_*`` class attributes are the same members.
    observed : int
        Number of leading rows the run reached: ``n_times`` on success, fewer after an early
        stop (the rows after them hold NaN).  Stored: the KMC records the rows every replica
        reached; left out (the deterministic solvers, a hand-made trajectory) it is counted
        once from the leading rows that hold no NaN.
    model : Model or None
        The model the trajectory was computed with (every solver sets it; it pickles with the
        trajectory).  Left out, it is rebuilt from ``metadata["model"]`` when that describes
        a monodisperse or bidisperse model (a loaded file, a hand-made trajectory); a general
        model's user functions are recorded by name only, so such a trajectory loaded from a
        file has ``model = None`` (:func:`kinetic.load_model` rebuilds it with the functions).
    """

    STATUS_SUCCESS = Status.SUCCESS
    STATUS_BUDGET = Status.BUDGET
    STATUS_CANCELLED = Status.CANCELLED
    STATUS_FAILED = Status.FAILED

    times: np.ndarray
    density: np.ndarray
    species: tuple[str, ...]
    status: str | None = None
    metadata: Mapping = field(default_factory=dict)
    sem: np.ndarray | None = None
    replicas: np.ndarray | None = None
    stats: Mapping = field(default_factory=dict)
    tracers: Mapping | None = None
    coordinates: np.ndarray | None = None
    status_code: Status | int | None = None
    observed: int | None = None
    model: Model | None = None

    def __post_init__(self) -> None:
        if self.model is None:
            object.__setattr__(self, "model", _model_from_metadata(self.metadata))
        elif not isinstance(self.model, Model):
            raise ValueError(f"model must be a kinetic.Model or None, got {self.model!r}")
        object.__setattr__(self, "stats", from_record(self._solver(), self.stats, self.metadata))
        if self.status_code is None:  # a hand-made trajectory: inferred from the message
            ok = self.status in (None, "success")
            object.__setattr__(self, "status_code", Status.SUCCESS if ok else Status.FAILED)
        try:
            object.__setattr__(self, "status_code", Status(self.status_code))
        except ValueError:
            codes = ", ".join(f"{int(s)} ({s.name})" for s in Status)
            raise ValueError(
                f"status_code must be one of {codes}, got {self.status_code!r}"
            ) from None
        if self.status is None:  # the text derived from the code
            object.__setattr__(self, "status", self.status_code.label)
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
        n_times = int(np.size(self.times))
        if self.observed is None:
            object.__setattr__(self, "observed", self._leading_finite_rows())
        elif not 0 <= int(self.observed) <= n_times:
            raise ValueError(f"observed must be in [0, {n_times}], got {self.observed!r}")
        object.__setattr__(self, "observed", int(self.observed))
        if self.success and self.observed != n_times:
            raise ValueError(
                f"a successful run observed every time ({n_times}), not {self.observed}"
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

    def __setstate__(self, state: dict) -> None:
        """Unpickle, also a Trajectory pickled before ``observed`` was stored and
        ``status_code`` was a :class:`Status` (a study's saved parts of an earlier version)."""
        self.__dict__.update(state)
        if state.get("status_code") is not None:
            self.__dict__["status_code"] = Status(state["status_code"])
        if "observed" not in state:
            self.__dict__["observed"] = self._leading_finite_rows()
        if "model" not in state:  # pickled before the trajectory held its model
            self.__dict__["model"] = _model_from_metadata(self.metadata)
        self.__dict__["stats"] = from_record(self._solver(), self.stats, self.metadata)

    def _solver(self) -> object:
        return self.metadata.get("solver") if isinstance(self.metadata, Mapping) else None

    def _leading_finite_rows(self) -> int:
        """The leading rows of ``density`` that hold no NaN (all of them on success)."""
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

    def to_xarray(self) -> xr.Dataset:
        """This trajectory as an :class:`xarray.Dataset` with named dimensions.

        Dimensions ``time``, ``species``, ``plane`` (or ``X``, the positions in
        :attr:`coordinates`), ``replica`` (KMC) and ``bond`` (bond-scaling factors); data
        variables ``density``, ``sem``, ``replicas``, the tracers and the arrays of
        :attr:`stats`, each with ``attrs["units"]``; attributes ``solver``, ``status``,
        ``status_code``, ``model`` and ``settings`` (JSON), ``seed``, ``kinetic_version``.
        :meth:`from_xarray` inverts it bit for bit (layout: :mod:`kinetic.labelled`).
        """
        from ._labelled_codec import trajectory_to_xarray

        return trajectory_to_xarray(self)

    @classmethod
    def from_xarray(cls, dataset: xr.Dataset) -> Trajectory:
        """The Trajectory a Dataset of :meth:`to_xarray` holds, bit for bit.

        Raises ``ValueError`` for a Dataset that holds no trajectory."""
        from ._labelled_codec import check_kind, trajectory_from_xarray

        check_kind(dataset, "Trajectory")
        return trajectory_from_xarray(dataset, cls)

    def observables(
        self, model: Model | None = None, *, lowest: int = 10, replicas: bool = True
    ) -> pd.DataFrame:
        """Every observable per time (and per replica): one tidy frame.

        Parameters
        ----------
        model : Model, optional
            The model the trajectory was computed with (x may differ: the free energy is that
            of ``model``'s x).  Default: :attr:`model` (``None`` only for a general model
            loaded from a file, whose f and g are not stored: pass it).  A model whose
            species, number of planes or parameters other than x differ raises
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
        if model is None:
            model = self.model
        if model is None:
            raise ValueError(
                "model: pass the model the trajectory was computed with (it holds none: "
                f"{_described(self.metadata)})"
            )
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


def _model_from_metadata(metadata: Mapping) -> Model | None:
    """The monodisperse or bidisperse model that ``metadata["model"]`` describes, or None
    (no description, or one of a model whose functions it does not hold)."""
    described = metadata.get("model") if isinstance(metadata, Mapping) else None
    kind = described.get("kind") if isinstance(described, Mapping) else None
    if kind in ("monodisperse", "bidisperse"):
        try:
            return Model.from_description(described)
        except ValueError:  # a hand-made description that is not a model's
            return None
    return None


def _described(metadata: Mapping) -> str:
    described = metadata.get("model") if isinstance(metadata, Mapping) else None
    kind = described.get("kind") if isinstance(described, Mapping) else None
    if kind is None:
        return "its metadata describes no model"
    return f"its metadata describes a {kind} model, which it cannot rebuild"
