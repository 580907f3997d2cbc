"""Soft-argmax with pixel corners (i / size) instead of pixel centres ((i + 0.5) / size)."""

import numpy as np

from deformer_ref import heatmap

from ._base import mutate


def spatial_soft_argmax(logits, betas):
    coords, heat = heatmap.spatial_soft_argmax(logits, betas)
    h, w = np.shape(logits)[-2:]
    return coords - np.array([0.5 / w, 0.5 / h], dtype=coords.dtype), heat


BACKEND = mutate(**{"heatmap.spatial_soft_argmax": spatial_soft_argmax})
