"""Scaled dot-product attention that always applies a causal (lower-triangular) mask."""

import numpy as np

from deformer_ref import attention

from ._base import mutate


def sdpa(q, k, v, mask=None):
    lq, lk = np.shape(q)[-2], np.shape(k)[-2]
    causal = np.triu(np.ones((lq, lk), bool), 1)
    m = causal if mask is None else (np.asarray(mask, bool) | causal)
    m[..., 0] = False  # every row keeps its first key
    return attention.scaled_dot_product_attention(q, k, v, m)


BACKEND = mutate(**{"attention.scaled_dot_product_attention": sdpa})
