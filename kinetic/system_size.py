"""Deprecated location: the contents of this module moved to :mod:`kinetic.theory.linear_noise`.

Importing a name from here still works for one release, with a ``DeprecationWarning``.
"""

import importlib as _importlib
import warnings as _warnings

_NEW = "kinetic.theory.linear_noise"


def __getattr__(name: str):
    value = getattr(_importlib.import_module(_NEW), name)  # AttributeError for unknown names
    _warnings.warn(
        f"kinetic.system_size moved to {_NEW}: import {name} from {_NEW} (or from kinetic)",
        DeprecationWarning,
        stacklevel=2,
    )
    return value
