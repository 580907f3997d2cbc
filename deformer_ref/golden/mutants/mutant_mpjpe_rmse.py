"""MPJPE as the root of the mean squared distance instead of the mean distance."""

import numpy as np

from ._base import mutate


def mpjpe(pred, gt):
    return np.sqrt(np.mean(np.sum((np.asarray(pred) - np.asarray(gt)) ** 2, -1), -1))


BACKEND = mutate(**{"metrics.mpjpe": mpjpe})
