"""Deformer's HandHeatmapLayer: per-joint temperature, spatial softmax, expected pixel centre.

Spec: spec/heatmap.md (HM-1 .. HM-4).
"""

from __future__ import annotations

import numpy as np

from . import _checks as C
from .nn import softmax

__all__ = ["spatial_soft_argmax"]


def spatial_soft_argmax(logits, betas):
    """HM-1..3. logits (..., J, H, W), betas (J,) or (J, 1) -> (coords (..., J, 2), heatmaps (..., J, H, W)).

    heat = softmax over the H*W cells of beta_j * logits_j;
    u = sum heat * (col + 0.5) / W, v = sum heat * (row + 0.5) / H; coords = (u, v) in [0, 1].
    """
    logits = C.tail(C.as_float(logits, "logits"), "logits", ("J", "H", "W"))
    j, h, w = logits.shape[-3:]
    betas = C.as_float(betas, "betas")
    if betas.shape not in ((j,), (j, 1)):
        raise ValueError(f"betas: expected shape ({j},) or ({j}, 1), got {tuple(betas.shape)}")
    flat = logits.reshape(logits.shape[:-2] + (h * w,)) * betas.reshape(j, 1)
    heat = softmax(flat, axis=-1).reshape(logits.shape)
    u = (np.arange(w) + 0.5) / w
    v = (np.arange(h) + 0.5) / h
    coords = np.stack([heat.sum(axis=-2) @ u, heat.sum(axis=-1) @ v], axis=-1)
    return coords, heat
