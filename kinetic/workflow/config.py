"""Declarative study configurations (TOML) turned into model objects.

A config is a TOML document; its ``[smoke]`` table, if any, holds overrides (same structure)
merged in by ``--smoke``.  The building blocks every study shares:

```toml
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

[kmc]                    # KMC settings a study reads (capacity, replicas, ...), and
acceleration = "bond-scaling"   # "none" (default: the exact chain) or "bond-scaling"

[kmc.bond_scaling]       # optional: kinetic.BondScaling fields (margin, reservoir, ...)
margin = 100.0

[protocol]               # optional; kind = "taps" | "ramp" | "steps"
kind = "taps"
x0 = 0.5
tau0 = 1.0
rest = 10.0
n_taps = 20
```
"""

from __future__ import annotations

import copy
import tomllib
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from ..acceleration import BondScaling
from ..model import Model
from ..protocol import Protocol

__all__ = [
    "ConfigError",
    "acceleration_from_config",
    "initial_from_config",
    "load_config",
    "merge",
    "model_from_config",
    "protocol_from_config",
    "require",
    "times_from_config",
]


class ConfigError(ValueError):
    """A configuration value is missing or invalid (the message names the key)."""


def load_config(path: str | Path, *, smoke: bool = False) -> dict:
    """Read a TOML config; with ``smoke`` merge its ``[smoke]`` overrides."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file not found: {path}")
    try:
        with path.open("rb") as handle:
            config = tomllib.load(handle)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"malformed TOML in {path}: {exc}") from None
    overrides = config.pop("smoke", {})
    if smoke:
        config = merge(config, overrides)
    return config


def merge(base: Mapping, overrides: Mapping) -> dict:
    """Recursive dict merge; tables merge, everything else is replaced."""
    out = copy.deepcopy(dict(base))
    for key, value in overrides.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def require(table: Mapping, key: str, where: str):
    if key not in table:
        raise ConfigError(f"missing key '{key}' in [{where}]")
    return table[key]


def model_from_config(table: Mapping, **changes) -> Model:
    """``[model]`` -> :class:`Model`; ``changes`` override keys (e.g. a sweep value)."""
    table = {**table, **changes}
    kind = table.get("kind", "monodisperse")
    n_planes = require(table, "n_planes", "model")
    x = require(table, "x", "model")
    if kind == "monodisperse":
        return Model.monodisperse(
            n_planes, x, alpha=table.get("alpha", 1.0), d0=table.get("d0", 1.0)
        )
    if kind == "bidisperse":
        return Model.bidisperse(
            n_planes, x, alpha=table.get("alpha", 2.0), x_big=table.get("x_big")
        )
    raise ConfigError(f"[model] kind must be 'monodisperse' or 'bidisperse', got {kind!r}")


def initial_from_config(model: Model, table: Mapping) -> np.ndarray:
    """``[initial]`` -> densities (n_species, n_planes): a uniform loose block at the bottom."""
    fill = float(table.get("fill", 0.6))
    if not 0.0 < fill <= 1.0:
        raise ConfigError(f"[initial] fill must be in (0, 1], got {fill}")
    planes = max(1, round(fill * model.n_planes))
    rho = np.zeros((model.n_species, model.n_planes))
    if model.n_species == 1:
        rho[0, :planes] = require(table, "density", "initial")
    else:
        rho[0, :planes] = require(table, "small_density", "initial")
        rho[1, :planes] = require(table, "big_density", "initial")
    return model.as_density(rho, "[initial]")


def times_from_config(table: Mapping) -> np.ndarray:
    """``[times]`` -> observation times (``values`` or log-spaced ``start, stop, count``)."""
    if "values" in table:
        return np.asarray(table["values"], dtype=float)
    start = float(require(table, "start", "times"))
    stop = float(require(table, "stop", "times"))
    count = int(require(table, "count", "times"))
    if not 0 < start < stop or count < 2:
        raise ConfigError("[times] needs 0 < start < stop and count >= 2")
    return np.logspace(np.log10(start), np.log10(stop), count)


def protocol_from_config(table: Mapping | None) -> Protocol | None:
    """``[protocol]`` -> :class:`Protocol` (None when absent)."""
    if not table:
        return None
    kind = require(table, "kind", "protocol")
    if kind == "taps":
        return Protocol.taps(
            require(table, "x0", "protocol"),
            require(table, "tau0", "protocol"),
            require(table, "rest", "protocol"),
            require(table, "n_taps", "protocol"),
        )
    if kind == "ramp":
        return Protocol.ramp(
            require(table, "levels", "protocol"),
            require(table, "dwell", "protocol"),
            table.get("cycles", 1),
        )
    if kind == "steps":
        return Protocol.steps(
            require(table, "switch_times", "protocol"), require(table, "x_values", "protocol")
        )
    raise ConfigError(f"[protocol] kind must be 'taps', 'ramp' or 'steps', got {kind!r}")


def acceleration_from_config(table: Mapping, where: str = "kmc") -> BondScaling | None:
    """``[kmc] acceleration`` (+ optional ``[kmc.bond_scaling]``) -> the ``acceleration``
    argument of :func:`kinetic.simulate_kmc`: None for ``"none"`` (the default)."""
    kind = table.get("acceleration", "none")
    if kind not in ("none", "bond-scaling"):
        raise ConfigError(f"[{where}] acceleration must be 'none' or 'bond-scaling', got {kind!r}")
    settings = table.get("bond_scaling", {})
    if not isinstance(settings, Mapping):
        raise ConfigError(f"[{where}.bond_scaling] must be a table of BondScaling settings")
    fields = set(BondScaling.__dataclass_fields__)
    unknown = set(settings) - fields
    if unknown:
        raise ConfigError(
            f"[{where}.bond_scaling] has unknown keys {sorted(unknown)}; allowed: "
            f"{', '.join(sorted(fields))}"
        )
    if kind == "none":
        return None
    try:
        return BondScaling(**settings)
    except ValueError as exc:
        raise ConfigError(f"[{where}.bond_scaling] {exc}") from None
