"""Confidence softmax without max subtraction: exp overflows for confidences near 1e3."""

import numpy as np

from ._base import mutate


def fusion_weights(confidences):
    with np.errstate(over="ignore", invalid="ignore"):
        e = np.exp(np.asarray(confidences))
        return e / e.sum(-1, keepdims=True)


BACKEND = mutate(**{"fusion.fusion_weights": fusion_weights})
