"""Compiled kernels: pure ``@njit(cache=True)`` functions on arrays.

No validation, no I/O, no Python callables; the public layer validates, allocates and seeds.

Numba's on-disk cache of every kernel is keyed by the sources of all the kernel modules
(:mod:`._cache`), installed here, before any kernel module is imported: the composition
kernel inlines helpers of :mod:`.kmc`, and an edit of ``kmc.py`` then recompiles it too,
instead of loading it with the old helpers.  :data:`SOURCE_DIGEST` is the kernels' version
(it is part of every checkpoint's and study run's fingerprint).
"""

from ._cache import SOURCE_DIGEST, install

install()

__all__ = ["SOURCE_DIGEST"]
