"""Golden cases of the mano component (spec/mano.md)."""

from __future__ import annotations

import numpy as np

from ...mano import PRESETS, MANOConfig
from .builders import normal, rotmats, synthetic_model
from .registry import case


def _pose(rng, n, scale=0.5):
    return normal(rng, n, 48, scale=scale)


def _preset(name, pose_dim, side="right"):
    """A case for PRESETS[name]: three poses of `pose_dim` values, three shapes."""

    def build(rng):
        return [synthetic_model(side), normal(rng, 3, pose_dim, scale=0.5), normal(rng, 3, 10)], {
            "config": PRESETS[name]
        }

    return build


case("mano/preset_manopth", "mano.forward")(_preset("manopth", 9))
case("mano/preset_smplx", "mano.forward")(_preset("smplx", 9))
case("mano/preset_manotorch", "mano.forward")(_preset("manotorch", 48))
case("mano/preset_deformer_dexycb", "mano.forward")(_preset("deformer_dexycb", 48))
case("mano/preset_deformer_dexycb_left", "mano.forward")(_preset("deformer_dexycb", 48, "left"))
case("mano/preset_deformer_ho3d", "mano.forward")(_preset("deformer_ho3d", 48))
case("mano/preset_deformer_ho3d_left", "mano.forward")(_preset("deformer_ho3d", 48, "left"))


@case("mano/axis_angle_exact_with_trans", "mano.forward")
def _(rng):
    return [synthetic_model("right"), _pose(rng, 2), normal(rng, 10), normal(rng, 2, 3, scale=0.2)], {
        "config": MANOConfig()
    }


@case("mano/rotmat_input", "mano.forward")
def _(rng):
    return [synthetic_model("right"), rotmats(rng, 32).reshape(2, 16, 3, 3), normal(rng, 2, 10)], {
        "config": MANOConfig(pose_space="rotmat")
    }


@case("mano/pca_45_mean_after_pca", "mano.forward")
def _(rng):
    return [synthetic_model("right"), normal(rng, 2, 48, scale=0.5), None], {
        "config": MANOConfig(pose_space="pca", ncomps=45, flat_hand_mean=False)
    }


@case("mano/left_shapedirs_fix_on", "mano.forward")
def _(rng):
    return [synthetic_model("left"), _pose(rng, 2), normal(rng, 2, 10, scale=2.0)], {
        "config": MANOConfig(fix_left_shapedirs=True)
    }


@case("mano/left_shapedirs_fix_off", "mano.forward")
def _(rng):
    return [synthetic_model("left"), _pose(rng, 2), normal(rng, 2, 10, scale=2.0)], {"config": MANOConfig()}


@case("mano/mm_centred_mano16_tips", "mano.forward")
def _(rng):
    cfg = MANOConfig(
        tips="ho3d",
        joint_order="mano16",
        center_idx=9,
        center_mode="always",
        units="mm",
        coord_change=((1.0, 0, 0), (0, -1.0, 0), (0, 0, -1.0)),
    )
    return [synthetic_model("right"), _pose(rng, 2), normal(rng, 2, 10), normal(rng, 3, scale=0.1)], {"config": cfg}


@case(
    "mano/centring_skipped_for_nonzero_batch_trans",
    "mano.forward",
    note="MANO-10: manopth tests the whole batch's trans: one non-zero row switches centring off for all",
)
def _(rng):
    tr = np.zeros((3, 3))
    tr[1] = [0.05, -0.02, 0.3]
    return [synthetic_model("right"), _pose(rng, 3), normal(rng, 3, 10), tr], {"config": PRESETS["deformer_ho3d"]}


@case("mano/pca_coefficients", "mano.pca_coefficients")
def _(rng):
    return [synthetic_model("right"), normal(rng, 3, 45, scale=0.4), 12], {}


@case("mano/mirror_pose", "mano.mirror_pose")
def _(rng):
    return [normal(rng, 2, 48)], {}
