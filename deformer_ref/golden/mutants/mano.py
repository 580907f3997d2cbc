"""The mutants of mano (spec/mano.md): each a one-bug backend, the float32 self-backend with the
function named in @mutant replaced (the docstring says the bug)."""

import dataclasses

import numpy as np

from deformer_ref import mano
from deformer_ref.mano import MANOPTH21_FROM_MANO

from ._base import mutant


@mutant("mano.forward")
def hands_mean_before_pca(model, pose, betas=None, trans=None, config=mano.MANOConfig()):
    """PCA pose with hands_mean added to the coefficients before the basis, not to the axis-angle after it."""
    if config.pose_space != "pca" or config.flat_hand_mean:
        return mano.forward(model, pose, betas, trans, config)
    k = config.ncomps
    pose = np.asarray(pose)
    hand = (pose[..., 3:] + model.hands_mean[:k]) @ model.hands_components[:k]
    aa = np.concatenate([pose[..., :3], hand], -1)
    return mano.forward(
        model, aa, betas, trans, dataclasses.replace(config, pose_space="axis_angle", flat_hand_mean=True)
    )


@mutant("mano.forward")
def joints_from_posed_mesh(model, pose, betas=None, trans=None, config=mano.MANOConfig()):
    """MANO joints regressed from the posed (skinned) mesh instead of the shaped, unposed one."""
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


@mutant("mano.forward")
def left_fix_applied(model, pose, betas=None, trans=None, config=mano.MANOConfig()):
    """The left-hand shapedirs fix applied although the config says off."""
    return mano.forward(model, pose, betas, trans, dataclasses.replace(config, fix_left_shapedirs=True))


@mutant("mano.forward")
def mano_centre_with_trans(model, pose, betas=None, trans=None, config=mano.MANOConfig()):
    """manopth centring applied even when a non-zero trans is given (centre, then add trans)."""
    if trans is not None and np.any(np.asarray(trans) != 0) and config.center_idx is not None:
        config = dataclasses.replace(config, center_mode="always")
    return mano.forward(model, pose, betas, trans, config)


@mutant("mano.forward")
def mano_global_orient_transposed(model, pose, betas=None, trans=None, config=mano.MANOConfig()):
    """MANO with the global rotation applied transposed (R^T, i.e. the root axis-angle negated)."""
    pose = np.array(pose, dtype=np.float64)
    if config.pose_space in ("axis_angle", "pca"):
        pose[..., :3] *= -1
    else:
        pose[..., 0, :, :] = np.swapaxes(pose[..., 0, :, :], -1, -2)
    return mano.forward(model, pose, betas, trans, config)


_PERM = np.array([9 * k + 3 * b + a for k in range(15) for a in range(3) for b in range(3)])


@mutant("mano.forward")
def mano_posedirs_column_major(model, pose, betas=None, trans=None, config=mano.MANOConfig()):
    """Pose blend shapes fed vec(R - I) flattened column-major (numpy order="F") instead of row-major."""
    return mano.forward(dataclasses.replace(model, posedirs=model.posedirs[:, :, _PERM]), pose, betas, trans, config)


@mutant("mano.forward")
def mano_posedirs_without_identity(model, pose, betas=None, trans=None, config=mano.MANOConfig()):
    """Pose blend shapes from vec(R) instead of vec(R - I): posedirs . vec(I) is added even at rest
    (folded into the template, so the joints regressed from it move too)."""
    offset = model.posedirs @ np.tile(np.eye(3).ravel(), 15)
    return mano.forward(dataclasses.replace(model, v_template=model.v_template + offset), pose, betas, trans, config)


@mutant("mano.forward")
def wrong_fingertips(model, pose, betas=None, trans=None, config=mano.MANOConfig()):
    """manopth-tip layers using smplx's fingertip vertex ids (744, 320, 443, 554, 671)."""
    if config.tips == "manopth":
        config = dataclasses.replace(config, tips="smplx")
    return mano.forward(model, pose, betas, trans, config)
