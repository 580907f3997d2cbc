"""Acceleration error that ignores the visibility mask (keeps every frame)."""

from deformer_ref import metrics

from ._base import mutate


def accel_error(pred, gt, visible=None):
    return metrics.accel_error(pred, gt)


BACKEND = mutate(**{"metrics.accel_error": accel_error})
