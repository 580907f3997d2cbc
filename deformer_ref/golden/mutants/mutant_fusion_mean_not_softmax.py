"""Fusion with the plain mean of the candidates instead of the softmax-confidence weights."""

import numpy as np

from deformer_ref import fusion

from ._base import mutate


def fuse(warped, confidences):
    return np.asarray(warped).mean(axis=-3)


def fuse_center(theta, d_fw, d_bw, confidences):
    w = fusion.warp_poses(theta, d_fw, d_bw)
    return w.mean(axis=-3)[..., w.shape[-3] // 2, :]


BACKEND = mutate(**{"fusion.fuse": fuse, "fusion.fuse_center": fuse_center})
