"""LayerNorm without the mean subtraction (RMSNorm): x / sqrt(mean(x^2) + eps) * w + b."""

import numpy as np

from ._base import mutate


def layer_norm(x, weight, bias, eps=1e-5):
    x = np.asarray(x)
    return x / np.sqrt(np.mean(x * x, -1, keepdims=True) + eps) * weight + bias


BACKEND = mutate(**{"nn.layer_norm": layer_norm})
