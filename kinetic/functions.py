"""Deprecated location: the contents of this module moved to :mod:`kinetic.activity_mobility`.

Importing a name from here still works for one release, with a ``DeprecationWarning``.
"""

from ._moved import redirect

__getattr__ = redirect("kinetic.functions", "kinetic.activity_mobility")
