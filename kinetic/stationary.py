"""Deprecated location: the contents of this module moved to :mod:`kinetic.theory.mean_field`.

Importing a name from here still works for one release, with a ``DeprecationWarning``.
"""

from ._moved import redirect

__getattr__ = redirect("kinetic.stationary", "kinetic.theory.mean_field")
