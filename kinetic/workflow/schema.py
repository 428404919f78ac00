"""Declared schemas of study configs: one frozen dataclass per TOML table.

A study declares its config as a tree of frozen, keyword-only dataclasses: each field is a key
(its type annotation says what TOML value it takes, :func:`setting` gives its default, its
one-line documentation and its range) and each dataclass-typed field is a sub-table.
:func:`parse` turns a TOML mapping into that tree and refuses, in one line naming the key, the
table and the nearest valid key:

* a key or table the schema does not declare (``"unknown key 'aplha' in [model]; did you
  mean 'alpha'?"``), or one it lists in its ``MOVED`` class attribute (key -> the sub-table
  it belongs in: ``"key 'margin' belongs in the sub-table [accelerated.bond_scaling], not in
  [accelerated]"``);
* a value of the wrong type (a string where an integer is expected, 64.0 for an integer, a
  table for a number, ...) or outside its range;
* a missing required key;
* whatever a table's ``validate`` hook refuses (cross-key rules, e.g. building the model).

Supported annotations: ``bool``, ``int``, ``float`` (an integer is accepted), ``str``,
``Literal[...]``, ``tuple[T, ...]`` (a TOML array), ``T | None`` (None = the key is absent),
a schema dataclass (a sub-table) and ``dict[str, tuple]`` (a table of arrays, e.g. a sweep
grid).  :func:`to_dict` is the inverse of :func:`parse` (None fields are left out), and
:func:`render` writes a complete, commented TOML document of a config.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import types
import typing
from collections.abc import Mapping
from itertools import pairwise
from typing import Any, Literal, Union

from .. import _validate

__all__ = ["ConfigError", "describe", "parse", "render", "setting", "to_dict"]


class ConfigError(ValueError):
    """A configuration value is missing or invalid (the message names the key and table)."""


def setting(
    default: Any = dataclasses.MISSING,
    doc: str = "",
    *,
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
    increasing: bool = False,
    factory: Any = dataclasses.MISSING,
) -> Any:
    """A schema field: ``default`` (omit for a required key), its documentation and range.

    The bounds apply to a number, or to every element of an array; ``increasing`` asks an
    array to be strictly increasing.  ``factory`` builds the default of a sub-table.
    """
    metadata = _validate.setting_metadata(doc, gt=gt, ge=ge, lt=lt, le=le, increasing=increasing)
    if factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=factory, metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


# ------------------------------------------------------------------ parsing
def parse(
    schema: type, raw: Any, where: str = "", *, partial: bool = False, also: tuple[str, ...] = ()
) -> Any:
    """``raw`` (a TOML mapping) checked against ``schema`` and turned into its dataclass.

    Parameters
    ----------
    schema : dataclass type
        The table's schema.
    raw : mapping
        The TOML table.
    where : str
        The table's dotted name in the document ("" for the top level), used in messages.
    partial : bool
        Check only the keys that are present (unknown keys, types, ranges), require none and
        return a plain dict: for override tables such as ``[smoke]``.
    also : tuple of str
        Names valid in this table but read elsewhere (e.g. ``smoke``): suggested for a
        misspelt key, never accepted here.

    Raises
    ------
    ConfigError
        Naming the key, the table and, for an unknown key, the nearest valid one.
    """
    if not isinstance(raw, Mapping):
        raise ConfigError(f"{_table(where)} must be a table, got {_shown(raw)}")
    fields = {f.name: f for f in dataclasses.fields(schema)}
    hints = typing.get_type_hints(schema)
    moved = getattr(schema, "MOVED", {})
    for key, value in raw.items():
        if key in moved and key not in fields:
            new = _join(where, moved[key])
            raise ConfigError(
                f"key '{key}' belongs in the sub-table [{new}], not in {_table(where)}"
            )
        if key not in fields:
            raise ConfigError(_unknown(key, value, where, [*fields, *also]))
    values: dict[str, Any] = {}
    for name, field in fields.items():
        if name in raw:
            values[name] = _coerce(hints[name], raw[name], where, name, field, partial)
        elif not partial and _required(field):
            place = f"in [{where}]" if where else "at the top level"
            raise ConfigError(f"missing key '{name}' {place}: {_doc(field)}")
    if partial:
        return values
    try:
        table = schema(**values)
    except (TypeError, ValueError) as exc:  # a library dataclass's own checks
        raise ConfigError(f"{_table(where)} {_message(exc)}") from None
    validate = getattr(table, "validate", None)
    if validate is not None:
        try:
            validate()
        except ConfigError:
            raise
        except ValueError as exc:
            raise ConfigError(f"{_table(where)} {_message(exc)}") from None
    return table


def _coerce(annotation, value, where: str, name: str, field, partial: bool):
    """``value`` of key ``name`` as ``annotation`` says, or a ConfigError."""
    label = f"{_table(where)} {name}"
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin in (Union, types.UnionType):
        inner = [a for a in args if a is not type(None)]
        return _coerce(inner[0], value, where, name, field, partial)
    if dataclasses.is_dataclass(annotation):
        return parse(annotation, value, _join(where, name), partial=partial)
    if origin is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(f"{_table(_join(where, name))} must be a table, got {_shown(value)}")
        out = {}
        for key, item in value.items():
            if not isinstance(item, list) or not item:
                raise ConfigError(
                    f'{_table(_join(where, name))} "{key}" must be a non-empty array of '
                    f"values, got {_shown(item)}"
                )
            out[key] = tuple(item)
        return out
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{label} must be an array, got {_shown(value)}")
        if not value:
            raise ConfigError(f"{label} must be a non-empty array")
        items = tuple(_scalar(args[0], v, f"{label}[{i}]", field) for i, v in enumerate(value))
        if field.metadata.get("increasing") and any(b <= a for a, b in pairwise(items)):
            raise ConfigError(f"{label} must be strictly increasing, got {list(items)}")
        return items
    return _scalar(annotation, value, label, field)


def _scalar(annotation, value, label: str, field):
    origin = typing.get_origin(annotation)
    if origin is Literal:
        choices = typing.get_args(annotation)
        if value not in choices or not isinstance(value, str):
            near = difflib.get_close_matches(str(value), choices, n=1)
            hint = f"; did you mean {near[0]!r}?" if near else ""
            options = ", ".join(repr(c) for c in choices)
            raise ConfigError(f"{label} must be one of {options}, got {_shown(value)}{hint}")
        return value
    if annotation is Any:
        return value
    if annotation is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{label} must be true or false, got {_shown(value)}")
        return value
    if annotation is str:
        if not isinstance(value, str):
            raise ConfigError(f"{label} must be a string, got {_shown(value)}")
        return value
    if annotation is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{label} must be an integer{_bounds(field)}, got {_shown(value)}")
        _check_range(value, label, field, "an integer")
        return value
    if annotation is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{label} must be a number{_bounds(field)}, got {_shown(value)}")
        value = float(value)
        if math.isnan(value):
            raise ConfigError(f"{label} must be a number{_bounds(field)}, got nan")
        _check_range(value, label, field, "a number")
        return value
    raise TypeError(f"schema annotation {annotation!r} of {label} is not supported")


def _check_range(value, label: str, field, kind: str) -> None:
    meta = field.metadata
    bad = (
        (meta.get("gt") is not None and not value > meta["gt"])
        or (meta.get("ge") is not None and not value >= meta["ge"])
        or (meta.get("lt") is not None and not value < meta["lt"])
        or (meta.get("le") is not None and not value <= meta["le"])
    )
    if bad:
        raise ConfigError(f"{label} must be {kind}{_bounds(field)}, got {value!r}")


def _bounds(field) -> str:
    meta = field.metadata
    parts = [
        f"{symbol} {meta[key]:g}"
        for key, symbol in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<="))
        if meta.get(key) is not None
    ]
    return (" " + " and ".join(parts)) if parts else ""


def _unknown(key: str, value, where: str, allowed: list[str]) -> str:
    if isinstance(value, Mapping):
        near = difflib.get_close_matches(key, allowed, n=1)
        hint = f"did you mean [{_join(where, near[0])}]?" if near else f"keys: {', '.join(allowed)}"
        return f"unknown table [{_join(where, key)}]; {hint}"
    near = difflib.get_close_matches(key, allowed, n=1)
    hint = f"did you mean '{near[0]}'?" if near else f"allowed: {', '.join(allowed)}"
    place = f"in [{where}]" if where else "at the top level"
    return f"unknown key '{key}' {place}; {hint}"


def _required(field) -> bool:
    return field.default is dataclasses.MISSING and field.default_factory is dataclasses.MISSING


def _doc(field) -> str:
    return field.metadata.get("doc", "") or "required"


def _table(where: str) -> str:
    return f"[{where}]" if where else "the top level"


def _join(where: str, name: str) -> str:
    return f"{where}.{name}" if where else name


def _message(exc: Exception) -> str:
    return str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__


def _shown(value) -> str:
    kind = {bool: "a boolean", int: "an integer", float: "a number", str: "a string"}
    for cls, name in kind.items():
        if type(value) is cls:
            return f"{value!r} ({name})"
    if isinstance(value, Mapping):
        return "a table"
    if isinstance(value, list | tuple):
        return "an array"
    return repr(value)


# ------------------------------------------------------------------ back to TOML
def to_dict(table: Any) -> dict:
    """The plain TOML mapping of a parsed table (None fields left out; arrays as lists)."""
    out: dict[str, Any] = {}
    for field in dataclasses.fields(table):
        value = getattr(table, field.name)
        if value is None:
            continue
        out[field.name] = _plain(value)
    return out


def _plain(value):
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return to_dict(value)
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    return value


def describe(schema: type, field_name: str) -> str:
    """The documentation of ``field_name`` of ``schema``, with its range."""
    field = {f.name: f for f in dataclasses.fields(schema)}[field_name]
    annotation = typing.get_type_hints(schema)[field_name]
    options = (annotation, *typing.get_args(annotation))
    choices = [a for a in options if typing.get_origin(a) is Literal]
    text = _doc(field)
    if choices:
        text += "; one of " + ", ".join(repr(c) for c in typing.get_args(choices[0]))
    if _bounds(field):
        text += f" (range:{_bounds(field)})"
    return text


def render(table: Any, *, header: str = "", where: str = "") -> str:
    """A TOML document of ``table`` with every key commented (its doc and range).

    Keys at None are written as comments (``# key = ...`` : unset, the documented default
    applies); sub-tables follow their table's keys.
    """
    lines: list[str] = [f"# {line}".rstrip() for line in header.splitlines()] if header else []
    subtables = []
    hints = typing.get_type_hints(type(table))
    if where:
        lines.append(f"\n[{where}]")
    for field in dataclasses.fields(table):
        value = getattr(table, field.name)
        is_table = dataclasses.is_dataclass(value) or _is_table_type(hints[field.name])
        if is_table:
            subtables.append((field, value))
            continue
        lines.append(f"# {describe(type(table), field.name)}")
        if value is None:
            lines.append(f"# {field.name} =   (unset)")
        else:
            lines.append(f"{field.name} = {toml_value(value)}")
    for field, value in subtables:
        name = _join(where, field.name)
        if value is None:
            lines.append(f"\n# [{name}]   (optional table, absent): {_doc(field)}")
        elif isinstance(value, Mapping):
            lines.append(f"\n[{name}]   # {_doc(field)}")
            lines.extend(f"{toml_key(k)} = {toml_value(v)}" for k, v in value.items())
        else:
            lines.append(f"\n# {_doc(field)}")
            lines.append(render(value, where=name).lstrip("\n"))
    return "\n".join(lines)


def _is_table_type(annotation) -> bool:
    args = [a for a in typing.get_args(annotation) if a is not type(None)]
    candidates = [annotation, *args]
    return any(dataclasses.is_dataclass(a) or typing.get_origin(a) is dict for a in candidates)


def toml_key(key: str) -> str:
    """``key`` as a TOML key: bare when it can be, else quoted."""
    bare = key and all(c.isascii() and (c.isalnum() or c in "_-") for c in key)
    return key if bare else toml_value(key)


def toml_value(value) -> str:
    """``value`` (bool, int, float, str or an array of them) as a TOML value."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        escaped = value.replace("\\", "\\\\").replace('"', '\\"')
        return f'"{escaped}"'
    if isinstance(value, tuple | list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} as TOML")
