"""Deprecated location: the contents of this module moved to :mod:`kinetic.theory.exact_law`.

Importing a name from here still works for one release, with a ``DeprecationWarning``.
"""

from ._moved import redirect

__getattr__ = redirect("kinetic.product_measure", "kinetic.theory.exact_law")
