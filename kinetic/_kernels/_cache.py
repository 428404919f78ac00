"""Numba's on-disk cache of the kernels, keyed by the sources of *every* kernel module.

Numba caches a compiled function in an index file (``*.nbi``) stamped with its own source
file only, and its index key hashes the function's own bytecode only.  A kernel that inlines
or calls a helper of another file (``kmc_composition`` inlines ``_hop_rate``, ``_plane_rate``,
``_pick_channel``, ``_move_grain`` and ``_after_scaled_move`` of ``kmc.py``) compiles that
helper into its own cache entry, so after an edit of ``kmc.py`` (or a ``git pull`` in an
editable install) Numba would load the composition kernel with the *old* helpers while the
tree kernel, in ``kmc.py`` itself, recompiles: two algorithms running different chains.

:func:`install` registers a cache locator, ahead of Numba's own, for the functions defined
in this package: it delegates the cache directory to the locator Numba would have chosen
(``__pycache__`` beside the module, ``NUMBA_CACHE_DIR``, or the user-wide cache) and stamps
every index with :data:`SOURCE_DIGEST`, the SHA-256 of all ``_kernels/*.py`` sources.  Numba
discards an index whose stamp differs from the current one (and recompiles), so a kernel
compiled from other sources of any kernel file is never loaded.  The stamp is written by
Numba itself, into each index, atomically: two processes starting at once (pytest-xdist)
each compile or load entries stamped with their own sources, and a process still running old
sources can only write entries that newer sources ignore.  Editing any kernel file therefore
recompiles every kernel once (a few tens of seconds), never runs stale code.

The hook uses Numba's locator list (``numba.core.caching.CacheImpl._locator_classes``, named
``_CacheImpl`` before Numba 0.61), which is not public API: if it is missing, or
``NUMBA_CACHE_LOCATOR_CLASSES`` overrides it, :func:`install` warns that the cache may run
stale kernels and how to clear it.
"""

from __future__ import annotations

import hashlib
import warnings
from pathlib import Path

__all__ = ["SOURCE_DIGEST", "install", "source_digest"]

_HERE = Path(__file__).resolve().parent


def source_digest(directory: Path = _HERE) -> str:
    """SHA-256 over the names and contents of the ``*.py`` files of ``directory``, in name
    order: the version of the kernels."""
    hasher = hashlib.sha256()
    for path in sorted(Path(directory).glob("*.py")):
        data = path.read_bytes()
        hasher.update(f"{path.name}\0{len(data)}\0".encode())
        hasher.update(data)
    return hasher.hexdigest()


#: the digest of the kernel sources this process imported
SOURCE_DIGEST = source_digest()


def _in_package(py_file: str) -> bool:
    try:
        return Path(py_file).resolve().parent == _HERE
    except (OSError, TypeError, ValueError):
        return False


def _locator_class(base, impl):
    class KernelSourcesLocator(base):
        """Numba's own locator for a kernel file, with every kernel source in its stamp."""

        def __init__(self, inner):
            self._inner = inner

        def ensure_cache_path(self):
            return self._inner.ensure_cache_path()

        def get_cache_path(self):
            return self._inner.get_cache_path()

        def get_source_stamp(self):
            return ("kinetic-kernel-sources", SOURCE_DIGEST)

        def get_disambiguator(self):
            return self._inner.get_disambiguator()

        @classmethod
        def from_function(cls, py_func, py_file):
            if not _in_package(py_file):
                return None
            for other in impl._locator_classes:
                if other is cls:
                    continue
                inner = other.from_function(py_func, py_file)
                if inner is not None:
                    return cls(inner)
            return None

    return KernelSourcesLocator


def install() -> bool:
    """Put the kernel-sources locator first in Numba's locator list (once); False, with a
    warning, when this Numba offers no such list."""
    from numba.core import caching, config

    impl = getattr(caching, "CacheImpl", None) or getattr(caching, "_CacheImpl", None)
    base = getattr(caching, "_CacheLocator", None)
    classes = getattr(impl, "_locator_classes", None)
    overridden = bool(getattr(config, "CACHE_LOCATOR_CLASSES", None))
    if base is None or not isinstance(classes, list) or overridden:
        warnings.warn(
            "kinetic cannot key Numba's kernel cache by the kernel sources with this Numba "
            "(no locator list, or NUMBA_CACHE_LOCATOR_CLASSES is set): after editing a file of "
            "kinetic/_kernels, delete the cache (find kinetic -name '*.nb[ic]' -delete), or a "
            "kernel may run with the old helpers",
            RuntimeWarning,
            stacklevel=2,
        )
        return False
    if not any(getattr(c, "__name__", "") == "KernelSourcesLocator" for c in classes):
        classes.insert(0, _locator_class(base, impl))
    return True
