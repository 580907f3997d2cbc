"""Joint2DLoss masking on pred > 0 instead of the official gt > 0."""

import numpy as np

from ._base import mutate


def joint2d_loss(pred, gt, weight=1.0):
    p, g = np.asarray(pred), np.asarray(gt)
    m = p > 0
    return float(weight * np.mean((p[m] - g[m]) ** 2)) if m.any() else 0.0


BACKEND = mutate(**{"losses.joint2d_loss": joint2d_loss})
