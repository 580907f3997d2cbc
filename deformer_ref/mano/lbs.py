"""MANO forward pass (linear blend skinning) with every convention in circulation (MANO-5..MANO-14)."""
from __future__ import annotations


from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .. import _checks as C
from ..rotation import axis_angle_to_matrix
from .model import NUM_JOINTS, NUM_VERTS, MANOModel, lbs_bases_of

__all__ = ["MANOConfig", "MANOOutput", "PRESETS", "forward", "TIPS", "MANOPTH21_FROM_MANO",
           "pca_coefficients", "mirror_pose"]

# MANO-11: fingertip vertex ids (thumb, index, middle, ring, pinky)
TIPS = {
    "manopth": {"right": (745, 317, 444, 556, 673), "left": (745, 317, 445, 556, 673)},
    "smplx": {"right": (744, 320, 443, 554, 671), "left": (744, 320, 443, 554, 671)},
    "ho3d": {"right": (728, 353, 442, 576, 694), "left": (728, 353, 442, 576, 694)},
}
# MANO-12: manopth21 = cat(16 MANO joints, 5 tips)[MANOPTH21_FROM_MANO]
MANOPTH21_FROM_MANO = (0, 13, 14, 15, 16, 1, 2, 3, 17, 4, 5, 6, 18, 10, 11, 12, 19, 7, 8, 9, 20)
_RODRIGUES = {"exact": None, "manopth": "manopth", "smplx": "smplx"}


@dataclass(frozen=True)
class MANOConfig:
    """MANO-13. How a MANO layer reads its input and shapes its output (defaults: exact, metres).

    pose_space: "axis_angle" (..., 48) | "pca" (..., 3 + ncomps) | "rotmat" (..., 16, 3, 3).
    ncomps: PCA components used (1..45; 45 allowed, as manopth).
    flat_hand_mean: False adds model.hands_mean to the finger pose (after PCA); ignored for rotmat.
    fix_left_shapedirs: negate shapedirs[:, 0, :] of a left model (community fix; default off).
    tips: None | "manopth" | "smplx" | "ho3d": fingertip vertices appended to the 16 joints.
    joint_order: "mano16" (16 MANO joints, then tips) | "manopth21" (needs tips).
    center_idx: joint (in the output order) subtracted from everything, or None.
    center_mode: "manopth" (centre only if trans is None or entirely zero; otherwise add trans) |
      "always" (centre, then add trans).
    units: "m" | "mm" (x1000 after trans and centring, as manopth).
    rodrigues: "exact" | "manopth" | "smplx" (ROT-1..3).
    coord_change: None or a 3x3 matrix M applied last as x @ M.
    """

    pose_space: str = "axis_angle"
    ncomps: int = 45
    flat_hand_mean: bool = True
    fix_left_shapedirs: bool = False
    tips: str | None = "manopth"
    joint_order: str = "manopth21"
    center_idx: int | None = None
    center_mode: str = "manopth"
    units: str = "m"
    rodrigues: str = "exact"
    coord_change: tuple | None = None

    def __post_init__(self):
        C.choice(self.pose_space, "MANOConfig.pose_space", {"axis_angle", "pca", "rotmat"})  # INPUT-8: every field
        C.real_bool(self.flat_hand_mean, "MANOConfig.flat_hand_mean")
        C.real_bool(self.fix_left_shapedirs, "MANOConfig.fix_left_shapedirs")
        if isinstance(self.ncomps, bool) or not isinstance(self.ncomps, (int, np.integer)) or not 1 <= self.ncomps <= 45:
            raise ValueError(f"MANOConfig.ncomps: expected an int in 1..45, got {self.ncomps!r}")
        C.choice(self.tips, "MANOConfig.tips", {None, *TIPS})
        C.choice(self.joint_order, "MANOConfig.joint_order", {"mano16", "manopth21"})
        if self.joint_order == "manopth21" and self.tips is None:
            raise ValueError("MANOConfig.joint_order: 'manopth21' needs tips (got tips=None)")
        C.choice(self.center_mode, "MANOConfig.center_mode", {"manopth", "always"})
        C.choice(self.units, "MANOConfig.units", {"m", "mm"})
        C.choice(self.rodrigues, "MANOConfig.rodrigues", set(_RODRIGUES))
        njoints = 16 if self.tips is None else 21
        if self.center_idx is not None and (isinstance(self.center_idx, (bool, np.bool_)) or not isinstance(
                self.center_idx, (int, np.integer)) or not 0 <= self.center_idx < njoints):
            raise ValueError(f"MANOConfig.center_idx: expected None or 0..{njoints - 1}, got {self.center_idx!r}")
        if self.coord_change is not None:
            m = C.finite_matrix(self.coord_change, "MANOConfig.coord_change", (3, 3))
            object.__setattr__(self, "coord_change", tuple(map(tuple, m.tolist())))


# MANO-14: each library's layer with its own defaults (override with dataclasses.replace)
PRESETS = {
    "manopth": MANOConfig(pose_space="pca", ncomps=6, flat_hand_mean=True, tips="manopth",
                          joint_order="manopth21", center_mode="manopth", units="mm", rodrigues="manopth"),
    "smplx": MANOConfig(pose_space="pca", ncomps=6, flat_hand_mean=False, tips=None, joint_order="mano16",
                        center_mode="always", units="m", rodrigues="smplx"),
    "manotorch": MANOConfig(pose_space="axis_angle", flat_hand_mean=True, tips="manopth",
                            joint_order="manopth21", center_mode="always", units="m", rodrigues="exact"),
    "deformer_dexycb": MANOConfig(pose_space="pca", ncomps=45, flat_hand_mean=False, tips="manopth",
                                  joint_order="manopth21", center_mode="manopth", units="m",
                                  rodrigues="manopth"),
    "deformer_ho3d": MANOConfig(pose_space="axis_angle", flat_hand_mean=True, tips="ho3d",
                                joint_order="manopth21", center_idx=0, center_mode="manopth", units="m",
                                rodrigues="manopth"),
}


class MANOOutput(NamedTuple):
    """vertices (..., 778, 3), joints (..., 21 or 16, 3), joints16 (..., 16, 3) in the output frame;
    transforms (..., 16, 4, 4): the global joint frames G_k of the kinematic chain (model frame, metres)."""
    vertices: np.ndarray
    joints: np.ndarray
    joints16: np.ndarray
    transforms: np.ndarray


def _finger_mean(model, config):
    return np.zeros(45) if config.flat_hand_mean else model.hands_mean


def _rotations(model, pose, config):
    """MANO-6. pose -> (batch dims, rotations (..., 16, 3, 3))."""
    if config.pose_space == "rotmat":
        pose = C.tail(pose, "pose", (NUM_JOINTS, 3, 3))
        return pose.shape[:-3], pose
    if config.pose_space == "axis_angle":
        pose = C.tail(pose, "pose", (48,))
        hand = pose[..., 3:] + _finger_mean(model, config)
    else:
        pose = C.tail(pose, "pose", (3 + config.ncomps,))
        hand = pose[..., 3:] @ model.hands_components[:config.ncomps] + _finger_mean(model, config)
    aa = np.concatenate([pose[..., :3], hand], axis=-1).reshape(pose.shape[:-1] + (NUM_JOINTS, 3))
    return pose.shape[:-1], axis_angle_to_matrix(aa, compat=_RODRIGUES[config.rodrigues])


_CHUNK = 32  # samples per blend + skinning block: the block's temporaries stay cache-sized and are reused


def _kinematics(j_basis, parents, rots, betas):
    """MANO-7/8 joints and forward kinematics. rots (n, 16, 3, 3), betas (n, 10) -> J (n, 16, 3), Rg, tg.

    J_regressor is applied to the bases, not to the shaped mesh: J (T + S beta) = J T + (J S) beta.
    """
    n = rots.shape[0]
    joints = (np.concatenate([betas, np.ones((n, 1))], axis=1) @ j_basis).reshape(n, NUM_JOINTS, 3)
    # G_k = G_parent [R_k | J_k - J_parent]
    rg = np.empty_like(rots)
    tg = np.empty_like(joints)
    rg[:, 0], tg[:, 0] = rots[:, 0], joints[:, 0]
    for k in range(1, NUM_JOINTS):
        p = parents[k]
        rg[:, k] = rg[:, p] @ rots[:, k]
        tg[:, k] = np.einsum("nij,nj->ni", rg[:, p], joints[:, k] - joints[:, p]) + tg[:, p]
    return joints, rg, tg


def _blend_and_skin(bases, rots, betas, a, out):
    """MANO-7/8 vertices, block by block. rots (n, 16, 3, 3), betas (n, 10), A (n, 16, 3, 4) -> out (n, 778, 3).

    v_posed = P (R_1..15 - I) + S beta + T as one GEMM over [pose feature | beta | 1], kept planar
    (coordinate, then vertex); T_v = sum_k w_vk A_k as one GEMM; v = T_v [v_posed; 1].
    """
    n = rots.shape[0]
    blend, _, w_t = bases
    rows = a.transpose(0, 2, 3, 1).reshape(n * 12, NUM_JOINTS)  # (sample, i, j) x joint
    m = min(_CHUNK, n)
    coeff = np.empty((m, 146))
    coeff[:, 145] = 1.0
    vp_buf, tv_buf, v_buf = np.empty((m, 3 * NUM_VERTS)), np.empty((m * 12, NUM_VERTS)), np.empty((m, 3, NUM_VERTS))
    for s0 in range(0, n, _CHUNK):
        m = min(_CHUNK, n - s0)
        np.subtract(rots[s0:s0 + m, 1:].reshape(m, 15, 9), np.eye(3).reshape(9), out=coeff[:m, :135].reshape(m, 15, 9))
        coeff[:m, 135:145] = betas[s0:s0 + m]
        v_posed = np.matmul(coeff[:m], blend, out=vp_buf[:m]).reshape(m, 3, NUM_VERTS)
        tv = np.matmul(rows[s0 * 12:(s0 + m) * 12], w_t, out=tv_buf[:m * 12]).reshape(m, 3, 4, NUM_VERTS)
        v = np.einsum("nijv,njv->niv", tv[:, :, :3], v_posed, out=v_buf[:m])
        for i in range(3):  # + translation, written per coordinate (a (m, 3, 778) -> (m, 778, 3) copy is 3x slower)
            np.add(v[:, i], tv[:, i, 3], out=out[s0:s0 + m, :, i])
    return out


def forward(model: MANOModel, pose, betas=None, trans=None, config: MANOConfig = MANOConfig()) -> MANOOutput:
    """MANO-5..12. The MANO layer.

    pose: (..., 48) axis_angle (global first), (..., 3 + ncomps) pca (global axis-angle first,
    as manopth's th_pose_coeffs), or (..., 16, 3, 3) rotmat. betas (..., 10) or None (zeros),
    trans (..., 3) or None; their batch dims broadcast against the pose's.
    Steps: finger pose (+ mean after PCA), v_shaped = T + S beta, J = J_reg v_shaped,
    R_k = Rodrigues, v_posed = v_shaped + P (R_1..15 - I), forward kinematics, skinning,
    then tips, joint order, trans / centring, units, coord_change.
    """
    if not isinstance(model, MANOModel):
        raise TypeError(f"model: expected a MANOModel, got {type(model).__name__}")
    if not isinstance(config, MANOConfig):
        raise TypeError(f"config: expected a MANOConfig, got {type(config).__name__}")
    batch, rots = _rotations(model, C.as_float(pose, "pose"), config)
    if betas is None:
        betas = np.zeros(10)
    betas = C.tail(C.as_float(betas, "betas"), "betas", (10,))
    try:
        batch = np.broadcast_shapes(batch, betas.shape[:-1])
    except ValueError:
        raise ValueError(f"betas: batch dims {betas.shape[:-1]} do not broadcast against the pose's {batch}") from None
    if trans is not None:
        trans = C.tail(C.as_float(trans, "trans"), "trans", (3,))
        try:
            batch = np.broadcast_shapes(batch, trans.shape[:-1])
        except ValueError:
            raise ValueError(f"trans: batch dims {trans.shape[:-1]} do not broadcast against {batch}") from None
        trans = np.broadcast_to(trans, batch + (3,)).reshape(-1, 1, 3)
    n = int(np.prod(batch))
    rots = np.broadcast_to(rots, batch + (NUM_JOINTS, 3, 3)).reshape(n, NUM_JOINTS, 3, 3)
    betas = np.broadcast_to(betas, batch + (10,)).reshape(n, 10)

    bases = model._lbs_bases
    if config.fix_left_shapedirs and model.side == "left":  # MANO-9
        shapedirs = model.shapedirs.copy()
        shapedirs[:, 0, :] *= -1
        bases = lbs_bases_of(shapedirs, model.posedirs, model.v_template, model.J_regressor, model.weights)
    joints, rg, tg = _kinematics(bases[1], model.parents, rots, betas)
    # skinning: A_k = [Rg_k | tg_k - Rg_k J_k], T_v = sum_k w_vk A_k, v = T_v [v_posed; 1]
    a = np.concatenate([rg, (tg - np.einsum("nkij,nkj->nki", rg, joints))[..., None]], axis=-1)
    verts = _blend_and_skin(bases, rots, betas, a, np.empty((n, NUM_VERTS, 3)))
    transforms = np.zeros((n, NUM_JOINTS, 4, 4))
    transforms[..., :3, :3], transforms[..., :3, 3], transforms[..., 3, 3] = rg, tg, 1.0
    j16 = tg
    out_j = j16
    if config.tips is not None:  # MANO-11/12
        out_j = np.concatenate([j16, verts[:, list(TIPS[config.tips][model.side])]], axis=1)
        if config.joint_order == "manopth21":
            out_j = out_j[:, list(MANOPTH21_FROM_MANO)]
    # MANO-10: translation and centring
    zero_trans = trans is None or not np.any(trans)
    shift = 0.0
    if config.center_idx is not None and (config.center_mode == "always" or zero_trans):
        shift = -out_j[:, config.center_idx:config.center_idx + 1]
    if trans is not None and (config.center_mode == "always" or not zero_trans):
        shift = shift + trans
    if not isinstance(shift, float):
        verts, out_j, j16 = verts + shift, out_j + shift, j16 + shift
    if config.units == "mm":
        verts, out_j, j16 = verts * 1000.0, out_j * 1000.0, j16 * 1000.0
    if config.coord_change is not None:
        m = np.asarray(config.coord_change)
        verts, out_j, j16 = verts @ m, out_j @ m, j16 @ m
    return MANOOutput(verts.reshape(batch + (NUM_VERTS, 3)), out_j.reshape(batch + out_j.shape[1:]),
                      j16.reshape(batch + (NUM_JOINTS, 3)), transforms.reshape(batch + (NUM_JOINTS, 4, 4)))


def pca_coefficients(model: MANOModel, hand_pose, ncomps=45, flat_hand_mean=False):
    """MANO-15. Finger axis-angle (..., 45) -> PCA coefficients (..., ncomps) by least squares.

    Solves c @ comps[:ncomps] = hand_pose - mean (a solve / pinv, not a transpose: the MANO basis
    is not orthonormal); exact for ncomps = 45.
    """
    hand_pose = C.tail(C.as_float(hand_pose, "hand_pose"), "hand_pose", (45,))
    if not isinstance(model, MANOModel):
        raise TypeError(f"model: expected a MANOModel, got {type(model).__name__}")
    if C.positive_int(ncomps, "ncomps") > 45:
        raise ValueError(f"ncomps: expected an int in 1..45, got {ncomps}")
    comps = model.hands_components[:ncomps]
    flat_hand_mean = C.real_bool(flat_hand_mean, "flat_hand_mean")
    target = hand_pose - (0.0 if flat_hand_mean else model.hands_mean)
    return target @ np.linalg.pinv(comps)


def mirror_pose(pose):
    """MANO-16. Mirror an axis-angle pose (..., 3k) between left and right: negate y and z."""
    pose = C.as_float(pose, "pose")
    if pose.ndim < 1 or pose.shape[-1] % 3:
        raise ValueError(f"pose: expected shape (..., 3k), got {tuple(pose.shape)}")
    return pose * np.tile([1.0, -1.0, -1.0], pose.shape[-1] // 3)



