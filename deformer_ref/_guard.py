"""Private: naming what hostile objects raise (spec/inputs.md INPUT-15).

A value handed to a loader or a converter may be anything: a key whose `__str__` raises, an
`__array__` that raises SystemExit, a `.shape` property that raises. Everything they raise except
KeyboardInterrupt becomes a TypeError naming the argument; KeyboardInterrupt always propagates.
Used by params (from_state_dict, save_params) and the torch adapter's load_state_dict.
"""

from __future__ import annotations

import contextlib

import numpy as np


def text_of(exc) -> str:
    """str(exc), or '(unprintable)' when its __str__ raises or returns no str (the one wording,
    here and in the golden reports: spec/golden-format.md GOLD-28)."""
    try:
        msg = str(exc)
    except BaseException:  # noqa: BLE001 - a hostile __str__
        return "(unprintable)"
    return msg if isinstance(msg, str) else "(unprintable)"


def why(exc) -> str:
    """'Type: message' of an exception (at most 200 characters of message), whatever its __str__ does."""
    msg = text_of(exc)
    return f"{type(exc).__name__}: {msg:.200}" if msg else type(exc).__name__


@contextlib.contextmanager
def named(where: str, doing: str):
    """Anything raised in the block -> TypeError('{where}: {doing} raised ...'), except
    KeyboardInterrupt and a TypeError / ValueError that already names `where` (passed on as is)."""
    try:
        yield
    except KeyboardInterrupt:
        raise
    except BaseException as exc:  # noqa: BLE001 - SystemExit, MemoryError, RecursionError, ...
        text = why(exc)
        if isinstance(exc, (TypeError, ValueError)) and text.startswith(f"{type(exc).__name__}: {where}"):
            raise
        raise TypeError(f"{where}: {doing} raised {text}") from None


def declared_shape(v, where: str):
    """INPUT-13. The shape `v` declares (its `.shape`, read without converting v) as a tuple of
    ints, or None if it has no `.shape` (a list, a Python scalar). A `.shape` that is not a tuple of
    non-negative ints, or that raises, is a TypeError naming `where`."""
    with named(where, "reading its .shape"):
        shape = getattr(v, "shape", None)
        if shape is None:
            return None
        dims = tuple(shape)
        ok = len(dims) <= 32 and all(
            isinstance(d, (int, np.integer)) and not isinstance(d, (bool, np.bool_)) and d >= 0 for d in dims
        )
    if not ok:
        raise TypeError(f"{where}: .shape must be a tuple of non-negative ints, got {type(shape).__name__}")
    return tuple(int(d) for d in dims)


def str_items(mapping, where: str) -> list:
    """mapping's (key, value) pairs with every key a plain str (a str subclass's own text: its
    __str__ is never called); a non-str key, or a mapping whose items() raises, is a TypeError."""
    with named(where, "reading its items"):
        pairs = list(mapping.items())
    out = []
    for k, v in pairs:
        if not isinstance(k, str):
            raise TypeError(f"{where}: names must be strings, got a key of type {type(k).__name__}")
        out.append((str.__str__(k), v))
    return out
