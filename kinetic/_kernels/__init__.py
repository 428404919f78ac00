"""Compiled kernels: pure ``@njit(cache=True)`` functions on arrays.

No validation, no I/O, no Python callables; the public layer validates, allocates and seeds.
"""
