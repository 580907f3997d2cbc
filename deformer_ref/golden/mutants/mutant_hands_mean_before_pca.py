"""PCA pose with hands_mean added to the coefficients before the basis, not to the axis-angle after it."""

import dataclasses

import numpy as np

from deformer_ref import mano

from ._base import mutate


def forward(model, pose, betas=None, trans=None, config=mano.MANOConfig()):
    if config.pose_space != "pca" or config.flat_hand_mean:
        return mano.forward(model, pose, betas, trans, config)
    k = config.ncomps
    pose = np.asarray(pose)
    hand = (pose[..., 3:] + model.hands_mean[:k]) @ model.hands_components[:k]
    aa = np.concatenate([pose[..., :3], hand], -1)
    return mano.forward(
        model, aa, betas, trans, dataclasses.replace(config, pose_space="axis_angle", flat_hand_mean=True)
    )


BACKEND = mutate(**{"mano.forward": forward})
