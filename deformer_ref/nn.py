"""Elementary layers: linear, layer_norm, activations, softmax, DETR's MLP, param scoping.

Spec: spec/nn.md (NN-1 .. NN-6).
"""
from __future__ import annotations

import numpy as np

from . import _checks as C

__all__ = ["linear", "layer_norm", "relu", "leaky_relu", "softmax", "mlp", "scope"]


def linear(x, weight, bias=None):
    """NN-1. y = x @ W^T + b.  x (..., I), weight (O, I) torch layout, bias (O,) -> (..., O)."""
    x = C.as_float(x, "x")
    weight = C.as_float(weight, "weight")
    if weight.ndim != 2:
        raise ValueError(f"weight: expected shape (out, in), got {tuple(weight.shape)}")
    C.tail(x, "x", (weight.shape[1],))
    y = x @ weight.T
    if bias is not None:
        bias = C.exact(C.as_float(bias, "bias"), "bias", (weight.shape[0],))
        y += bias
    return y


def layer_norm(x, weight, bias, eps=1e-5):
    """NN-2. (x - mean) / sqrt(var + eps) * weight + bias over the last axis (biased var).

    x (..., E), weight (E,), bias (E,) -> (..., E).
    """
    x = C.tail(C.as_float(x, "x"), "x", ("E",))
    eps = C.real_scalar(eps, "eps")
    e = x.shape[-1]
    weight = C.exact(C.as_float(weight, "weight"), "weight", (e,))
    bias = C.exact(C.as_float(bias, "bias"), "bias", (e,))
    mean = x.mean(axis=-1, keepdims=True)
    xc = x - mean
    var = np.mean(xc * xc, axis=-1, keepdims=True)
    return xc / np.sqrt(var + eps) * weight + bias


def relu(x):
    """NN-3. max(x, 0) (NaN propagates)."""
    return np.maximum(C.as_float(x, "x"), 0.0)  # np.maximum propagates NaN


def leaky_relu(x, negative_slope=0.01):
    """NN-3. x if x >= 0 else negative_slope * x (torch default slope 0.01)."""
    x = C.as_float(x, "x")
    negative_slope = C.real_scalar(negative_slope, "negative_slope")
    return np.where(x >= 0, x, negative_slope * x)


def softmax(x, axis=-1):
    """NN-4. exp(x - max) / sum exp(x - max) along `axis`.

    Max-subtracted, so huge inputs do not overflow. A slice that is entirely -inf gives NaN
    (as torch does for a fully masked attention row); +inf entries give NaN too.
    """
    x = C.as_float(x, "x")
    C.nonempty(x, "x", C.axis_index(axis, x.ndim, "axis"))
    return softmax_(np.array(x, dtype=np.float64, copy=True), axis)


def softmax_(x, axis=-1):
    """NN-4 in place on a float64 array the caller owns (no temporaries); returns x."""
    x, inv = exp_shifted_(x, axis)
    np.multiply(x, inv, out=x)  # within 1.5 ulp of x / sum
    return x


# |max| <= bound: exp(x) neither overflows (sum <= n e^bound) nor makes the largest term subnormal
_EXP_SAFE = {np.dtype(np.float64): 600.0, np.dtype(np.float32): 75.0}  # float32: golden.float32_backend


def exp_shifted_(x, axis=-1):
    """NN-4's numerator and normaliser in place: x <- exp(x - c), returns (x, 1 / sum).

    c = max along `axis`, or c = 0 when every slice's max lies in [-600, 600] (float64; [-75, 75]
    for float32; other dtypes always shift): then exp(x) cannot overflow and the largest term is
    a normal number, so the shift (one pass over x) is skipped, and exp of the unshifted input is
    more accurate (no rounding of x - max). softmax = x * (1 / sum); attention applies the
    normaliser after the product with V.
    """
    m = np.max(x, axis=axis, keepdims=True)
    bound = _EXP_SAFE.get(x.dtype)
    with np.errstate(invalid="ignore", divide="ignore"):
        if bound is None or not (np.all(m <= bound) and np.all(m >= -bound)):  # also NaN / inf maxima
            np.subtract(x, m, out=x)
        np.exp(x, out=x)
        return x, 1.0 / np.sum(x, axis=axis, keepdims=True)


_ACTIVATIONS = {"relu": relu, "leaky_relu": leaky_relu, "none": lambda x: x}


def mlp(x, params, num_layers, activation="relu"):
    """NN-5. DETR's MLP: h = act(linear_i(h)) for i < num_layers-1, last linear without activation.

    params: layers.{i}.weight (O_i, I_i), layers.{i}.bias (O_i,).  x (..., I) -> (..., O_last).
    """
    num_layers = C.positive_int(num_layers, "num_layers")
    C.choice(activation, "activation", _ACTIVATIONS)
    act = _ACTIVATIONS[activation]
    h = C.as_float(x, "x")
    for i in range(num_layers):
        w = C.param(params, f"layers.{i}.weight")
        b = C.param(params, f"layers.{i}.bias")
        h = linear(h, w, b)
        if i < num_layers - 1:
            h = act(h)
    return h


def scope(params, prefix):
    """NN-6. The sub-dict of `params` under `prefix.`, with that prefix stripped.

    scope({"a.b.w": 1, "a.c": 2}, "a.b") == {"w": 1}. An empty prefix returns a copy.
    A prefix that matches nothing raises ValueError (a typo would otherwise surface later).
    """
    if not hasattr(params, "keys"):
        raise TypeError(f"params: expected a dict of arrays, got {type(params).__name__}")
    if prefix is not None and not isinstance(prefix, str):
        raise TypeError(f"prefix: expected a str, got {type(prefix).__name__}")
    if prefix in ("", None):
        return dict(params)
    p = prefix.rstrip(".") + "."
    out = {k[len(p):]: v for k, v in params.items() if k.startswith(p)}
    if not out:
        raise ValueError(f"params: no parameter under prefix '{prefix}'")
    return out
