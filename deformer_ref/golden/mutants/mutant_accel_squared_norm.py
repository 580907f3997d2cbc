"""Acceleration error as the mean squared norm of the acceleration difference (not the norm)."""

import numpy as np

from ._base import mutate


def accel_error(pred, gt, visible=None):
    acc = lambda x: x[:-2] - 2 * x[1:-1] + x[2:]  # noqa: E731
    err = np.sum((acc(np.asarray(pred)) - acc(np.asarray(gt))) ** 2, -1).mean(-1)
    if visible is None:
        return err
    inv = ~np.asarray(visible, bool)
    return err[~(inv[:-2] | inv[1:-1] | inv[2:])]


BACKEND = mutate(**{"metrics.accel_error": accel_error})
