"""Old spellings kept for one release, each with a ``DeprecationWarning`` saying what to write
instead: a module that moved leaves a stub whose names resolve in the new module
(:func:`redirect`), and a parameter that became keyword-only still accepts its old position
(:func:`keyword_only`)."""

from __future__ import annotations

import functools
import importlib
import inspect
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


def keyword_only(*names: str) -> Callable[[Callable], Callable]:
    """Decorator for a function whose parameters ``names`` (in this order) became keyword-only:
    a call still passing them by position after the positional parameters (the old spelling)
    works for one release, with a ``DeprecationWarning`` saying what to write instead."""

    def decorate(fn: Callable) -> Callable:
        kinds = (inspect.Parameter.POSITIONAL_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD)
        n_positional = sum(
            p.kind in kinds for p in inspect.signature(fn).parameters.values()
        )  # fmt: skip

        @functools.wraps(fn)
        def wrapper(*args, **kwargs):
            extra = args[n_positional:]
            if extra:
                if len(extra) > len(names):
                    raise TypeError(
                        f"{fn.__name__}() takes {n_positional} positional arguments but "
                        f"{len(args)} were given"
                    )
                for name, value in zip(names, extra, strict=False):
                    if name in kwargs:
                        raise TypeError(f"{fn.__name__}() got multiple values for {name!r}")
                    kwargs[name] = value
                moved = names[: len(extra)]
                warnings.warn(
                    f"{fn.__name__}: pass {' and '.join(moved)} by keyword "
                    f"({', '.join(f'{name}=...' for name in moved)}): passing by position is "
                    "deprecated and stops working in the next release",
                    DeprecationWarning,
                    stacklevel=2,
                )
            return fn(*args[:n_positional], **kwargs)

        return wrapper

    return decorate
