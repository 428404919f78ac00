"""Old module names kept for one release: a module that moved leaves a stub whose names
resolve in the new module, with a ``DeprecationWarning`` naming where to import them from."""

from __future__ import annotations

import importlib
import warnings
from collections.abc import Callable


def redirect(old: str, new: str) -> Callable[[str], object]:
    """The module ``__getattr__`` of the stub left at ``old``: every name is looked up in
    ``new`` (an ``AttributeError`` for names it lacks), with a ``DeprecationWarning``."""

    def __getattr__(name: str) -> object:
        value = getattr(importlib.import_module(new), name)
        warnings.warn(
            f"{old} moved to {new}: import {name} from {new} (or from kinetic)",
            DeprecationWarning,
            stacklevel=2,
        )
        return value

    return __getattr__
