"""Procrustes that always forces det R = +1, also where the HO3D/DexYCB default allows reflections."""

from deformer_ref import metrics

from ._base import mutate


def procrustes_align(pred, gt, *, scale=True, allow_reflection=True):
    return metrics.procrustes_align(pred, gt, scale=scale, allow_reflection=False)


BACKEND = mutate(**{"metrics.procrustes_align": procrustes_align})
