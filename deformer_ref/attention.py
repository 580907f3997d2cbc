"""Scaled dot-product and multi-head attention with torch.nn.MultiheadAttention's layout.

Spec: spec/attention.md (ATTN-1 .. ATTN-8).
"""

from __future__ import annotations

import math

import numpy as np

from . import _checks as C
from .nn import _softmax_in_place, linear
from .parallel import map_slices

__all__ = ["scaled_dot_product_attention", "multi_head_attention"]


def _attend(q, k, v, mask):
    """ATTN-1 for one (batch element, head). q (Lq, d) already scaled by sqrt(1/d), k (Lk, d),
    v (Lk, dv), mask (Lq, Lk) additive or None -> (out (Lq, dv), weights (Lq, Lk))."""
    scores = q @ k.T  # S = q k^T
    if mask is not None:
        scores += mask  # S + M
    weights = _softmax_in_place(scores, axis=-1)  # W = softmax(S) over keys (S is ours to overwrite)
    return weights @ v, weights  # out = W v


_MIN_SCORES_FOR_THREADS = 2**16  # below this many scores in all, handing heads to threads costs more


def _attention(q, k, v, mask, keep_weights):
    """ATTN-1b over the broadcast leading dims, each (batch element, head) on its own.

    q (..., Lq, d), k (..., Lk, d), v (..., Lk, dv), mask additive, broadcastable to
    (..., Lq, Lk), or None -> (out (..., Lq, dv), weights (..., Lq, Lk) or None).
    Every (element, head) is computed alone by _attend, with matrices of its own sizes, on
    whichever core is free (PAR-1): its result depends neither on the rest of the batch
    (ATTN-8) nor on the thread count (PAR-2).
    """
    lead = np.broadcast_shapes(q.shape[:-2], k.shape[:-2], v.shape[:-2], () if mask is None else mask.shape[:-2])
    lq, lk = q.shape[-2], k.shape[-2]
    q = np.broadcast_to(q * math.sqrt(1.0 / q.shape[-1]), lead + q.shape[-2:])  # torch scales q
    k = np.broadcast_to(k, lead + k.shape[-2:])
    v = np.broadcast_to(v, lead + v.shape[-2:])
    if mask is not None:
        mask = np.broadcast_to(mask, lead + (lq, lk))
    out = np.empty(lead + (lq, v.shape[-1]))
    weights = np.empty(lead + (lq, lk)) if keep_weights else None

    def head(i):  # writes only out[i] and weights[i]
        o, w = _attend(q[i], k[i], v[i], None if mask is None else mask[i])
        out[i] = o
        if keep_weights:
            weights[i] = w

    items = list(np.ndindex(*lead))
    if len(items) * lq * lk >= _MIN_SCORES_FOR_THREADS:
        map_slices(head, items)
    else:
        for i in items:
            head(i)
    return out, weights


def scaled_dot_product_attention(q, k, v, mask=None):  # -> (out, weights)
    """ATTN-1. out = softmax(q k^T / sqrt(d) + mask) v.

    q (..., Lq, d), k (..., Lk, d), v (..., Lk, dv), mask broadcastable to (..., Lq, Lk):
    bool True = may not attend (torch.nn.MultiheadAttention's convention, the opposite of
    F.scaled_dot_product_attention's), float = added to the scores; other dtypes: TypeError.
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
        raise ValueError(
            f"q, k, v: batch dims must broadcast, got {tuple(q.shape)}, {tuple(k.shape)}, {tuple(v.shape)}"
        ) from None
    add = None
    if mask is not None:
        add = C.additive_mask(mask, "mask")
        try:
            np.broadcast_shapes(add.shape, q.shape[:-2] + (q.shape[-2], k.shape[-2]))
        except ValueError:
            raise ValueError(
                f"mask: expected a shape broadcastable to (..., {q.shape[-2]}, {k.shape[-2]}), got {tuple(add.shape)}"
            ) from None
        if add.ndim < 2:
            add = np.broadcast_to(add, (q.shape[-2], k.shape[-2]))
    return _attention(q, k, v, add, keep_weights)


def multi_head_attention(
    query, key, value, params, num_heads, *, key_padding_mask=None, attn_mask=None, need_weights=True
):
    """ATTN-2..4. torch.nn.MultiheadAttention (eval) on batch-first inputs.

    query (..., Lq, E), key (..., Lk, E), value (..., Lk, E) with equal batch dims.
    params: in_proj_weight (3E, E) rows [W_q; W_k; W_v], in_proj_bias (3E,),
    out_proj.weight (E, E), out_proj.bias (E,).
    attn_mask: (Lq, Lk) or (..., num_heads, Lq, Lk); key_padding_mask: (..., Lk).
    Bool True = may not attend, float = added to the scores; both masks are summed.
    Returns (out (..., Lq, E), weights (..., Lq, Lk) averaged over heads), or (out, None) with
    need_weights=False (torch's flag; the transformer layers use it).
    """
    self_qk = query is key  # self-attention: q and k read one tensor, so one GEMM projects both
    query = C.tail(C.as_float(query, "query"), "query", ("Lq", "E"))
    need_weights = C.real_bool(need_weights, "need_weights")
    e = query.shape[-1]
    num_heads = C.positive_int(num_heads, "num_heads")
    if e % num_heads:
        raise ValueError(
            f"num_heads: embedding dim E={e} of query {tuple(query.shape)} is not divisible by num_heads={num_heads}"
        )
    key = C.tail(C.as_float(key, "key"), "key", ("Lk", e))
    value = C.tail(C.as_float(value, "value"), "value", ("Lk", e))
    batch = query.shape[:-2]
    if key.shape[:-2] != batch or value.shape[:-2] != batch:
        raise ValueError(
            f"query, key, value: batch dims must be equal, got {tuple(query.shape)}, "
            f"{tuple(key.shape)}, {tuple(value.shape)}"
        )
    if key.shape[-2] != value.shape[-2]:
        raise ValueError(f"key and value: sequence lengths differ, got {tuple(key.shape)} and {tuple(value.shape)}")
    lq, lk = query.shape[-2], key.shape[-2]
    w_in = C.param(params, "in_proj_weight", (3 * e, e))
    b_in = C.param(params, "in_proj_bias", (3 * e,))
    w_out = C.param(params, "out_proj.weight", (e, e))
    b_out = C.param(params, "out_proj.bias", (e,))
    hd = e // num_heads

    def heads(y):  # (..., L, E) -> (..., h, L, hd): head j = features j*hd .. (j+1)*hd - 1
        return np.swapaxes(y.reshape(y.shape[:-1] + (num_heads, hd)), -2, -3)

    mask = None
    if attn_mask is not None:
        am = C.additive_mask(attn_mask, "attn_mask")
        if am.ndim == 2:
            C.exact(am, "attn_mask", (lq, lk))
        else:
            C.tail(am, "attn_mask", (num_heads, lq, lk))
            if am.shape[:-3] != batch:
                raise ValueError(
                    f"attn_mask: expected shape (Lq, Lk) or {batch + (num_heads, lq, lk)}, got {tuple(am.shape)}"
                )
        mask = am
    if key_padding_mask is not None:
        kp = C.exact(C.additive_mask(key_padding_mask, "key_padding_mask"), "key_padding_mask", batch + (lk,))
        kp = kp[..., None, None, :]
        mask = kp if mask is None else mask + kp
    if self_qk:
        qk = linear(query, w_in[: 2 * e], b_in[: 2 * e])  # [Q | K] = query [W_q; W_k]^T + [b_q; b_k]
        q, k = qk[..., :e], qk[..., e:]
    else:
        q, k = linear(query, w_in[:e], b_in[:e]), linear(key, w_in[e : 2 * e], b_in[e : 2 * e])
    v = linear(value, w_in[2 * e :], b_in[2 * e :])
    out, w = _attention(heads(q), heads(k), heads(v), mask, keep_weights=need_weights)
    out = np.swapaxes(out, -2, -3).reshape(batch + (lq, e))
    return linear(out, w_out, b_out), (w.mean(axis=-3) if need_weights else None)
