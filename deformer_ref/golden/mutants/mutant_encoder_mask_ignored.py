"""Transformer encoder that drops key_padding_mask (padded tokens are attended to)."""

from deformer_ref import transformer

from ._base import mutate


def encoder(src, params, num_layers, num_heads, *, key_padding_mask=None, **kw):
    return transformer.encoder(src, params, num_layers, num_heads, **kw)


BACKEND = mutate(**{"transformer.encoder": encoder})
