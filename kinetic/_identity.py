"""What identifies a run: content digests of user functions, and structured fingerprints.

A checkpoint (:func:`kinetic.simulate_kmc`) and a study run (``kinetic run``) resume only
under the very computation that wrote them.  Their fingerprints are dicts of named *parts*
(model parameters, each function, seed, settings, the package version, the kernel sources),
so a mismatch names what changed (:func:`changes`).

User functions are identified by their content, never by their name (every lambda is called
``"<lambda>"``): :func:`content_digest` hashes a function's bytecode, constants, the names it
uses, its defaults, the values its closure captured and the values of the globals its code
reads, recursively through nested code, closures and the functions it calls.  Numbers,
strings, arrays and containers of them are hashed by value; modules, and the functions and
classes of installed libraries (the standard library, site-packages) and of kinetic, by their
qualified name; instances of user classes by their class (its methods' code) and their
attributes, library objects by their pickle.  What can be none of these is refused with a
``ValueError`` naming the part.  Not covered: state a function reaches other than through its
closure, defaults and globals (e.g. a file it reads).
"""

from __future__ import annotations

import functools
import hashlib
import pickle
import sys
import sysconfig
import types
from collections.abc import Mapping
from pathlib import Path

import numpy as np

__all__ = ["changes", "content_digest"]

_LIBRARY_ROOTS = tuple(
    str(Path(p).resolve())
    for key in ("stdlib", "platstdlib", "purelib", "platlib")
    if (p := sysconfig.get_paths().get(key))
)


def content_digest(obj: object, what: str = "function") -> str:
    """SHA-256 of ``obj`` by content (see the module docstring); ``what`` names it in the
    ``ValueError`` raised when some part of it can be identified neither way."""
    return hashlib.sha256(repr(_canon(obj, what, {})).encode()).hexdigest()


def _library(module_name: str | None) -> bool:
    """True for a module of the standard library, of an installed package or of kinetic
    itself (whose version and kernel digest are parts of every fingerprint)."""
    if not module_name:
        return False
    if module_name in sys.builtin_module_names or module_name == "builtins":
        return True
    if module_name == "kinetic" or module_name.startswith("kinetic."):
        return True
    module = sys.modules.get(module_name)
    file = getattr(module, "__file__", None)
    if file is None:
        return module is not None and module_name != "__main__"
    return str(Path(file).resolve()).startswith(_LIBRARY_ROOTS)


def _qualified(obj) -> tuple:
    return (getattr(obj, "__module__", None), getattr(obj, "__qualname__", repr(type(obj))))


def _canon(obj, where: str, seen: dict):
    """A deterministic, repr-able description of ``obj``'s content."""
    if obj is None or isinstance(obj, bool | int | str | bytes):
        return (type(obj).__name__, obj)
    if isinstance(obj, float):
        return ("float", obj.hex())
    if isinstance(obj, complex):
        return ("complex", obj.real.hex(), obj.imag.hex())
    if isinstance(obj, np.generic) and not isinstance(obj, np.object_):
        return ("numpy", obj.dtype.str, obj.tobytes().hex())
    if isinstance(obj, np.ndarray) and obj.dtype != object:
        data = hashlib.sha256(np.ascontiguousarray(obj).tobytes()).hexdigest()
        return ("ndarray", obj.dtype.str, obj.shape, data)
    key = id(obj)
    if key in seen:  # met before: a cycle (a recursive function) or a shared part
        return ("seen", seen[key][0])
    seen[key] = (len(seen), obj)  # holding obj keeps its id from being reused
    return _canon_object(obj, where, seen)


def _canon_object(obj, where: str, seen: dict):
    if isinstance(obj, np.ndarray):  # object arrays
        return ("ndarray-object", obj.shape, [_canon(v, where, seen) for v in obj.ravel()])
    if isinstance(obj, tuple | list):
        return (type(obj).__name__, [_canon(v, f"{where}[{i}]", seen) for i, v in enumerate(obj)])
    if isinstance(obj, set | frozenset):
        return (type(obj).__name__, sorted(repr(_canon(v, where, seen)) for v in obj))
    if isinstance(obj, Mapping):
        items = [(repr(_canon(k, where, seen)), _canon(v, f"{where}[{k!r}]", seen))
                 for k, v in obj.items()]  # fmt: skip
        return ("mapping", _qualified(type(obj)), sorted(items, key=lambda kv: kv[0]))
    if isinstance(obj, types.CodeType):
        return _canon_code(obj, where, seen)
    if isinstance(obj, types.ModuleType):
        return ("module", obj.__name__)
    if isinstance(obj, types.FunctionType):
        if _library(obj.__module__):
            return ("library-function", _qualified(obj))
        return _canon_function(obj, where, seen)
    if isinstance(obj, np.ufunc | types.BuiltinFunctionType | types.BuiltinMethodType):
        return ("builtin", getattr(obj, "__module__", None) or "numpy", obj.__name__)
    if isinstance(obj, types.MethodType):
        return ("method", _canon(obj.__func__, where, seen), _canon(obj.__self__, where, seen))
    if isinstance(obj, functools.partial):
        parts = (obj.func, obj.args, obj.keywords)
        return ("partial", [_canon(p, f"{where} (partial)", seen) for p in parts])
    if isinstance(obj, staticmethod | classmethod):
        return (type(obj).__name__, _canon(obj.__func__, where, seen))
    if isinstance(obj, property):
        return ("property", [_canon(f, where, seen) for f in (obj.fget, obj.fset, obj.fdel)])
    if isinstance(obj, type):
        return _canon_type(obj, where, seen)
    if isinstance(obj, np.vectorize):
        parts = (obj.pyfunc, obj.otypes, sorted(map(str, obj.excluded)), obj.signature)
        return ("vectorize", [_canon(p, where, seen) for p in parts])
    py_func = getattr(obj, "py_func", None)  # a Numba dispatcher
    if isinstance(py_func, types.FunctionType):
        return ("jit", _canon(py_func, where, seen))
    wrapped = getattr(obj, "__wrapped__", None)  # functools.lru_cache and the like
    if wrapped is not None and callable(obj):
        return ("wrapper", _qualified(type(obj)), _canon(wrapped, where, seen))
    return _canon_instance(obj, where, seen)


def _canon_code(code: types.CodeType, where: str, seen: dict):
    consts = [_canon(c, where, seen) for c in code.co_consts]
    return (
        "code",
        code.co_argcount, code.co_posonlyargcount, code.co_kwonlyargcount, code.co_flags,
        hashlib.sha256(code.co_code).hexdigest(),
        hashlib.sha256(getattr(code, "co_exceptiontable", b"")).hexdigest(),
        consts, code.co_names,
    )  # fmt: skip


def _global_names(code: types.CodeType) -> set[str]:
    names = set(code.co_names)
    for const in code.co_consts:
        if isinstance(const, types.CodeType):
            names |= _global_names(const)
    return names


def _canon_function(fn: types.FunctionType, where: str, seen: dict):
    label = f"{where} ({fn.__qualname__})"
    closure = [
        _canon(_cell(cell), f"{label}, captured {name!r}", seen)
        for name, cell in zip(fn.__code__.co_freevars, fn.__closure__ or (), strict=True)
    ]
    globals_ = [
        (name, _canon(fn.__globals__[name], f"{label}, global {name!r}", seen))
        for name in sorted(_global_names(fn.__code__))
        if name in fn.__globals__
    ]
    return (
        "function",
        _canon_code(fn.__code__, label, seen),
        _canon(fn.__defaults__, f"{label}, defaults", seen),
        _canon(fn.__kwdefaults__, f"{label}, defaults", seen),
        closure,
        globals_,
    )


def _cell(cell):
    try:
        return cell.cell_contents
    except ValueError:  # an empty cell
        return ("empty cell",)


#: what of a user class's body enters its identity: its methods and plain class attributes
_CLASS_BODY = (
    types.FunctionType, staticmethod, classmethod, property,
    int, float, complex, str, bytes, tuple, np.ndarray, np.generic,
)  # fmt: skip


def _canon_type(cls: type, where: str, seen: dict):
    if _library(cls.__module__):
        return ("library-type", _qualified(cls))
    body = [
        (name, _canon(value, f"{where} (class {cls.__qualname__}.{name})", seen))
        for name, value in sorted(vars(cls).items())
        if isinstance(value, _CLASS_BODY)
    ]
    bases = [_canon(base, where, seen) for base in cls.__bases__ if base is not object]
    return ("type", _qualified(cls), bases, body)


def _canon_instance(obj, where: str, seen: dict):
    """A user class's instance by its class (methods included) and attributes; a library
    object by its pickle (libraries pickle their state), else by its attributes."""
    cls = type(obj)
    state = getattr(obj, "__dict__", None)
    library = _library(cls.__module__)
    if library or not isinstance(state, dict):
        try:
            data = pickle.dumps(obj, protocol=4)
        except Exception as exc:
            if not isinstance(state, dict):
                raise ValueError(
                    f"{where}: cannot identify it by its content, so a checkpoint or run could "
                    f"not tell it from another: it holds a {cls.__module__}.{cls.__qualname__}, "
                    f"which has no attributes to hash and cannot be pickled ({exc}); capture "
                    f"plain numbers or arrays instead"
                ) from None
        else:
            return ("pickle", _qualified(cls), hashlib.sha256(data).hexdigest())
    canon = [(name, _canon(v, f"{where}.{name}", seen)) for name, v in sorted(state.items())]
    return ("object", _canon(cls, where, seen), canon)


def changes(saved: object, current: object) -> list[str]:
    """The parts of fingerprint ``current`` (a dict of parts) that differ in ``saved``, as
    phrases (empty when they agree).  A ``saved`` that is no dict (a fingerprint of an older
    kinetic) gives one phrase saying so."""
    if saved == current:
        return []
    if not isinstance(current, Mapping):
        return ["its fingerprint differs"]
    if not isinstance(saved, Mapping):
        return [
            "its fingerprint is from an older kinetic, a bare digest that names no model, "
            "function or kernel version, so it cannot be checked against this run"
        ]
    out = []
    for part in sorted(set(saved) | set(current), key=str):
        before, now = saved.get(part), current.get(part)
        if before == now:
            continue
        if before is None:
            out.append(f"{part} is new (the file has none)")
        elif now is None:
            out.append(f"{part} is gone")
        elif isinstance(now, str) and len(now) == 64 and set(now) <= set("0123456789abcdef"):
            why = "code or captured values differ" if _is_function(part) else "content differs"
            out.append(f"{part} changed ({why})")
        else:
            out.append(f"{part} changed ({_short(before)} -> {_short(now)})")
    return out


def _is_function(part: object) -> bool:
    return str(part).startswith(("activity ", "mobility "))


def _short(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."
