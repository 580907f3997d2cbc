"""maxMSE without the square: sum_i e_i / N (plain MSE of squared distances)."""

import numpy as np

from ._base import mutate


def max_mse(pred, target, reduction="mean"):
    e = np.sum((np.asarray(pred) - np.asarray(target)) ** 2, -1)
    v = e.mean(-1)
    return float(v.mean()) if reduction == "mean" else v


BACKEND = mutate(**{"losses.max_mse": max_mse})
