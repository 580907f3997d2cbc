"""A backend for testing the checker: a correct float32-rounded backend.

Every function rounds its float inputs to float32, calls the float64 oracle on them, and rounds
its float outputs to float32. Its errors are therefore the input and output rounding of a
float32 port, propagated by the exact math (no float32 arithmetic inside): it must pass the
float32 profile and fail the float64 one, and one-bug variants of it (deformer_ref/golden/mutants) must fail.
It does not calibrate tolerances: `spec/tolerances.md` is calibrated with a real float32
implementation, the torch backend `tests/backends/torch32.py`.
Use: `deformer-ref check deformer_ref.golden.runner.float32_backend --profile float32`.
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


def _roi_align_float32(
    features, boxes, output_size, spatial_scale=1.0, sampling_ratio=-1, aligned=False, *, compat=None
):
    """roi.roi_align as a float32 port computes it (ROI-11): the adaptive grid count is the ceiling
    of the float32 box size, so (unlike the other functions here) each box runs the oracle's
    per-box arithmetic on float32 arrays. Validation and shapes come from the oracle's own call."""
    from ... import roi as _roi

    f, b = _in(np.asarray(features)), _in(np.asarray(boxes))
    shaped = _roi.roi_align(f, b, output_size, spatial_scale, sampling_ratio, aligned, compat=compat)
    oh, ow = shaped.shape[2:]
    one_box = _roi._one_box_pure_torch if compat == "pure_torch" else _roi._one_box
    for k, row in enumerate(b):
        shaped[k] = one_box(f[int(row[0])], row[1:], oh, ow, spatial_scale, int(sampling_ratio), bool(aligned))
    return _out(shaped)


roi.roi_align = _roi_align_float32  # noqa: F821 (the namespace made above)
