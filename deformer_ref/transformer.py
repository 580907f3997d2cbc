"""DETR transformer layers (relu FFN, no dropout at inference), post-norm and pre-norm.

Spec: spec/transformer.md (TF-1 .. TF-8). Param names follow DETR's state_dict:
self_attn.*, multihead_attn.*, linear1.*, linear2.*, norm1..3.*, and layers.{i}.* / norm.* for stacks.
The public functions check their arguments and params once (`_layer_params`, `_stack_params`),
then run the pure `_encoder_layer`, `_decoder_layer`, `_encoder`, `_decoder` (the model calls
these directly).
"""

from __future__ import annotations

import numpy as np

from . import _checks as check
from .attention import _attention_params, _heads, _multi_head_attention
from .nn import _layer_norm, _linear, _relu, scope

__all__ = ["encoder_layer", "decoder_layer", "encoder", "decoder"]


# ---- the layers on checked arrays (p: a dict from _layer_params)


def _with_pos(x, pos):  # TF-1: the one place positions are added
    return x if pos is None else x + pos


def _norm(x, p, name):
    return _layer_norm(x, p[f"{name}.weight"], p[f"{name}.bias"])


def _ffn(x, p):  # TF-2: linear2(relu(linear1(x)))
    return _linear(_relu(_linear(x, p["linear1.weight"], p["linear1.bias"])), p["linear2.weight"], p["linear2.bias"])


def _self_attn(x, pos, p, h, mask=None):  # q = k = x + pos, v = x; the output only
    qk = _with_pos(x, pos)
    return _multi_head_attention(qk, qk, x, p["self_attn"], h, mask, need_weights=False)[0]


def _encoder_layer(x, p, h, pos=None, mask=None, normalize_before=False):
    """TF-3. x (..., L, E); mask additive (..., 1, 1, L) or None."""
    if normalize_before:
        x = x + _self_attn(_norm(x, p, "norm1"), pos, p, h, mask)
        return x + _ffn(_norm(x, p, "norm2"), p)
    x = _norm(x + _self_attn(x, pos, p, h, mask), p, "norm1")
    return _norm(x + _ffn(x, p), p, "norm2")


def _decoder_layer(x, memory, p, h, pos=None, query_pos=None, mask=None, normalize_before=False):
    """TF-4. x (..., Lq, E), memory (..., Lk, E); mask additive (..., 1, 1, Lk) (cross-attention only)."""
    kmem = _with_pos(memory, pos)

    def cross(y):  # q = y + query_pos, k = memory + pos, v = memory
        return _multi_head_attention(
            _with_pos(y, query_pos), kmem, memory, p["multihead_attn"], h, mask, need_weights=False
        )[0]

    if normalize_before:
        x = x + _self_attn(_norm(x, p, "norm1"), query_pos, p, h)
        x = x + cross(_norm(x, p, "norm2"))
        return x + _ffn(_norm(x, p, "norm3"), p)
    x = _norm(x + _self_attn(x, query_pos, p, h), p, "norm1")
    x = _norm(x + cross(x), p, "norm2")
    return _norm(x + _ffn(x, p), p, "norm3")


def _encoder(x, stack, h, pos=None, mask=None, normalize_before=False):
    """TF-5. stack from _stack_params."""
    for p in stack["layers"]:
        x = _encoder_layer(x, p, h, pos, mask, normalize_before)
    return x if stack["norm"] is None else _norm(x, stack["norm"], "norm")


def _decoder(x, memory, stack, h, pos=None, query_pos=None, mask=None, normalize_before=False, intermediate=False):
    """TF-6. -> (num_layers, ..., Lq, E) with intermediate, else (1, ..., Lq, E)."""
    norm, outs = stack["norm"], []
    for p in stack["layers"]:
        x = _decoder_layer(x, memory, p, h, pos, query_pos, mask, normalize_before)
        if intermediate:
            outs.append(_norm(x, norm, "norm"))
    if intermediate:
        return np.stack(outs)
    return (x if norm is None else _norm(x, norm, "norm"))[None]


# ---- checks at the face


def _layer_params(params, e, decoder):
    """The checked params of one encoder (decoder) layer of width e: linear1/2, norm1..2 (3),
    self_attn (and multihead_attn) as dicts of float64 arrays."""
    norms = ("norm1", "norm2", "norm3") if decoder else ("norm1", "norm2")
    shapes = {"linear1.weight": ("FF", e), "linear1.bias": ("FF",), "linear2.weight": (e, "FF"), "linear2.bias": (e,)}
    shapes.update({f"{n}.{w}": (e,) for n in norms for w in ("weight", "bias")})
    p = check.param_set(params, shapes)
    for name in ("self_attn", "multihead_attn") if decoder else ("self_attn",):
        p[name] = _attention_params(scope(params, name), e)
    return p


def _stack_params(params, num_layers, e, decoder):
    """{"layers": [_layer_params of layers.{i}], "norm": the checked norm.* or None}."""
    check.param_dict(params, "params")
    layers = [_layer_params(scope(params, f"layers.{i}"), e, decoder) for i in range(num_layers)]
    norm = check.param_set(params, {"norm.weight": (e,), "norm.bias": (e,)}) if "norm.weight" in params else None
    return {"layers": layers, "norm": norm}


def _check_pos(pos, x, name, xname):  # TF-1: pos broadcasts to x without changing its shape
    if pos is None:
        return None
    p = check.as_float(pos, name)
    try:
        ok = np.broadcast_shapes(p.shape, x.shape) == x.shape
    except ValueError:
        ok = False
    if not ok:
        raise ValueError(f"{name}: expected a shape broadcastable to {xname} {tuple(x.shape)}, got {tuple(p.shape)}")
    return p


def _check_kpm(mask, x, name):  # INPUT-3: key padding mask (..., L) of x (..., L, E) -> additive (..., 1, 1, L)
    if mask is None:
        return None
    m = check.additive_mask(mask, name)
    if m.shape != x.shape[:-1]:
        raise ValueError(
            f"{name}: expected shape {x.shape[:-1]} (batch dims and length of {tuple(x.shape)}), got {tuple(m.shape)}"
        )
    return m[..., None, None, :]


def _check_src(src, pos, key_padding_mask, normalize_before, num_heads):
    src = check.tail(check.as_float(src, "src"), "src", ("L", "E"))
    normalize_before = check.real_bool(normalize_before, "normalize_before")
    pos = _check_pos(pos, src, "pos", "src")
    mask = _check_kpm(key_padding_mask, src, "key_padding_mask")
    return src, pos, mask, normalize_before, _heads(num_heads, src)


def _check_tgt(tgt, memory, pos, query_pos, memory_key_padding_mask, normalize_before, num_heads):
    tgt = check.tail(check.as_float(tgt, "tgt"), "tgt", ("Lq", "E"))
    memory = check.tail(check.as_float(memory, "memory"), "memory", ("Lk", tgt.shape[-1]))
    normalize_before = check.real_bool(normalize_before, "normalize_before")
    if memory.shape[:-2] != tgt.shape[:-2]:
        raise ValueError(f"memory: batch dims must equal tgt's, got {tuple(memory.shape)} and {tuple(tgt.shape)}")
    mask = _check_kpm(memory_key_padding_mask, memory, "memory_key_padding_mask")
    query_pos = _check_pos(query_pos, tgt, "query_pos", "tgt")
    pos = _check_pos(pos, memory, "pos", "memory")
    return tgt, memory, pos, query_pos, mask, normalize_before, _heads(num_heads, tgt)


def encoder_layer(src, params, num_heads, *, pos=None, key_padding_mask=None, normalize_before=False):
    """TF-3. One DETR encoder layer. src (..., L, E), pos like src -> (..., L, E).

    post-norm: x = norm1(x + attn(q=k=x+pos, v=x)); x = norm2(x + ffn(x)).
    pre-norm:  y = norm1(x); x = x + attn(q=k=y+pos, v=y); x = x + ffn(norm2(x)).
    """
    src, pos, mask, pre, h = _check_src(src, pos, key_padding_mask, normalize_before, num_heads)
    return _encoder_layer(src, _layer_params(params, src.shape[-1], False), h, pos, mask, pre)


def decoder_layer(
    tgt, memory, params, num_heads, *, pos=None, query_pos=None, memory_key_padding_mask=None, normalize_before=False
):
    """TF-4. One DETR decoder layer. tgt (..., Lq, E), memory (..., Lk, E) -> (..., Lq, E).

    post-norm: x = norm1(x + self_attn(q=k=x+qpos, v=x));
               x = norm2(x + cross(q=x+qpos, k=mem+pos, v=mem)); x = norm3(x + ffn(x)).
    pre-norm applies norm1/norm2/norm3 to the branch inputs and adds residuals unnormalised.
    """
    tgt, memory, pos, query_pos, mask, pre, h = _check_tgt(
        tgt, memory, pos, query_pos, memory_key_padding_mask, normalize_before, num_heads
    )
    return _decoder_layer(tgt, memory, _layer_params(params, tgt.shape[-1], True), h, pos, query_pos, mask, pre)


def encoder(src, params, num_layers, num_heads, *, pos=None, key_padding_mask=None, normalize_before=False):
    """TF-5. layers.{i} applied in turn, then norm.* if params has it. (..., L, E) -> (..., L, E)."""
    num_layers = check.positive_int(num_layers, "num_layers")
    src, pos, mask, pre, h = _check_src(src, pos, key_padding_mask, normalize_before, num_heads)
    return _encoder(src, _stack_params(params, num_layers, src.shape[-1], False), h, pos, mask, pre)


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
    num_layers = check.positive_int(num_layers, "num_layers")
    return_intermediate = check.real_bool(return_intermediate, "return_intermediate")
    if return_intermediate and "norm.weight" not in check.param_dict(params, "params"):
        raise ValueError("params: return_intermediate=True needs the decoder's final 'norm.weight'/'norm.bias'")
    tgt, memory, pos, query_pos, mask, pre, h = _check_tgt(
        tgt, memory, pos, query_pos, memory_key_padding_mask, normalize_before, num_heads
    )
    stack = _stack_params(params, num_layers, tgt.shape[-1], True)
    return _decoder(tgt, memory, stack, h, pos, query_pos, mask, pre, return_intermediate)
