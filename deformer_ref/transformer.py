"""DETR transformer layers (relu FFN, no dropout at inference), post-norm and pre-norm.

Spec: spec/transformer.md (TF-1 .. TF-7). Param names follow DETR's state_dict:
self_attn.*, multihead_attn.*, linear1.*, linear2.*, norm1..3.*, and layers.{i}.* / norm.* for stacks.
"""

from __future__ import annotations

import numpy as np

from . import _checks as C
from .attention import multi_head_attention
from .nn import layer_norm, linear, relu, scope

__all__ = ["encoder_layer", "decoder_layer", "encoder", "decoder"]


def _attend(*args, **kwargs):  # ATTN-2 output only: the layers never use the averaged weights
    return multi_head_attention(*args, need_weights=False, **kwargs)[0]


def _with_pos(x, pos):  # TF-1: the one place positions are added
    return x if pos is None else x + C.as_float(pos, "pos")


def _norm(x, params, name):
    return layer_norm(x, C.param(params, f"{name}.weight"), C.param(params, f"{name}.bias"))


def _ffn(x, params):  # TF-2: linear2(relu(linear1(x)))
    h = relu(linear(x, C.param(params, "linear1.weight"), C.param(params, "linear1.bias")))
    return linear(h, C.param(params, "linear2.weight"), C.param(params, "linear2.bias"))


def _check_pos(pos, x, name, xname):
    if pos is not None:
        p = C.as_float(pos, name)
        try:
            ok = np.broadcast_shapes(p.shape, x.shape) == x.shape
        except ValueError:
            ok = False
        if not ok:
            raise ValueError(
                f"{name}: expected a shape broadcastable to {xname} {tuple(x.shape)}, got {tuple(p.shape)}"
            )


def _check_kpm(mask, x, name):  # INPUT-3: key padding mask (..., L) of x (..., L, E), named for the caller
    if mask is None:
        return None
    m = C.additive_mask(mask, name)
    if m.shape != x.shape[:-1]:
        raise ValueError(
            f"{name}: expected shape {x.shape[:-1]} (batch dims and length of {tuple(x.shape)}), got {tuple(m.shape)}"
        )
    return m


def encoder_layer(src, params, num_heads, *, pos=None, key_padding_mask=None, normalize_before=False):
    """TF-3. One DETR encoder layer. src (..., L, E), pos like src -> (..., L, E).

    post-norm: x = norm1(x + attn(q=k=x+pos, v=x)); x = norm2(x + ffn(x)).
    pre-norm:  y = norm1(x); x = x + attn(q=k=y+pos, v=y); x = x + ffn(norm2(x)).
    """
    src = C.tail(C.as_float(src, "src"), "src", ("L", "E"))
    normalize_before = C.real_bool(normalize_before, "normalize_before")
    _check_pos(pos, src, "pos", "src")
    key_padding_mask = _check_kpm(key_padding_mask, src, "key_padding_mask")
    attn = scope(params, "self_attn")
    if normalize_before:
        y = _norm(src, params, "norm1")
        qk = _with_pos(y, pos)
        src = src + _attend(qk, qk, y, attn, num_heads, key_padding_mask=key_padding_mask)
        return src + _ffn(_norm(src, params, "norm2"), params)
    qk = _with_pos(src, pos)
    a = _attend(qk, qk, src, attn, num_heads, key_padding_mask=key_padding_mask)
    src = _norm(src + a, params, "norm1")
    return _norm(src + _ffn(src, params), params, "norm2")


def decoder_layer(
    tgt, memory, params, num_heads, *, pos=None, query_pos=None, memory_key_padding_mask=None, normalize_before=False
):
    """TF-4. One DETR decoder layer. tgt (..., Lq, E), memory (..., Lk, E) -> (..., Lq, E).

    post-norm: x = norm1(x + self_attn(q=k=x+qpos, v=x));
               x = norm2(x + cross(q=x+qpos, k=mem+pos, v=mem)); x = norm3(x + ffn(x)).
    pre-norm applies norm1/norm2/norm3 to the branch inputs and adds residuals unnormalised.
    """
    tgt = C.tail(C.as_float(tgt, "tgt"), "tgt", ("Lq", "E"))
    memory = C.tail(C.as_float(memory, "memory"), "memory", ("Lk", tgt.shape[-1]))
    normalize_before = C.real_bool(normalize_before, "normalize_before")
    if memory.shape[:-2] != tgt.shape[:-2]:
        raise ValueError(f"memory: batch dims must equal tgt's, got {tuple(memory.shape)} and {tuple(tgt.shape)}")
    memory_key_padding_mask = _check_kpm(memory_key_padding_mask, memory, "memory_key_padding_mask")
    _check_pos(query_pos, tgt, "query_pos", "tgt")
    _check_pos(pos, memory, "pos", "memory")
    sa, ca = scope(params, "self_attn"), scope(params, "multihead_attn")
    kmem = _with_pos(memory, pos)
    kw = dict(key_padding_mask=memory_key_padding_mask)
    if normalize_before:
        y = _norm(tgt, params, "norm1")
        qk = _with_pos(y, query_pos)
        tgt = tgt + _attend(qk, qk, y, sa, num_heads)
        y = _norm(tgt, params, "norm2")
        tgt = tgt + _attend(_with_pos(y, query_pos), kmem, memory, ca, num_heads, **kw)
        return tgt + _ffn(_norm(tgt, params, "norm3"), params)
    qk = _with_pos(tgt, query_pos)
    tgt = _norm(tgt + _attend(qk, qk, tgt, sa, num_heads), params, "norm1")
    a = _attend(_with_pos(tgt, query_pos), kmem, memory, ca, num_heads, **kw)
    tgt = _norm(tgt + a, params, "norm2")
    return _norm(tgt + _ffn(tgt, params), params, "norm3")


def encoder(src, params, num_layers, num_heads, *, pos=None, key_padding_mask=None, normalize_before=False):
    """TF-5. layers.{i} applied in turn, then norm.* if params has it. (..., L, E) -> (..., L, E)."""
    num_layers = C.positive_int(num_layers, "num_layers")
    C.param_dict(params, "params")
    out = src
    for i in range(num_layers):
        out = encoder_layer(
            out,
            scope(params, f"layers.{i}"),
            num_heads,
            pos=pos,
            key_padding_mask=key_padding_mask,
            normalize_before=normalize_before,
        )
    if "norm.weight" in params:
        out = _norm(out, params, "norm")
    return out


def decoder(
    tgt,
    memory,
    params,
    num_layers,
    num_heads,
    *,
    pos=None,
    query_pos=None,
    memory_key_padding_mask=None,
    normalize_before=False,
    return_intermediate=False,
):
    """TF-6. DETR's TransformerDecoder, stacked as the official code stacks it.

    return_intermediate=True: (num_layers, ..., Lq, E), entry i = norm(output of layer i)
    (requires norm.*); otherwise (1, ..., Lq, E) = norm(final output) if norm.* is present,
    else the raw final output.
    """
    num_layers = C.positive_int(num_layers, "num_layers")
    return_intermediate = C.real_bool(return_intermediate, "return_intermediate")
    has_norm = "norm.weight" in C.param_dict(params, "params")
    if return_intermediate and not has_norm:
        raise ValueError("params: return_intermediate=True needs the decoder's final 'norm.weight'/'norm.bias'")
    out = tgt
    stack = []
    for i in range(num_layers):
        out = decoder_layer(
            out,
            memory,
            scope(params, f"layers.{i}"),
            num_heads,
            pos=pos,
            query_pos=query_pos,
            memory_key_padding_mask=memory_key_padding_mask,
            normalize_before=normalize_before,
        )
        if return_intermediate:
            stack.append(_norm(out, params, "norm"))
    if return_intermediate:
        return np.stack(stack)
    if has_norm:
        out = _norm(out, params, "norm")
    return out[None]
