"""Backends: loading one, finding its functions, and calling them safely (GOLD-5, GOLD-12, GOLD-13).

A backend is any object laid out like deformer_ref: `backend.attention.multi_head_attention`
by attribute access, or nested mappings `{"attention": {"multi_head_attention": fn}}`.
Optional hook: a callable `backend.set_profile(profile)` is called once before a run with the
tolerance profile ("float64" | "float32" | "bfloat16"), so one backend can pick its precision.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib
import os
import sys
import threading

import numpy as np

from ..mano import MANOModel


def one_line(text, limit=500) -> str:
    """A reason fit for one report line: printable characters only (newlines, NUL, escapes and lone
    surrogates replaced), at most `limit` characters."""
    text = str(text).encode("utf-8", "backslashreplace").decode("utf-8")
    text = "".join(ch if ch.isprintable() else " " for ch in text)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def describe(exc) -> str:
    """'Type: message' of an exception, on one printable line."""
    try:
        msg = str(exc)
    except BaseException:  # a hostile __str__
        msg = "(unprintable)"
    return one_line(f"{type(exc).__name__}: {msg}" if msg else type(exc).__name__)


def name_of(backend) -> str:
    """A label for a backend object (its __name__, else its type's name), whatever its __getattr__ does."""
    if isinstance(backend, dict):
        return "dict backend"
    name = getattr(type(backend), "__name__", "backend")
    try:
        got = object.__getattribute__(backend, "__name__")
    except BaseException:  # no __name__ of its own, or a hostile descriptor
        return name
    return got if isinstance(got, str) else name


class BackendLoadError(Exception):
    """The backend spec could not be imported or resolved."""


def load_backend(spec):
    """'pkg.module:attr' (attr may be dotted) or 'pkg.module' -> the backend object.

    The current directory is put first on sys.path (as `python -m` does), so a backend next to
    the caller loads, and imports its own modules later, without being installed.
    """
    if not isinstance(spec, str):
        return spec
    mod, _, attr = spec.partition(":")
    if os.getcwd() not in sys.path:
        sys.path.insert(0, os.getcwd())
    try:
        obj = importlib.import_module(mod)
        for part in filter(None, attr.split(".")):
            obj = getattr(obj, part)
    except BaseException as exc:  # ImportError, SyntaxError, SystemExit in the module body, ...
        if isinstance(exc, KeyboardInterrupt):
            raise
        raise BackendLoadError(f"cannot load backend {spec!r}: {describe(exc)}") from None
    return obj


def lookup(backend, path):
    """The backend's callable for a dotted oracle path, or None if it has none.

    An exception of the backend's own __getattr__ (SystemExit included) propagates as BackendError.
    """
    obj = backend
    for part in path.split("."):
        try:
            if isinstance(obj, dict):
                obj = obj.get(part)
            else:
                obj = getattr(obj, part, None)
        except KeyboardInterrupt:
            raise
        except BaseException as exc:  # a hostile __getattr__
            raise BackendError(f"looking up {path} raised {describe(exc)}") from None
        if obj is None:
            return None
    return obj if callable(obj) else None


class BackendError(Exception):
    """The backend misbehaved outside a function call (its attribute lookup raised)."""


def set_profile(backend, profile):
    """Call the backend's optional `set_profile(profile)` hook; '' or the error text."""
    try:
        hook = lookup(backend, "set_profile")
    except BackendError as exc:
        return str(exc)
    if hook is None:
        return ""
    outcome = call(hook, (profile,), {}, None)
    return "" if "value" in outcome else f"set_profile({profile!r}) raised {outcome['error']}"


def call(fn, args, kwargs, timeout):
    """Run fn(*args, **kwargs) -> {'value': v} | {'error': text, 'kind': name} | {'timeout': s}.

    Any exception is captured, SystemExit included; KeyboardInterrupt too, reported with
    kind 'KeyboardInterrupt' so the caller can stop the run. With a timeout the call runs in a
    daemon thread that is abandoned (still running) if it does not finish in time.
    """
    box = {}

    def target():
        try:
            box["value"] = fn(*args, **kwargs)
        except BaseException as exc:
            box["error"] = describe(exc)
            box["kind"] = type(exc).__name__
            box["exc"] = exc

    if timeout is None:
        target()
    else:
        t = threading.Thread(target=target, daemon=True, name="deformer-ref-case")
        t.start()
        t.join(timeout)
        if t.is_alive():
            return {"timeout": timeout}
    return box


# ---------------------------------------------------------------------------------- input guards
def fresh_copies(value):
    """A deep copy of the decoded inputs: writeable arrays, and a new (immutable) MANOModel, so
    nothing a backend does to its inputs reaches the next case."""
    if isinstance(value, MANOModel):
        return dataclasses.replace(value)
    if isinstance(value, np.ndarray):
        return np.array(value, copy=True)
    if isinstance(value, dict):
        return {k: fresh_copies(v) for k, v in value.items()}
    if isinstance(value, list):
        return [fresh_copies(v) for v in value]
    return value


def fingerprint(value) -> str:
    """A digest of every array reachable in the inputs (to see whether a backend changed them)."""
    h = hashlib.sha256()

    def walk(v):
        if isinstance(v, np.ndarray):
            h.update(f"{v.dtype.str}{v.shape}".encode())
            h.update(np.ascontiguousarray(v).tobytes())
        elif isinstance(v, dict):
            for k in v:
                h.update(str(k).encode())
                walk(v[k])
        elif isinstance(v, (list, tuple)):
            for x in v:
                walk(x)
        elif isinstance(v, MANOModel):
            h.update(str(v.side).encode())
            for x in v.arrays().values():
                walk(x)

    walk(value)
    return h.hexdigest()
