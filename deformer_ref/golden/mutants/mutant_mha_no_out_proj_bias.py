"""Multi-head attention that drops out_proj.bias."""

import numpy as np

from deformer_ref import attention

from ._base import mutate


def mha(query, key, value, params, num_heads, **kw):
    p = dict(params)
    p["out_proj.bias"] = np.zeros_like(np.asarray(params["out_proj.bias"]))
    return attention.multi_head_attention(query, key, value, p, num_heads, **kw)


BACKEND = mutate(**{"attention.multi_head_attention": mha})
