"""Built-in studies: one TOML config and one module per study (installed as kinetic.experiments).

Each study module defines ``DESCRIPTION`` (one line: what it shows) and ``run(ctx)`` which
writes tidy CSV files through the :class:`kinetic.workflow.runs.RunContext`.  The figures are
drawn by the twin module of the same name in :mod:`kinetic.analysis` from those CSV files alone.
"""

from __future__ import annotations

import difflib
import importlib
from importlib import resources
from pathlib import Path

STUDIES = (
    "kmc_vs_ode",
    "compaction",
    "segregation",
    "lyapunov",
    "stationary",
    "annealing",
    "continuum",
    "sweep",
)
DEFAULT_STUDY = "kmc_vs_ode"


def study_module(name: str):
    """The module implementing study ``name``."""
    if name not in STUDIES:
        raise ValueError(unknown_study(name))
    return importlib.import_module(f"{__name__}.{name}")


def unknown_study(name: str) -> str:
    """The one-line refusal of a study name that is not built in, with the nearest name."""
    near = difflib.get_close_matches(str(name), list(STUDIES), n=1)
    hint = f"did you mean {near[0]!r}? " if near else ""
    return f"unknown study {name!r}; {hint}built-in studies: {', '.join(STUDIES)}"


def config_path(name: str) -> Path:
    """The built-in TOML config of study ``name``."""
    study_module(name)
    return Path(str(resources.files(__name__).joinpath(f"{name}.toml")))
