"""Compiled kernels: pure ``@njit(cache=True)`` functions on arrays.

No validation, no I/O, no Python callables; the public layer validates, allocates and seeds.

Numba's on-disk cache of a function is invalidated by changes to that function's own file
only.  The composition kernel inlines helpers from :mod:`.kmc`, so after editing ``kmc.py``
in a checkout delete the cache (``find kinetic -name '*.nb[ic]' -delete``) before timing or
testing; a fresh install compiles everything anew.
"""
