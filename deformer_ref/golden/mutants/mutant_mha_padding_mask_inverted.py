"""key_padding_mask read as True = keep (the JAX / Keras convention) instead of torch's True = ignore."""

import numpy as np

from deformer_ref import attention

from ._base import mutate


def mha(query, key, value, params, num_heads, *, key_padding_mask=None, **kw):
    if key_padding_mask is not None:
        inv = ~np.asarray(key_padding_mask, bool)
        inv[inv.all(-1), 0] = False  # no fully masked row
        key_padding_mask = inv
    return attention.multi_head_attention(query, key, value, params, num_heads, key_padding_mask=key_padding_mask, **kw)


BACKEND = mutate(**{"attention.multi_head_attention": mha})
