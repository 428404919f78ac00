"""Study configurations: TOML files checked against a declared schema.

A config is a TOML document whose tables are declared by the study's schema (a tree of frozen
dataclasses, :mod:`kinetic.workflow.schema`); its ``[smoke]`` table, if any, holds overrides
of the same structure merged in by ``--smoke``.  The tables studies share are declared here:

```toml
study = "kmc_vs_ode"     # which study runs this config
seed = 20261213          # root seed (>= 0)

[model]                  # kind = "monodisperse" | "bidisperse"
kind = "monodisperse"
n_planes = 60
x = 0.5
alpha = 1.0              # bidisperse: size of the big grains; x_big optional

[initial]                # loose packing: `density` on the lowest `fill` fraction of planes
density = 0.5            # bidisperse: small_density, big_density
fill = 0.6

[times]                  # log-spaced observation times
start = 1e-3
stop = 1e12
count = 61               # or: values = [ ... ]

[protocol]               # optional; kind = "taps" | "ramp" | "steps"
kind = "taps"
x0 = 0.5
tau0 = 1.0
rest = 10.0
n_taps = 20
```

A table that runs a KMC ensemble (a sweep's ``[kmc]``, a study's accelerated ensemble) spells
acceleration one way, :class:`AccelerationKeys`:

```toml
[kmc]
acceleration = "bond-scaling"   # or "none": the exact chain
[kmc.bond_scaling]              # optional: kinetic.BondScaling fields (unset: its defaults)
margin = 100.0
```

``kinetic show STUDY`` prints a study's full config with every key documented.
"""

from __future__ import annotations

import copy
import dataclasses
import inspect
import tomllib
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np

from ..acceleration import BondScaling
from ..model import Model
from ..protocol import Protocol
from .schema import ConfigError, parse, setting

__all__ = [
    "AcceleratedTable",
    "AccelerationKeys",
    "Algorithm",
    "BondScalingTable",
    "ConfigError",
    "EnsembleConfig",
    "InitialTable",
    "ModelTable",
    "OdeTable",
    "ProtocolTable",
    "StudyConfig",
    "TimesTable",
    "load_config",
    "load_settings",
    "merge",
    "read_toml",
]

#: the KMC algorithms a config may name (``[kmc] algorithm``; see :func:`kinetic.simulate_kmc`)
Algorithm = Literal["tree", "composition", "rejection"]


# ------------------------------------------------------------------ shared tables
def _default(function, name: str):
    """The default of parameter ``name`` of ``function`` (quoted in a setting's doc)."""
    return inspect.signature(function).parameters[name].default


@dataclass(frozen=True, kw_only=True)
class ModelTable:
    """``[model]``: the N-planes model (:class:`kinetic.Model`)."""

    kind: Literal["monodisperse", "bidisperse"] = setting(
        "monodisperse", "one species, or small and big grains"
    )
    n_planes: int = setting(doc="number of planes K of the column", ge=2)
    x: float = setting(doc="gravity x = p_up/p_down (of the small grains)", ge=0.0, le=1.0)
    alpha: float | None = setting(
        None,
        "monodisperse: frustration alpha of D(rho) = d0 exp(-alpha/(1 - rho)) (default "
        f"{_default(Model.monodisperse, 'alpha')}); bidisperse: side of the big grains in "
        f"small-grain units, >= 1 (default {_default(Model.bidisperse, 'alpha')})",
        ge=0.0,
    )
    d0: float | None = setting(
        None,
        f"monodisperse only: mobility prefactor d0 (default {_default(Model.monodisperse, 'd0')})",
        gt=0,
    )
    x_big: float | None = setting(
        None, "bidisperse only: gravity of the big grains (default: x)", ge=0.0, le=1.0
    )

    def validate(self) -> None:
        if self.kind == "bidisperse" and self.d0 is not None:
            raise ValueError("d0 applies to kind 'monodisperse' only")
        if self.kind == "monodisperse" and self.x_big is not None:
            raise ValueError("x_big applies to kind 'bidisperse' only")
        self.build()

    def build(self, **changes) -> Model:
        """The :class:`kinetic.Model`; ``changes`` replace keys (e.g. a swept x)."""
        table = dataclasses.replace(self, **changes) if changes else self
        # keys left out take the constructors' own defaults (defined there, once)
        if table.kind == "monodisperse":
            given = {"alpha": table.alpha, "d0": table.d0}
            constructor = Model.monodisperse
        else:
            given = {"alpha": table.alpha, "x_big": table.x_big}
            constructor = Model.bidisperse
        return constructor(
            table.n_planes, table.x, **{k: v for k, v in given.items() if v is not None}
        )


@dataclass(frozen=True, kw_only=True)
class InitialTable:
    """``[initial]``: a uniform loose block on the lowest planes."""

    density: float | None = setting(
        None, "monodisperse: occupied fraction of each filled plane", ge=0.0, le=1.0
    )
    small_density: float | None = setting(None, "bidisperse: density of small grains", ge=0.0)
    big_density: float | None = setting(
        None, "bidisperse: density of big grains (in big-grain sites)", ge=0.0
    )
    fill: float = setting(0.6, "fraction of the planes filled, from the bottom", gt=0.0, le=1.0)

    def validate(self) -> None:
        mono = self.density is not None
        bi = self.small_density is not None or self.big_density is not None
        if mono and bi:
            raise ValueError(
                "give density (monodisperse) or small_density and big_density, not both"
            )
        if bi and (self.small_density is None or self.big_density is None):
            raise ValueError("a bidisperse start needs both small_density and big_density")
        if not (mono or bi):
            raise ValueError("needs density (monodisperse) or small_density and big_density")

    def build(self, model: Model) -> np.ndarray:
        """Densities (n_species, n_planes) of ``model``."""
        if (model.n_species == 1) != (self.density is not None):
            raise ConfigError(
                "[initial] a monodisperse model takes density, a bidisperse one "
                "small_density and big_density"
            )
        planes = max(1, round(self.fill * model.n_planes))
        rho = np.zeros((model.n_species, model.n_planes))
        if model.n_species == 1:
            rho[0, :planes] = self.density
        else:
            rho[0, :planes] = self.small_density
            rho[1, :planes] = self.big_density
        try:
            return model.as_density(rho, "[initial]")
        except ValueError as exc:
            raise ConfigError(str(exc)) from None


@dataclass(frozen=True, kw_only=True)
class TimesTable:
    """``[times]``: observation times, listed or log-spaced."""

    values: tuple[float, ...] | None = setting(
        None, "the times themselves (instead of start, stop, count)", ge=0.0, increasing=True
    )
    start: float | None = setting(None, "first of count log-spaced times", gt=0.0)
    stop: float | None = setting(None, "last of the log-spaced times", gt=0.0)
    count: int | None = setting(None, "number of log-spaced times", ge=2)

    def validate(self) -> None:
        spaced = (self.start, self.stop, self.count)
        if self.values is not None:
            if any(v is not None for v in spaced):
                raise ValueError("give values or start, stop and count, not both")
            return
        if any(v is None for v in spaced):
            raise ValueError("needs values, or all of start, stop and count")
        if not self.start < self.stop:
            raise ValueError(f"needs start < stop, got start = {self.start}, stop = {self.stop}")

    def build(self) -> np.ndarray:
        if self.values is not None:
            return np.asarray(self.values, dtype=float)
        return np.logspace(np.log10(self.start), np.log10(self.stop), self.count)


_PROTOCOL_KEYS = {
    "taps": ("x0", "tau0", "rest", "n_taps"),
    "ramp": ("levels", "dwell", "cycles"),
    "steps": ("switch_times", "x_values"),
}


@dataclass(frozen=True, kw_only=True)
class ProtocolTable:
    """``[protocol]``: gravity changing in time (:class:`kinetic.Protocol`)."""

    kind: Literal["taps", "ramp", "steps"] = setting(doc="taps, a ramp of levels, or steps")
    x0: float | None = setting(None, "taps: gravity during a tap", ge=0.0, le=1.0)
    tau0: float | None = setting(None, "taps: duration of a tap", gt=0.0)
    rest: float | None = setting(None, "taps: rest at x = 0 after each tap", gt=0.0)
    n_taps: int | None = setting(None, "taps: number of taps", ge=1)
    levels: tuple[float, ...] | None = setting(
        None, "ramp: x levels, up then back down each cycle", ge=0.0, le=1.0
    )
    dwell: float | None = setting(None, "ramp: time at each level", gt=0.0)
    cycles: int | None = setting(None, "ramp: number of up-down cycles (default 1)", ge=1)
    switch_times: tuple[float, ...] | None = setting(
        None, "steps: times at which x changes", ge=0.0, increasing=True
    )
    x_values: tuple[Any, ...] | None = setting(
        None, "steps: x before the first switch, then after each (one more than switches)"
    )

    def validate(self) -> None:
        wanted = _PROTOCOL_KEYS[self.kind]
        for kind, keys in _PROTOCOL_KEYS.items():
            for key in keys:
                if kind != self.kind and getattr(self, key) is not None:
                    raise ValueError(f"'{key}' belongs to kind '{kind}', not '{self.kind}'")
        missing = [k for k in wanted if getattr(self, k) is None and k != "cycles"]
        if missing:
            raise ValueError(f"kind '{self.kind}' needs {', '.join(missing)}")
        self.build()

    def build(self) -> Protocol:
        if self.kind == "taps":
            return Protocol.taps(self.x0, self.tau0, self.rest, self.n_taps)
        if self.kind == "ramp":
            return Protocol.ramp(self.levels, self.dwell, self.cycles or 1)
        return Protocol.steps(self.switch_times, self.x_values)


@dataclass(frozen=True, kw_only=True)
class OdeTable:
    """``[ode]``: tolerances of the master-equation solver."""

    rtol: float = setting(1e-10, "relative tolerance", gt=0.0, lt=1.0)
    atol: float = setting(1e-14, "absolute tolerance on a density", gt=0.0, lt=1.0)


def _table_of(settings: type, name: str, doc: str, *, leave_out: tuple[str, ...] = ()) -> type:
    """A config table made from the library's settings dataclass ``settings``: the same field
    names, types, defaults, docs and ranges (defined once, on ``settings``), less
    ``leave_out``, with a ``build()`` returning the ``settings`` object."""
    hints = typing.get_type_hints(settings)
    fields = []
    for f in dataclasses.fields(settings):
        if f.name in leave_out:
            continue
        bounds = {key: f.metadata.get(key) for key in ("gt", "ge", "lt", "le")}
        fields.append((f.name, hints[f.name], setting(f.default, f.metadata["doc"], **bounds)))

    def build(self):
        """The library's settings object of these keys (a subclass's extra keys left out)."""
        return settings(**{f.name: getattr(self, f.name) for f in dataclasses.fields(table)})

    table = dataclasses.make_dataclass(
        name, fields, frozen=True, kw_only=True, namespace={"__doc__": doc, "build": build}
    )
    table.__module__ = __name__
    return table


#: ``[kmc.bond_scaling]`` and the like: the fields of :class:`kinetic.BondScaling` (all but
#: ``collective``, whose False is kept for comparisons in code only)
BondScalingTable = _table_of(
    BondScaling,
    "BondScalingTable",
    "Settings of :class:`kinetic.BondScaling` (bond-symmetric rate scaling), made from its fields.",
    leave_out=("collective",),
)

_ACCELERATION_DOC = "'none': the exact chain; 'bond-scaling': bond-symmetric rate scaling"


@dataclass(frozen=True, kw_only=True)
class AccelerationKeys:
    """The one spelling of acceleration, in every table that runs a KMC ensemble.

    ``acceleration = "bond-scaling"`` plus an optional ``[<table>.bond_scaling]`` sub-table
    of :class:`kinetic.BondScaling` fields (unset fields take its defaults)::

        [kmc]                    # the sweep; compaction's [accelerated], segregation's
        acceleration = "bond-scaling"      # [long.accelerated] spell it alike
        [kmc.bond_scaling]
        margin = 100.0

    A table that runs a KMC ensemble inherits these two keys; :meth:`acceleration_settings`
    is the one place they become the ``acceleration`` argument of
    :func:`kinetic.simulate_kmc`.  A :class:`kinetic.BondScaling` field written directly in
    the table (the earlier spelling of compaction's ``[accelerated]`` and segregation's
    ``[long.accelerated]``) is refused, naming the sub-table it belongs in.
    """

    acceleration: Literal["none", "bond-scaling"] = setting("none", _ACCELERATION_DOC)
    bond_scaling: BondScalingTable | None = setting(  # type: ignore[valid-type]
        None, "kinetic.BondScaling settings (with acceleration = 'bond-scaling')"
    )

    #: keys that moved out of this table: parse refuses them with where they went
    MOVED: ClassVar[Mapping[str, str]] = {
        f.name: "bond_scaling" for f in dataclasses.fields(BondScalingTable)
    }

    def validate(self) -> None:
        if self.acceleration == "none" and self.bond_scaling is not None:
            raise ValueError("bond_scaling is given but acceleration = 'none'")
        algorithm = getattr(self, "algorithm", None)
        if self.acceleration != "none" and algorithm == "rejection":
            raise ValueError(
                f"acceleration {self.acceleration!r} needs algorithm 'tree' or 'composition', "
                "not 'rejection'"
            )

    def acceleration_settings(self) -> BondScaling | None:
        """The ``acceleration`` argument of :func:`kinetic.simulate_kmc`: None (the exact
        chain) or the :class:`kinetic.BondScaling` of ``[<table>.bond_scaling]``."""
        if self.acceleration == "none":
            return None
        return (self.bond_scaling or BondScalingTable()).build()


@dataclass(frozen=True, kw_only=True)
class AcceleratedTable(AccelerationKeys):
    """A table of an accelerated KMC ensemble: ``acceleration`` is ``"bond-scaling"`` (the
    default; the table exists for it), plus the ensemble's ``replicas`` and ``budget``."""

    acceleration: Literal["bond-scaling"] = setting(
        "bond-scaling", "bond-symmetric rate scaling (the exact chain has its own table)"
    )
    replicas: int = setting(16, "replicas of the accelerated KMC", ge=1)
    budget: float | None = setting(None, "wall-clock seconds (default: no limit)", gt=0.0)


@dataclass(frozen=True, kw_only=True)
class StudyConfig:
    """The keys every study config has at its top level."""

    study: str = setting("", "the study that runs this config (see 'kinetic list')")
    seed: int = setting(0, "root seed of every random stream of the run", ge=0)

    def validate(self) -> None:
        model = getattr(self, "model", None)
        initial = getattr(self, "initial", None)
        if isinstance(model, ModelTable) and isinstance(initial, InitialTable):
            initial.build(model.build())


@dataclass(frozen=True, kw_only=True)
class EnsembleConfig(StudyConfig):
    """A study that runs a model from an initial state, observed at ``[times]``."""

    model: ModelTable = setting(doc="the model")
    initial: InitialTable = setting(doc="the initial state")
    times: TimesTable = setting(doc="observation times")


# ------------------------------------------------------------------ reading files
def load_config(path: str | Path, *, smoke: bool = False) -> dict:
    """Read a TOML config as a plain mapping; with ``smoke`` merge its ``[smoke]`` overrides."""
    config = read_toml(path)
    overrides = config.pop("smoke", {})
    if smoke:
        config = merge(config, overrides)
    return config


def load_settings(path: str | Path, schema: type, *, smoke: bool = False):
    """Read and check a TOML config against ``schema``; errors name the file.

    The ``[smoke]`` overrides are checked (keys and types) whether or not ``smoke`` is set,
    and with ``smoke`` the merged config is checked as a whole.
    """
    raw = read_toml(path)
    try:
        overrides = raw.pop("smoke", {})
        parse(schema, overrides, "smoke", partial=True)
        return parse(schema, merge(raw, overrides) if smoke else raw, also=("smoke",))
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def read_toml(path: str | Path) -> dict:
    """The TOML document at ``path`` as a plain mapping, ``[smoke]`` included."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file not found: {path}")
    try:
        with path.open("rb") as handle:
            return tomllib.load(handle)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"malformed TOML in {path}: {exc}") from None


def merge(base: Mapping, overrides: Mapping) -> dict:
    """Recursive dict merge; tables merge, everything else is replaced."""
    out = copy.deepcopy(dict(base))
    for key, value in overrides.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out
