"""A backend for testing the checker: a correct float32-rounded backend.

Every function rounds its float inputs to float32, calls the float64 oracle on them, and rounds
its float outputs to float32. Its errors are therefore the input and output rounding of a
float32 port, propagated by the exact math (no float32 arithmetic inside): it must pass the
float32 profile and fail the float64 one, and one-bug variants of it (deformer_ref/golden/mutants) must fail.
It does not calibrate tolerances: `spec/tolerances.md` is calibrated with a real float32
implementation, the torch backend `tests/backends/torch32.py`.
Use: `deformer-ref check deformer_ref.golden.float32_backend --profile float32`.
"""

from __future__ import annotations

import types

import numpy as np

import deformer_ref


def _in(v):
    """Float inputs (arrays, params dicts, lists of them) rounded to float32."""
    if isinstance(v, np.ndarray) and v.dtype.kind == "f":
        return v.astype(np.float32)
    if isinstance(v, dict):
        return {k: _in(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_in(x) for x in v]
    return v


def _out(v):
    """Float outputs (arrays, scalars, dicts, tuples, named tuples) rounded to float32."""
    if isinstance(v, np.ndarray) and v.dtype.kind == "f":
        return v.astype(np.float32)
    if isinstance(v, (float, np.floating)):
        return np.float32(v)
    if isinstance(v, dict):
        return {k: _out(x) for k, x in v.items()}
    if isinstance(v, tuple) and hasattr(v, "_fields"):
        return type(v)(*[_out(x) for x in v])
    if isinstance(v, (tuple, list)):
        return type(v)(_out(x) for x in v)
    return v


def _wrap(fn):
    """fn with float32-rounded inputs and outputs (the oracle itself computes in float64)."""

    def call(*args, **kwargs):
        return _out(fn(*_in(list(args)), **_in(kwargs)))

    call.__name__, call.__doc__ = fn.__name__, fn.__doc__
    return call


def _namespace(module):
    ns = types.SimpleNamespace()
    for name in getattr(module, "__all__", []):
        obj = getattr(module, name)
        setattr(ns, name, _wrap(obj) if callable(obj) and not isinstance(obj, type) else obj)
    return ns


for _c in deformer_ref.COMPONENTS:
    globals()[_c] = _namespace(getattr(deformer_ref, _c))
