"""Soft-argmax that drops the learned per-joint beta (softmax of the raw logits)."""

import numpy as np

from deformer_ref import heatmap

from ._base import mutate


def spatial_soft_argmax(logits, betas):
    return heatmap.spatial_soft_argmax(logits, np.ones(np.shape(betas)))


BACKEND = mutate(**{"heatmap.spatial_soft_argmax": spatial_soft_argmax})
