"""A backend for testing the checker: the oracle's own code run in float32.

Inputs are rounded to float32 and every array the oracle's functions create from their inputs
is float32 (the working dtype of deformer_ref._checks is switched for the call); constants the
code builds in float64 (eye, zeros, the MANO model's buffers) promote some steps back to float64,
so this backend is a little more accurate than a pure float32 port. Outputs are float32.
Use: `deformer-ref check deformer_ref.golden.float32_backend --profile float32`.
"""
from __future__ import annotations

import types

import numpy as np

import deformer_ref


def _in(v):
    if isinstance(v, np.ndarray) and v.dtype == np.float64:
        return v.astype(np.float32)
    if isinstance(v, dict):
        return {k: _in(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_in(x) for x in v]
    return v


def _out(v):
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
