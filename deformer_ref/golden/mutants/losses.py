"""maxMSE weights normalised by the largest error (e / max e) instead of the sum (e / sum e)."""

import numpy as np

from ._base import mutate


def max_mse_weights(pred, target):
    e = np.sum((np.asarray(pred) - np.asarray(target)) ** 2, -1)
    m = e.max(-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(m > 0, e / np.where(m > 0, m, 1), 1.0 / e.shape[-1])


BACKEND = mutate(**{"losses.max_mse_weights": max_mse_weights})
