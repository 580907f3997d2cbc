"""The mutants of heatmap (spec/heatmap.md): each a one-bug backend, the float32 self-backend with the
function named in @mutant replaced (the docstring says the bug)."""

import numpy as np

from deformer_ref import heatmap

from ._base import mutant


@mutant("heatmap.spatial_soft_argmax")
def heatmap_ignores_beta(logits, betas):
    """Soft-argmax that drops the learned per-joint beta (softmax of the raw logits)."""
    return heatmap.spatial_soft_argmax(logits, np.ones(np.shape(betas)))


@mutant("heatmap.spatial_soft_argmax")
def heatmap_no_half_pixel(logits, betas):
    """Soft-argmax with pixel corners (i / size) instead of pixel centres ((i + 0.5) / size)."""
    coords, heat = heatmap.spatial_soft_argmax(logits, betas)
    h, w = np.shape(logits)[-2:]
    return coords - np.array([0.5 / w, 0.5 / h], dtype=coords.dtype), heat
