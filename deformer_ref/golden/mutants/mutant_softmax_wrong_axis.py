"""Scaled dot-product attention with the softmax over the queries instead of the keys."""

import numpy as np

from deformer_ref.nn import softmax

from ._base import mutate


def sdpa(q, k, v, mask=None):
    s = q @ np.swapaxes(k, -1, -2) / np.sqrt(q.shape[-1])
    if mask is not None:
        s = s + (np.where(mask, -np.inf, 0.0) if np.asarray(mask).dtype == bool else mask)
    w = softmax(s, axis=-2)
    return w @ v, w


BACKEND = mutate(**{"attention.scaled_dot_product_attention": sdpa})
