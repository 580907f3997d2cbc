"""Private input checks shared by every module (shapes, params, dtypes)."""
from __future__ import annotations

import numpy as np


def fmt_shape(spec) -> str:
    """Render a shape spec like ('...', 'L', 3) as '(..., L, 3)'."""
    return "(" + ", ".join(str(s) for s in spec) + ")"


def as_float(x, name: str) -> np.ndarray:
    """x as a float64 ndarray; a TypeError naming `name` if it is not numeric."""
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name}: expected a numeric array, got {type(x).__name__}") from exc
    return arr


def tail(x: np.ndarray, name: str, spec: tuple, min_batch: int = 0) -> np.ndarray:
    """Check that x.shape ends with `spec` (ints must match, None/str match anything).

    `spec` may start with '...' (implicit here): x needs at least len(spec) + min_batch dims.
    """
    n = len(spec)
    ok = x.ndim >= n + min_batch
    if ok:
        for want, got in zip(spec, x.shape[x.ndim - n:]):
            if isinstance(want, (int, np.integer)) and not isinstance(want, bool) and want != got:
                ok = False
                break
    if not ok:
        lead = ("...",) if min_batch == 0 else ("B",) * min_batch + ("...",)
        raise ValueError(f"{name}: expected shape {fmt_shape(lead + tuple(spec))}, got {tuple(x.shape)}")
    return x


def exact(x: np.ndarray, name: str, shape: tuple) -> np.ndarray:
    """Check that x.shape == shape exactly."""
    if tuple(x.shape) != tuple(shape):
        raise ValueError(f"{name}: expected shape {tuple(shape)}, got {tuple(x.shape)}")
    return x


def same_shape(a: np.ndarray, b: np.ndarray, name_a: str, name_b: str) -> None:
    if a.shape != b.shape:
        raise ValueError(f"{name_a} and {name_b} must have the same shape, got {tuple(a.shape)} and {tuple(b.shape)}")


def param(params, name: str, shape: tuple | None = None, where: str = "params") -> np.ndarray:
    """Fetch params[name] as float64, checking its shape if given."""
    if not hasattr(params, "keys"):
        raise TypeError(f"{where}: expected a dict of arrays, got {type(params).__name__}")
    if name not in params:
        have = ", ".join(sorted(params.keys())[:12])
        more = "" if len(params) <= 12 else f", ... ({len(params)} names)"
        raise ValueError(f"{where}: missing parameter '{name}' (have: {have}{more})")
    arr = as_float(params[name], f"{where}['{name}']")
    if shape is not None:
        exact(arr, f"{where}['{name}']", shape)
    return arr


def choice(value, name: str, options) -> None:
    if value not in options:
        raise ValueError(f"{name}: expected one of {sorted(options, key=repr)!r}, got {value!r}")


def positive_int(value, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name}: expected a positive int, got {value!r}")
    return int(value)
