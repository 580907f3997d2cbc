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
    y = x - x.mean(axis=-1, keepdims=True)  # x - mean
    var = np.mean(y * y, axis=-1, keepdims=True)  # biased variance
    y /= np.sqrt(var + eps)
    y *= weight
    y += bias
    return y


def relu(x):
    """NN-3. max(x, 0) (NaN propagates)."""
    return np.maximum(C.as_float(x, "x"), 0.0)  # np.maximum propagates NaN


def leaky_relu(x, negative_slope=0.01):
    """NN-3. x if x >= 0 else negative_slope * x (torch default slope 0.01)."""
    x = C.as_float(x, "x")
    negative_slope = C.real_scalar(negative_slope, "negative_slope")
    return np.where(x >= 0, x, negative_slope * x)


def softmax(x, axis=-1):
    """NN-4. softmax(x)_i = exp(x_i - m) / sum_j exp(x_j - m), m = max_j x_j along `axis`.

    Always max-subtracted, per slice: huge inputs do not overflow, and each slice's result
    depends on that slice only (batch-invariant). A slice that is entirely -inf gives NaN (as
    torch does for a fully masked attention row); +inf entries give NaN too.
    x (...) -> (...), same shape.
    """
    x = C.as_float(x, "x")
    C.nonempty(x, "x", C.axis_index(axis, x.ndim, "axis"))
    with np.errstate(invalid="ignore"):  # -inf - (-inf) and inf - inf are NaN, as documented
        e = x - np.max(x, axis=axis, keepdims=True)  # x - m
    return _exp_normalise(e, axis)


def _softmax_in_place(x, axis=-1):
    """NN-4 on a float64 array the caller owns (attention's fresh scores), overwritten and returned."""
    with np.errstate(invalid="ignore"):
        x -= np.max(x, axis=axis, keepdims=True)  # x - m
    return _exp_normalise(x, axis)


def _exp_normalise(e, axis):
    """The rest of NN-4, in place on e = x - m: exp(e) / sum exp(e)."""
    np.exp(e, out=e)
    e /= np.sum(e, axis=axis, keepdims=True)
    return e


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
    out = {k[len(p) :]: v for k, v in params.items() if k.startswith(p)}
    if not out:
        raise ValueError(f"params: no parameter under prefix '{prefix}'")
    return out
