"""Motion attention pooling replaced by a plain mean over time (uniform weights)."""

import numpy as np

from ._base import mutate


def attention_pool(h, params, num_layers):
    h = np.asarray(h)
    w = np.full(h.shape[:2], 1.0 / h.shape[1])
    return h.mean(1), w


BACKEND = mutate(**{"discriminator.attention_pool": attention_pool})
