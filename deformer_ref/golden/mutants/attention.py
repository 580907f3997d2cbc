"""Multi-head attention without the 1/sqrt(head_dim) scaling of the scores."""

import numpy as np

from deformer_ref import attention as A

from ._base import mutate


def mha(query, key, value, params, num_heads, **kw):
    e = np.shape(query)[-1]
    s = np.sqrt(e // num_heads)
    p = dict(params)
    p["in_proj_weight"] = np.concatenate([params["in_proj_weight"][:e] * s, params["in_proj_weight"][e:]])
    p["in_proj_bias"] = np.concatenate([params["in_proj_bias"][:e] * s, params["in_proj_bias"][e:]])
    return A.multi_head_attention(query, key, value, p, num_heads, **kw)


BACKEND = mutate(**{"attention.multi_head_attention": mha})
