"""DETR encoder layer that adds the positional embedding to the values too."""

from deformer_ref.attention import multi_head_attention
from deformer_ref.nn import layer_norm, linear, relu, scope

from ._base import mutate


def encoder_layer(src, params, num_heads, *, pos=None, key_padding_mask=None, normalize_before=False):
    x = src if pos is None else src + pos
    a = multi_head_attention(x, x, x, scope(params, "self_attn"), num_heads, key_padding_mask=key_padding_mask)[0]
    y = layer_norm(src + a, params["norm1.weight"], params["norm1.bias"])
    f = linear(
        relu(linear(y, params["linear1.weight"], params["linear1.bias"])),
        params["linear2.weight"],
        params["linear2.bias"],
    )
    return layer_norm(y + f, params["norm2.weight"], params["norm2.bias"])


BACKEND = mutate(**{"transformer.encoder_layer": encoder_layer})
