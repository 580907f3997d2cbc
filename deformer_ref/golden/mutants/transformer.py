"""Encoder layers whose feed-forward uses GELU (the ViT default) instead of DETR's ReLU."""

import numpy as np
from scipy.special import erf

from deformer_ref.attention import multi_head_attention
from deformer_ref.nn import layer_norm, linear, scope

from ._base import mutate


def _ffn(x, p):
    h = linear(x, p["linear1.weight"], p["linear1.bias"])
    return linear(0.5 * h * (1 + erf(h / np.sqrt(2))), p["linear2.weight"], p["linear2.bias"])


def encoder_layer(src, params, num_heads, *, pos=None, key_padding_mask=None, normalize_before=False):
    ln = lambda x, n: layer_norm(x, params[f"{n}.weight"], params[f"{n}.bias"])  # noqa: E731
    sa = lambda x: multi_head_attention(  # noqa: E731
        x if pos is None else x + pos,
        x if pos is None else x + pos,
        x,
        scope(params, "self_attn"),
        num_heads,
        key_padding_mask=key_padding_mask,
    )[0]
    if normalize_before:
        x = src + sa(ln(src, "norm1"))
        return x + _ffn(ln(x, "norm2"), params)
    x = ln(src + sa(src), "norm1")
    return ln(x + _ffn(x, params), "norm2")


BACKEND = mutate(**{"transformer.encoder_layer": encoder_layer})
