"""Deprecated location: the contents of this module moved to :mod:`kinetic.theory.linear_noise`.

Importing a name from here still works for one release, with a ``DeprecationWarning``.
"""

from ._moved import redirect

__getattr__ = redirect("kinetic.system_size", "kinetic.theory.linear_noise")
