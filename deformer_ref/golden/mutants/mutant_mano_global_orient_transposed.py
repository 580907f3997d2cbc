"""MANO with the global rotation applied transposed (R^T, i.e. the root axis-angle negated)."""

import numpy as np

from deformer_ref import mano

from ._base import mutate


def forward(model, pose, betas=None, trans=None, config=mano.MANOConfig()):
    pose = np.array(pose, dtype=np.float64)
    if config.pose_space in ("axis_angle", "pca"):
        pose[..., :3] *= -1
    else:
        pose[..., 0, :, :] = np.swapaxes(pose[..., 0, :, :], -1, -2)
    return mano.forward(model, pose, betas, trans, config)


BACKEND = mutate(**{"mano.forward": forward})
