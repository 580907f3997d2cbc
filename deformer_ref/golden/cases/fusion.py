"""Golden cases of the fusion component (spec/fusion.md)."""

from __future__ import annotations

import numpy as np

from .builders import normal
from .registry import case


def _motions(rng, B, T, D=96):
    return [normal(rng, B, T, D, scale=0.5), normal(rng, B, T, D, scale=0.1), normal(rng, B, T, D, scale=0.1)]


@case("fusion/warp_poses_T7", "fusion.warp_poses", erratum="E-1")
def _(rng):
    return _motions(rng, 2, 7), {}


@case("fusion/warp_poses_T1", "fusion.warp_poses")
def _(rng):
    return _motions(rng, 2, 1, 6), {}


@case(
    "fusion/fusion_weights_huge",
    "fusion.fusion_weights",
    note="confidences up to 1e3: a softmax without max subtraction overflows",
)
def _(rng):
    return [np.array([[1e3, -1e3, 0.0, 999.0, 3.0], [0.1, 0.2, 0.3, 0.4, 0.5]])], {}


@case("fusion/fuse_all_frames", "fusion.fuse", erratum="E-3")
def _(rng):
    return [normal(rng, 2, 5, 5, 12), normal(rng, 2, 5, scale=2.0)], {}


@case("fusion/fuse_center_T7", "fusion.fuse_center")
def _(rng):
    return _motions(rng, 2, 7) + [normal(rng, 2, 7, scale=2.0)], {}


@case("fusion/fuse_center_T4", "fusion.fuse_center", note="FUSION-5: even T, the centre is T // 2 = 2")
def _(rng):
    return _motions(rng, 2, 4) + [normal(rng, 2, 4, scale=2.0)], {}


@case("fusion/fuse_center_T1", "fusion.fuse_center")
def _(rng):
    return _motions(rng, 3, 1) + [normal(rng, 3, 1)], {}
