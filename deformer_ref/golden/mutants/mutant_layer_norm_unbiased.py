"""LayerNorm with the unbiased (N - 1) variance instead of torch's biased one."""

import numpy as np

from ._base import mutate


def layer_norm(x, weight, bias, eps=1e-5):
    x = np.asarray(x)
    return (x - x.mean(-1, keepdims=True)) / np.sqrt(x.var(-1, ddof=1, keepdims=True) + eps) * weight + bias


BACKEND = mutate(**{"nn.layer_norm": layer_norm})
