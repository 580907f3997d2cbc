"""LayerNorm as (x - mean) / (std + eps) instead of torch's (x - mean) / sqrt(var + eps)."""

import numpy as np

from ._base import mutate


def layer_norm(x, weight, bias, eps=1e-5):
    x = np.asarray(x)
    return (x - x.mean(-1, keepdims=True)) / (x.std(-1, keepdims=True) + eps) * weight + bias


BACKEND = mutate(**{"nn.layer_norm": layer_norm})
