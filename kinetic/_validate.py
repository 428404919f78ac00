"""Argument checks shared by the public API.

Every check raises ``ValueError`` whose message names the parameter and the allowed range, so a
user reading the message alone knows what to change.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from numbers import Integral, Real
from typing import Any

import numpy as np


def integer(name: str, value: object, *, minimum: int | None = None) -> int:
    """Return ``value`` as ``int``; refuse non-integers and values below ``minimum``."""
    if isinstance(value, bool) or not isinstance(value, Integral):
        raise ValueError(f"{name} must be an integer{_range_text(minimum, None)}, got {value!r}")
    value = int(value)
    if minimum is not None and value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value}")
    return value


def real(
    name: str,
    value: object,
    *,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    high_open: bool = False,
) -> float:
    """Return ``value`` as a finite ``float`` inside the stated interval."""
    if isinstance(value, bool) or not isinstance(value, Real):
        raise ValueError(f"{name} must be a real number{_interval(low, high, low_open, high_open)}")
    value = float(value)
    bad = not math.isfinite(value)
    if low is not None:
        bad |= value <= low if low_open else value < low
    if high is not None:
        bad |= value >= high if high_open else value > high
    if bad:
        raise ValueError(
            f"{name} must be a finite number{_interval(low, high, low_open, high_open)}, "
            f"got {value!r}"
        )
    return value


def times(name: str, values: object) -> np.ndarray:
    """Observation times: a non-empty 1-D array of finite, non-negative, increasing floats."""
    if values is None:
        raise ValueError(f"{name} is required: a non-empty 1-D sequence of times >= 0")
    arr = np.asarray(values, dtype=float)
    if arr.ndim == 0:
        arr = arr.reshape(1)
    if arr.ndim != 1 or arr.size == 0:
        raise ValueError(f"{name} must be a non-empty 1-D sequence of times >= 0")
    if not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ValueError(f"{name} must be finite and >= 0")
    if np.any(np.diff(arr) <= 0):
        raise ValueError(f"{name} must be strictly increasing")
    return arr


def setting_metadata(
    doc: str,
    *,
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
    increasing: bool = False,
) -> dict:
    """The metadata of a settings field: its one-line documentation and allowed range.  Both
    the library's settings classes (:func:`setting`, :func:`check_settings`) and the config
    schema of the studies (``kinetic.workflow.schema``) read it, so a TOML table can be made
    from a library class and each range is written once."""
    return {"doc": doc, "gt": gt, "ge": ge, "lt": lt, "le": le, "increasing": increasing}


def setting(default: Any, doc: str, **bounds: float | None) -> Any:
    """A field of a library settings dataclass: its default, documentation and range
    (``gt``, ``ge``, ``lt``, ``le``), checked by :func:`check_settings`."""
    return dataclasses.field(default=default, metadata=setting_metadata(doc, **bounds))


def check_settings(settings: object, owner: str) -> None:
    """Check every field of the frozen settings dataclass ``settings`` against its type
    (bool, int or float) and its range, and store the checked value; a ``ValueError`` names
    ``<owner>.<field>`` and the allowed range."""
    hints = typing.get_type_hints(type(settings))
    for field in dataclasses.fields(settings):
        meta, value, name = field.metadata, getattr(settings, field.name), f"{owner}.{field.name}"
        kind = hints[field.name]
        if kind is bool:
            if not isinstance(value, bool | np.bool_):
                raise ValueError(f"{name} must be True or False, got {value!r}")
            value = bool(value)
        elif kind is int:
            low = meta.get("ge")
            if meta.get("gt") is not None:
                low = math.floor(meta["gt"]) + 1
            value = integer(name, value, minimum=low)
        elif kind is float:
            low_open, high_open = meta.get("gt") is not None, meta.get("lt") is not None
            low = meta["gt"] if low_open else meta.get("ge")
            high = meta["lt"] if high_open else meta.get("le")
            value = real(name, value, low=low, high=high, low_open=low_open, high_open=high_open)
        object.__setattr__(settings, field.name, value)


def _range_text(minimum: int | None, maximum: int | None) -> str:
    if minimum is not None and maximum is None:
        return f" >= {minimum}"
    return ""


def _interval(low, high, low_open, high_open) -> str:
    if low is None and high is None:
        return ""
    if high is None:
        return f" {'>' if low_open else '>='} {low:g}"
    if low is None:
        return f" {'<' if high_open else '<='} {high:g}"
    left = "(" if low_open else "["
    right = ")" if high_open else "]"
    return f" in {left}{low:g}, {high:g}{right}"
