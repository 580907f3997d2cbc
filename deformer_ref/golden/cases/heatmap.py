"""Golden cases of the heatmap component (spec/heatmap.md)."""

from __future__ import annotations

import numpy as np

from .builders import normal
from .registry import case


@case("heatmap/soft_argmax_21_joints", "heatmap.spatial_soft_argmax")
def _(rng):
    return [normal(rng, 2, 21, 8, 8, scale=2.0), 1 + normal(rng, 21, 1, scale=0.3)], {}


@case("heatmap/soft_argmax_peaked", "heatmap.spatial_soft_argmax")
def _(rng):
    lg = normal(rng, 3, 5, 6, scale=0.5)
    lg[:, 1, 2] += 4.0
    return [lg, np.array([1.0, 5.0, 20.0])], {}


@case(
    "heatmap/soft_argmax_32x32",
    "heatmap.spatial_soft_argmax",
    note="SUM-2: the paper's 32 x 32 ROI, a softmax over 1024 cells per joint",
)
def _(rng):
    return [normal(rng, 1, 21, 32, 32, scale=2.0), 1 + normal(rng, 21, 1, scale=0.3)], {}
