"""Scaled dot-product and multi-head attention with torch.nn.MultiheadAttention's layout.

Spec: spec/attention.md (ATTN-1 .. ATTN-7).
"""
from __future__ import annotations

import numpy as np

from . import _checks as C
from .nn import exp_shifted_, linear

__all__ = ["scaled_dot_product_attention", "multi_head_attention"]


def _additive_mask(mask, name):
    """bool mask (True = may not attend) -> 0 / -inf; float mask unchanged."""
    return C.additive_mask(mask, name)  # INPUT-3: bool or float; integer masks are refused


_BLOCK = 1 << 17  # score elements per block (1 MB, one core's L2): cache-sized, and no page faults per call


def _attention(q, k, v, mask, keep_weights):
    """ATTN-1 over the flattened leading dims, in row blocks of <= _BLOCK scores (softmax is per
    row, so blocking changes nothing but memory traffic)."""
    lead = np.broadcast_shapes(q.shape[:-2], k.shape[:-2], v.shape[:-2],
                               () if mask is None else mask.shape[:-2])
    lq, lk = q.shape[-2], k.shape[-2]
    n = int(np.prod(lead))
    qf = np.broadcast_to(q, lead + q.shape[-2:]).reshape((n,) + q.shape[-2:]) * (1.0 / q.shape[-1]) ** 0.5
    kt = np.swapaxes(np.broadcast_to(k, lead + k.shape[-2:]).reshape((n,) + k.shape[-2:]), -1, -2)
    vf = np.broadcast_to(v, lead + v.shape[-2:]).reshape((n,) + v.shape[-2:])
    mf = None if mask is None else np.broadcast_to(mask, lead + (lq, lk)).reshape(n, lq, lk)
    dt = np.result_type(qf, kt, vf)  # float64, or the working dtype of golden.float32_backend
    out = np.empty((n, lq, v.shape[-1]), dtype=dt)
    weights = np.empty((n, lq, lk), dtype=dt) if keep_weights else None
    rows = max(1, _BLOCK // max(1, lk))
    for i in range(n):
        for r0 in range(0, lq, rows):
            r = slice(r0, r0 + rows)
            scores = qf[i, r] @ kt[i]
            if mf is not None:
                scores += mf[i, r]
            e, inv = exp_shifted_(scores, axis=-1)  # scores is ours: exponentiated in place
            np.matmul(e, vf[i], out=out[i, r])
            out[i, r] *= inv                         # softmax(S) V = (exp(S - max) V) / sum
            if keep_weights:
                np.multiply(e, inv, out=weights[i, r])
    out = out.reshape(lead + out.shape[1:])
    return out, (weights.reshape(lead + (lq, lk)) if keep_weights else None)


def scaled_dot_product_attention(q, k, v, mask=None):  # -> (out, weights)
    """ATTN-1. out = softmax(q k^T / sqrt(d) + mask) v.

    q (..., Lq, d), k (..., Lk, d), v (..., Lk, dv), mask broadcastable to (..., Lq, Lk):
    bool True = may not attend (torch.nn.MultiheadAttention's convention, the opposite of
    F.scaled_dot_product_attention's), float = added to the scores.
    Returns (out (..., Lq, dv), weights (..., Lq, Lk)). A fully masked row gives NaN (ATTN-5).
    """
    return _sdpa(q, k, v, mask, keep_weights=True)


def _sdpa(q, k, v, mask, keep_weights):
    q = C.tail(C.as_float(q, "q"), "q", ("Lq", "d"))
    k = C.tail(C.as_float(k, "k"), "k", ("Lk", q.shape[-1]))
    v = C.tail(C.as_float(v, "v"), "v", (k.shape[-2], "dv"))
    try:
        np.broadcast_shapes(q.shape[:-2], k.shape[:-2], v.shape[:-2])
    except ValueError:
        raise ValueError(f"q, k, v: batch dims must broadcast, got {tuple(q.shape)}, {tuple(k.shape)}, "
                         f"{tuple(v.shape)}") from None
    add = None
    if mask is not None:
        add = _additive_mask(mask, "mask")
        try:
            np.broadcast_shapes(add.shape, q.shape[:-2] + (q.shape[-2], k.shape[-2]))
        except ValueError:
            raise ValueError(f"mask: expected a shape broadcastable to (..., {q.shape[-2]}, "
                             f"{k.shape[-2]}), got {tuple(add.shape)}") from None
        if add.ndim < 2:
            add = np.broadcast_to(add, (q.shape[-2], k.shape[-2]))
    return _attention(q, k, v, add, keep_weights)


def multi_head_attention(query, key, value, params, num_heads, *, key_padding_mask=None,
                         attn_mask=None, need_weights=True):
    """ATTN-2..4. torch.nn.MultiheadAttention (eval) on batch-first inputs.

    query (..., Lq, E), key (..., Lk, E), value (..., Lk, E) with equal batch dims.
    params: in_proj_weight (3E, E) rows [W_q; W_k; W_v], in_proj_bias (3E,),
    out_proj.weight (E, E), out_proj.bias (E,).
    attn_mask: (Lq, Lk) or (..., num_heads, Lq, Lk); key_padding_mask: (..., Lk).
    Bool True = may not attend, float = added to the scores; both masks are summed.
    Returns (out (..., Lq, E), weights (..., Lq, Lk) averaged over heads), or (out, None) with
    need_weights=False (torch's flag; the transformer layers use it).
    """
    query = C.tail(C.as_float(query, "query"), "query", ("Lq", "E"))
    need_weights = C.real_bool(need_weights, "need_weights")
    e = query.shape[-1]
    num_heads = C.positive_int(num_heads, "num_heads")
    if e % num_heads:
        raise ValueError(f"num_heads: embedding dim E={e} of query {tuple(query.shape)} is not "
                         f"divisible by num_heads={num_heads}")
    key = C.tail(C.as_float(key, "key"), "key", ("Lk", e))
    value = C.tail(C.as_float(value, "value"), "value", ("Lk", e))
    batch = query.shape[:-2]
    if key.shape[:-2] != batch or value.shape[:-2] != batch:
        raise ValueError(f"query, key, value: batch dims must be equal, got {tuple(query.shape)}, "
                         f"{tuple(key.shape)}, {tuple(value.shape)}")
    if key.shape[-2] != value.shape[-2]:
        raise ValueError(f"key and value: sequence lengths differ, got {tuple(key.shape)} and "
                         f"{tuple(value.shape)}")
    lq, lk = query.shape[-2], key.shape[-2]
    w_in = C.param(params, "in_proj_weight", (3 * e, e))
    b_in = C.param(params, "in_proj_bias", (3 * e,))
    w_out = C.param(params, "out_proj.weight", (e, e))
    b_out = C.param(params, "out_proj.bias", (e,))
    hd = e // num_heads

    def heads(x, i):  # (..., L, E) -> (..., h, L, hd)
        y = linear(x, w_in[i * e:(i + 1) * e], b_in[i * e:(i + 1) * e])
        return np.swapaxes(y.reshape(y.shape[:-1] + (num_heads, hd)), -2, -3)

    mask = None
    if attn_mask is not None:
        am = _additive_mask(attn_mask, "attn_mask")
        if am.ndim == 2:
            C.exact(am, "attn_mask", (lq, lk))
        else:
            C.tail(am, "attn_mask", (num_heads, lq, lk))
            if am.shape[:-3] != batch:
                raise ValueError(f"attn_mask: expected shape (Lq, Lk) or {batch + (num_heads, lq, lk)}, "
                                 f"got {tuple(am.shape)}")
        mask = am
    if key_padding_mask is not None:
        kp = C.exact(_additive_mask(key_padding_mask, "key_padding_mask"), "key_padding_mask",
                     batch + (lk,))
        kp = kp[..., None, None, :]
        mask = kp if mask is None else mask + kp
    out, w = _sdpa(heads(query, 0), heads(key, 1), heads(value, 2), mask, keep_weights=need_weights)
    out = np.swapaxes(out, -2, -3).reshape(batch + (lq, e))
    return linear(out, w_out, b_out), (w.mean(axis=-3) if need_weights else None)
