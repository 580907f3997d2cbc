"""MANO joints regressed from the posed (skinned) mesh instead of the shaped, unposed one."""

import numpy as np

from deformer_ref import mano
from deformer_ref.mano import MANOPTH21_FROM_MANO

from ._base import mutate


def forward(model, pose, betas=None, trans=None, config=mano.MANOConfig()):
    out = mano.forward(model, pose, betas, trans, config)
    j16 = np.matmul(model.J_regressor, out.vertices)
    joints = out.joints.copy()
    if config.tips is None:
        joints = j16
    elif config.joint_order == "manopth21":
        order = list(MANOPTH21_FROM_MANO)
        for dst, src in enumerate(order):
            if src < 16:
                joints[..., dst, :] = j16[..., src, :]
    else:
        joints[..., :16, :] = j16
    return mano.MANOOutput(out.vertices, joints, j16, out.transforms)


BACKEND = mutate(**{"mano.forward": forward})
