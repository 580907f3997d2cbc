"""The one registry of golden cases. Each case: id "component/case", the public function it calls
(dotted path inside deformer_ref), a seeded input builder, and (through its component) its
tolerances. regenerate / verify / check / the pytest plugin all read CASES; nothing else lists cases.
"""
from __future__ import annotations


import zlib
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..mano import PRESETS, MANOConfig
from .codec import synth


@dataclass(frozen=True)
class Case:
    id: str
    function: str                 # e.g. "attention.multi_head_attention"
    build: Callable               # rng -> (args list, kwargs dict)
    large: bool = False           # generated on demand only (--include-large), never committed
    note: str = ""

    @property
    def component(self):
        return self.id.split("/", 1)[0]

    @property
    def seed(self):
        return zlib.crc32(self.id.encode())


CASES: list = []


def case(id, function, note="", large=False):
    def deco(fn):
        if any(c.id == id for c in CASES):
            raise ValueError(f"duplicate golden case id {id!r}")
        CASES.append(Case(id, function, fn, large=large, note=note))
        return fn
    return deco


def _n(rng, *shape, scale=1.0):
    return rng.normal(scale=scale, size=shape)


def _mha(rng, e, prefix=""):
    return {f"{prefix}in_proj_weight": _n(rng, 3 * e, e, scale=0.3), f"{prefix}in_proj_bias": _n(rng, 3 * e, scale=0.1),
            f"{prefix}out_proj.weight": _n(rng, e, e, scale=0.3), f"{prefix}out_proj.bias": _n(rng, e, scale=0.1)}


def _layer(rng, e, ff, decoder=False, prefix=""):
    p = _mha(rng, e, prefix + "self_attn.")
    if decoder:
        p.update(_mha(rng, e, prefix + "multihead_attn."))
    p.update({prefix + "linear1.weight": _n(rng, ff, e, scale=e ** -0.5), prefix + "linear1.bias": _n(rng, ff, scale=0.1),
              prefix + "linear2.weight": _n(rng, e, ff, scale=ff ** -0.5), prefix + "linear2.bias": _n(rng, e, scale=0.1)})
    for nm in (("norm1", "norm2", "norm3") if decoder else ("norm1", "norm2")):
        p[f"{prefix}{nm}.weight"] = 1 + _n(rng, e, scale=0.1)
        p[f"{prefix}{nm}.bias"] = _n(rng, e, scale=0.1)
    return p


def _stack(rng, e, ff, n, decoder=False, norm=True):
    p = {}
    for i in range(n):
        p.update(_layer(rng, e, ff, decoder, f"layers.{i}."))
    if norm:
        p["norm.weight"], p["norm.bias"] = 1 + _n(rng, e, scale=0.1), _n(rng, e, scale=0.1)
    return p


def _gru(rng, i, h, layers, bi):
    p = {}
    for k in range(layers):
        for sfx in ([""] + (["_reverse"] if bi else [])):
            ins = i if k == 0 else h * (2 if bi else 1)
            p[f"weight_ih_l{k}{sfx}"] = _n(rng, 3 * h, ins, scale=0.3)
            p[f"weight_hh_l{k}{sfx}"] = _n(rng, 3 * h, h, scale=0.3)
            p[f"bias_ih_l{k}{sfx}"] = _n(rng, 3 * h, scale=0.1)
            p[f"bias_hh_l{k}{sfx}"] = _n(rng, 3 * h, scale=0.1)
    return p


def _axes(rng, n):
    a = rng.normal(size=(n, 3))
    return a / np.linalg.norm(a, axis=-1, keepdims=True)


def _rotmats(rng, n):
    from ..rotation import axis_angle_to_matrix
    return axis_angle_to_matrix(_axes(rng, n) * rng.uniform(0.1, 3.0, size=(n, 1)))


# ---------------------------------------------------------------------------------------------- nn
@case("nn/linear_batched", "nn.linear")
def _(rng):
    return [_n(rng, 2, 3, 5), _n(rng, 4, 5), _n(rng, 4)], {}


@case("nn/linear_no_bias", "nn.linear")
def _(rng):
    return [_n(rng, 7, 6), _n(rng, 3, 6)], {}


@case("nn/layer_norm", "nn.layer_norm")
def _(rng):
    return [_n(rng, 2, 4, 16, scale=3.0) + 5.0, 1 + _n(rng, 16, scale=0.2), _n(rng, 16, scale=0.2)], {}


@case("nn/layer_norm_small_variance", "nn.layer_norm", note="NN-2: std ~1e-2, so eps = 1e-5 matters")
def _(rng):
    return [_n(rng, 3, 16, scale=0.01), 1 + _n(rng, 16, scale=0.2), _n(rng, 16, scale=0.2)], {}


@case("nn/relu", "nn.relu")
def _(rng):
    return [_n(rng, 3, 9)], {}


@case("nn/leaky_relu_default_slope", "nn.leaky_relu")
def _(rng):
    return [_n(rng, 3, 9)], {}


@case("nn/softmax_large_logits", "nn.softmax")
def _(rng):
    return [_n(rng, 4, 6, scale=300.0)], {"axis": -1}


@case("nn/softmax_axis0", "nn.softmax")
def _(rng):
    return [_n(rng, 5, 3)], {"axis": 0}


@case("nn/mlp_detr_3_layers", "nn.mlp")
def _(rng):
    p = {"layers.0.weight": _n(rng, 8, 8, scale=0.4), "layers.0.bias": _n(rng, 8, scale=0.1),
         "layers.1.weight": _n(rng, 8, 8, scale=0.4), "layers.1.bias": _n(rng, 8, scale=0.1),
         "layers.2.weight": _n(rng, 21, 8, scale=0.4), "layers.2.bias": _n(rng, 21, scale=0.1)}
    return [_n(rng, 2, 10, 8), p, 3], {}


# --------------------------------------------------------------------------------------- attention
@case("attention/sdpa_no_mask", "attention.scaled_dot_product_attention")
def _(rng):
    return [_n(rng, 2, 3, 5, 8), _n(rng, 2, 3, 7, 8), _n(rng, 2, 3, 7, 4)], {}


@case("attention/sdpa_bool_mask", "attention.scaled_dot_product_attention")
def _(rng):
    m = rng.random((5, 7)) < 0.4
    m[:, 0] = False
    return [_n(rng, 2, 5, 8), _n(rng, 2, 7, 8), _n(rng, 2, 7, 4), m], {}


@case("attention/sdpa_float_mask", "attention.scaled_dot_product_attention")
def _(rng):
    return [_n(rng, 5, 8), _n(rng, 7, 8), _n(rng, 7, 4), _n(rng, 5, 7)], {}


@case("attention/mha_self", "attention.multi_head_attention")
def _(rng):
    x = _n(rng, 2, 6, 16)
    return [x, x, x, _mha(rng, 16), 4], {}


@case("attention/mha_cross_key_padding", "attention.multi_head_attention")
def _(rng):
    kpm = rng.random((3, 9)) < 0.3
    kpm[:, 0] = False
    return [_n(rng, 3, 2, 16), _n(rng, 3, 9, 16), _n(rng, 3, 9, 16), _mha(rng, 16), 2], {"key_padding_mask": kpm}


@case("attention/mha_bool_and_float_masks", "attention.multi_head_attention")
def _(rng):
    am = rng.random((4, 5)) < 0.3
    am[:, 1] = False
    x = _n(rng, 2, 4, 8)
    k = _n(rng, 2, 5, 8)
    return [x, k, k, _mha(rng, 8), 2], {"attn_mask": am, "key_padding_mask": _n(rng, 2, 5)}


@case("attention/mha_per_head_mask", "attention.multi_head_attention")
def _(rng):
    x = _n(rng, 2, 4, 8)
    return [x, x, x, _mha(rng, 8), 2], {"attn_mask": _n(rng, 2, 2, 4, 4)}


@case("attention/mha_fully_masked_row_nan", "attention.multi_head_attention",
      note="ATTN-5: the first query row sees no key: NaN, as torch")
def _(rng):
    am = np.zeros((3, 3), bool)
    am[0] = True
    x = _n(rng, 3, 8)
    return [x, x, x, _mha(rng, 8), 2], {"attn_mask": am}


# ------------------------------------------------------------------------------------- transformer
@case("transformer/encoder_layer_post_norm", "transformer.encoder_layer")
def _(rng):
    return [_n(rng, 2, 10, 16), _layer(rng, 16, 24), 4], {"pos": _n(rng, 10, 16)}


@case("transformer/encoder_layer_pre_norm_padding", "transformer.encoder_layer")
def _(rng):
    kpm = np.zeros((2, 10), bool)
    kpm[1, 7:] = True
    return [_n(rng, 2, 10, 16), _layer(rng, 16, 24), 4], {"pos": _n(rng, 2, 10, 16), "key_padding_mask": kpm,
                                                          "normalize_before": True}


@case("transformer/decoder_layer_post_norm", "transformer.decoder_layer")
def _(rng):
    return [_n(rng, 2, 1, 16), _n(rng, 2, 12, 16), _layer(rng, 16, 24, decoder=True), 4], {
        "pos": _n(rng, 12, 16), "query_pos": _n(rng, 1, 16)}


@case("transformer/decoder_layer_pre_norm", "transformer.decoder_layer")
def _(rng):
    return [_n(rng, 2, 3, 16), _n(rng, 2, 12, 16), _layer(rng, 16, 24, decoder=True), 2], {
        "pos": _n(rng, 12, 16), "query_pos": _n(rng, 3, 16), "normalize_before": True}


@case("transformer/encoder_with_final_norm", "transformer.encoder")
def _(rng):
    return [_n(rng, 3, 8, 16), _stack(rng, 16, 24, 2), 2, 4], {"pos": _n(rng, 8, 16)}


@case("transformer/decoder_return_intermediate", "transformer.decoder")
def _(rng):
    return [np.zeros((2, 1, 16)), _n(rng, 2, 9, 16), _stack(rng, 16, 24, 3, decoder=True), 3, 4], {
        "pos": _n(rng, 9, 16), "query_pos": _n(rng, 1, 16), "return_intermediate": True}


@case("transformer/decoder_last_only", "transformer.decoder")
def _(rng):
    return [_n(rng, 2, 2, 16), _n(rng, 2, 9, 16), _stack(rng, 16, 24, 2, decoder=True), 2, 2], {
        "pos": _n(rng, 9, 16), "query_pos": _n(rng, 2, 16)}


# ------------------------------------------------------------------------------------------ posenc
@case("posenc/sine_2d_roi_32", "posenc.sine_2d")
def _(rng):
    return [32, 32], {"num_pos_feats": 16}


@case("posenc/sine_2d_rectangular", "posenc.sine_2d")
def _(rng):
    return [4, 7, 6], {}


@case("posenc/sine_1d_T7", "posenc.sine_1d")
def _(rng):
    return [7, 64], {}


@case("posenc/sine_1d_T1", "posenc.sine_1d")
def _(rng):
    return [1, 16], {}


# ----------------------------------------------------------------------------------------- heatmap
@case("heatmap/soft_argmax_21_joints", "heatmap.spatial_soft_argmax")
def _(rng):
    return [_n(rng, 2, 21, 8, 8, scale=2.0), 1 + _n(rng, 21, 1, scale=0.3)], {}


@case("heatmap/soft_argmax_peaked", "heatmap.spatial_soft_argmax")
def _(rng):
    lg = _n(rng, 3, 5, 6, scale=0.5)
    lg[:, 1, 2] += 4.0
    return [lg, np.array([1.0, 5.0, 20.0])], {}


# ---------------------------------------------------------------------------------------- rotation
@case("rotation/axis_angle_to_matrix_random", "rotation.axis_angle_to_matrix")
def _(rng):
    return [_n(rng, 4, 5, 3)], {}


@case("rotation/axis_angle_to_matrix_near_zero", "rotation.axis_angle_to_matrix",
      note="angles 0 .. 1e-3 (Taylor branch), and the smplx NaN point -1e-8 (1, 1, 1)")
def _(rng):
    ang = np.array([0.0, 1e-12, 1e-9, 1e-8, 1e-6, 1e-4, 9e-4, 1.1e-3])
    aa = _axes(rng, len(ang)) * ang[:, None]
    return [np.concatenate([aa, np.full((1, 3), -1e-8)])], {}


@case("rotation/axis_angle_to_matrix_near_pi", "rotation.axis_angle_to_matrix")
def _(rng):
    return [_axes(rng, 6) * (np.pi - np.array([0, 1e-9, 1e-6, 1e-3, -1e-3, 0.5]))[:, None]], {}


@case("rotation/axis_angle_to_matrix_manopth", "rotation.axis_angle_to_matrix")
def _(rng):
    return [_n(rng, 8, 3)], {"compat": "manopth"}


@case("rotation/axis_angle_to_matrix_smplx", "rotation.axis_angle_to_matrix")
def _(rng):
    return [_n(rng, 8, 3)], {"compat": "smplx"}


@case("rotation/matrix_to_axis_angle_random", "rotation.matrix_to_axis_angle")
def _(rng):
    return [_rotmats(rng, 12)], {}


@case("rotation/matrix_to_axis_angle_near_zero", "rotation.matrix_to_axis_angle")
def _(rng):
    from ..rotation import axis_angle_to_matrix
    return [axis_angle_to_matrix(_axes(rng, 5) * np.array([0, 1e-9, 1e-6, 1e-4, 1e-2])[:, None])], {}


@case("rotation/matrix_to_axis_angle_near_pi", "rotation.matrix_to_axis_angle")
def _(rng):
    from ..rotation import axis_angle_to_matrix
    aa = _axes(rng, 5) * (np.pi - np.array([1e-6, 1e-5, 1e-4, 1e-3, 1e-2]))[:, None]
    return [axis_angle_to_matrix(aa)], {}


@case("rotation/matrix_to_axis_angle_kornia", "rotation.matrix_to_axis_angle")
def _(rng):
    return [_rotmats(rng, 12)], {"compat": "kornia"}


@case("rotation/rot6d_to_matrix_random", "rotation.rot6d_to_matrix")
def _(rng):
    return [_n(rng, 3, 16, 6)], {}


@case("rotation/rot6d_to_matrix_degenerate", "rotation.rot6d_to_matrix",
      note="ROT-7: a1 = 0 and a2 exactly parallel to a1 give finite matrices with zero columns "
           "(nearly parallel input is ill-posed: its b2 is rounding noise, so it is not a golden case)")
def _(rng):
    return [np.array([[0, 0, 0, 1.0, 2, 3], [2.0, 0, 0, -3, 0, 0], [0.3, -1, 2, 0.5, 0.1, -0.2]])], {}


@case("rotation/matrix_to_rot6d", "rotation.matrix_to_rot6d")
def _(rng):
    return [_rotmats(rng, 6)], {}


@case("rotation/axis_angle_to_quaternion", "rotation.axis_angle_to_quaternion")
def _(rng):
    return [np.concatenate([_n(rng, 6, 3), _axes(rng, 2) * 1e-5])], {}


@case("rotation/quaternion_to_matrix", "rotation.quaternion_to_matrix")
def _(rng):
    return [_n(rng, 7, 4)], {}


@case("rotation/matrix_to_quaternion", "rotation.matrix_to_quaternion")
def _(rng):
    return [_rotmats(rng, 10)], {}


@case("rotation/quaternion_to_axis_angle", "rotation.quaternion_to_axis_angle")
def _(rng):
    return [_n(rng, 7, 4)], {}


# -------------------------------------------------------------------------------------------- mano
def _pose(rng, n, scale=0.5):
    return _n(rng, n, 48, scale=scale)


for _name, _cfg, _dim, _side in (
        ("preset_manopth", PRESETS["manopth"], 9, "right"),
        ("preset_smplx", PRESETS["smplx"], 9, "right"),
        ("preset_manotorch", PRESETS["manotorch"], 48, "right"),
        ("preset_deformer_dexycb", PRESETS["deformer_dexycb"], 48, "right"),
        ("preset_deformer_dexycb_left", PRESETS["deformer_dexycb"], 48, "left"),
        ("preset_deformer_ho3d", PRESETS["deformer_ho3d"], 48, "right"),
        ("preset_deformer_ho3d_left", PRESETS["deformer_ho3d"], 48, "left")):
    def _build(rng, cfg=_cfg, dim=_dim, side=_side):
        return [synth(side), _n(rng, 3, dim, scale=0.5), _n(rng, 3, 10)], {"config": cfg}
    case(f"mano/{_name}", "mano.forward")(_build)


@case("mano/axis_angle_exact_with_trans", "mano.forward")
def _(rng):
    return [synth("right"), _pose(rng, 2), _n(rng, 10), _n(rng, 2, 3, scale=0.2)], {"config": MANOConfig()}


@case("mano/rotmat_input", "mano.forward")
def _(rng):
    return [synth("right"), _rotmats(rng, 32).reshape(2, 16, 3, 3), _n(rng, 2, 10)], {
        "config": MANOConfig(pose_space="rotmat")}


@case("mano/pca_45_mean_after_pca", "mano.forward")
def _(rng):
    return [synth("right"), _n(rng, 2, 48, scale=0.5), None], {
        "config": MANOConfig(pose_space="pca", ncomps=45, flat_hand_mean=False)}


@case("mano/left_shapedirs_fix_on", "mano.forward")
def _(rng):
    return [synth("left"), _pose(rng, 2), _n(rng, 2, 10, scale=2.0)], {"config": MANOConfig(fix_left_shapedirs=True)}


@case("mano/left_shapedirs_fix_off", "mano.forward")
def _(rng):
    return [synth("left"), _pose(rng, 2), _n(rng, 2, 10, scale=2.0)], {"config": MANOConfig()}


@case("mano/mm_centred_mano16_tips", "mano.forward")
def _(rng):
    cfg = MANOConfig(tips="ho3d", joint_order="mano16", center_idx=9, center_mode="always", units="mm",
                     coord_change=((1.0, 0, 0), (0, -1.0, 0), (0, 0, -1.0)))
    return [synth("right"), _pose(rng, 2), _n(rng, 2, 10), _n(rng, 3, scale=0.1)], {"config": cfg}


@case("mano/centring_skipped_for_nonzero_batch_trans", "mano.forward",
      note="MANO-10: manopth tests the whole batch's trans: one non-zero row switches centring off for all")
def _(rng):
    tr = np.zeros((3, 3))
    tr[1] = [0.05, -0.02, 0.3]
    return [synth("right"), _pose(rng, 3), _n(rng, 3, 10), tr], {"config": PRESETS["deformer_ho3d"]}


@case("mano/pca_coefficients", "mano.pca_coefficients")
def _(rng):
    return [synth("right"), _n(rng, 3, 45, scale=0.4), 12], {}


@case("mano/mirror_pose", "mano.mirror_pose")
def _(rng):
    return [_n(rng, 2, 48)], {}


# ------------------------------------------------------------------------------------------ fusion
def _motions(rng, B, T, D=96):
    return [_n(rng, B, T, D, scale=0.5), _n(rng, B, T, D, scale=0.1), _n(rng, B, T, D, scale=0.1)]


@case("fusion/warp_poses_T7", "fusion.warp_poses")
def _(rng):
    return _motions(rng, 2, 7), {}


@case("fusion/warp_poses_T1", "fusion.warp_poses")
def _(rng):
    return _motions(rng, 2, 1, 6), {}


@case("fusion/fusion_weights_huge", "fusion.fusion_weights",
      note="confidences up to 1e3: a softmax without max subtraction overflows")
def _(rng):
    return [np.array([[1e3, -1e3, 0.0, 999.0, 3.0], [0.1, 0.2, 0.3, 0.4, 0.5]])], {}


@case("fusion/fuse_all_frames", "fusion.fuse")
def _(rng):
    return [_n(rng, 2, 5, 5, 12), _n(rng, 2, 5, scale=2.0)], {}


@case("fusion/fuse_center_T7", "fusion.fuse_center")
def _(rng):
    return _motions(rng, 2, 7) + [_n(rng, 2, 7, scale=2.0)], {}


@case("fusion/fuse_center_T4", "fusion.fuse_center", note="FUSION-5: even T, the centre is T // 2 = 2")
def _(rng):
    return _motions(rng, 2, 4) + [_n(rng, 2, 4, scale=2.0)], {}


@case("fusion/fuse_center_T1", "fusion.fuse_center")
def _(rng):
    return _motions(rng, 3, 1) + [_n(rng, 3, 1)], {}


# ------------------------------------------------------------------------------------------ losses
@case("losses/max_mse_mean", "losses.max_mse")
def _(rng):
    return [_n(rng, 2, 3, 50, 3, scale=0.01), _n(rng, 2, 3, 50, 3, scale=0.01)], {}


@case("losses/max_mse_none_with_zero_error", "losses.max_mse", note="LOSS-1: a sample with zero error gives 0")
def _(rng):
    t = _n(rng, 3, 21, 3)
    p = t + _n(rng, 3, 21, 3, scale=0.1)
    p[1] = t[1]
    return [p, t], {"reduction": "none"}


@case("losses/max_mse_weights", "losses.max_mse_weights")
def _(rng):
    return [_n(rng, 2, 21, 3), _n(rng, 2, 21, 3)], {}


@case("losses/mse", "losses.mse")
def _(rng):
    return [_n(rng, 4, 16, 3, 3), _n(rng, 4, 16, 3, 3)], {}


@case("losses/joint2d_loss", "losses.joint2d_loss", note="LOSS-4: exact zeros in gt are invalid (gt > 0)")
def _(rng):
    gt = rng.uniform(-0.3, 1, (4, 21, 2))
    gt[:, ::3] = 0.0
    return [rng.uniform(0, 1, (4, 21, 2)), gt], {"weight": 100.0}


@case("losses/lsgan_generator", "losses.lsgan_generator_loss")
def _(rng):
    return [_n(rng, 6, 1)], {"weight": 10.0}


@case("losses/lsgan_discriminator", "losses.lsgan_discriminator_loss")
def _(rng):
    return [_n(rng, 6, 1), _n(rng, 4, 1)], {}


@case("losses/lsgan_generator_per_batch_not_mean", "losses.lsgan_generator_loss",
      note="LOSS-5: the sum is divided by the batch (first dim), not by the number of elements")
def _(rng):
    return [_n(rng, 5, 3)], {}


@case("losses/lsgan_discriminator_per_batch", "losses.lsgan_discriminator_loss")
def _(rng):
    return [_n(rng, 3, 2), _n(rng, 5, 2)], {}


@case("losses/smooth_loss", "losses.smooth_loss")
def _(rng):
    return [np.cumsum(_n(rng, 2, 7, 48, scale=0.1), axis=1)], {"lambda_vel": 1.0, "lambda_acc": 10.0}


def _loss_dicts(rng, B=2, T=3, V=30):
    def fr():
        return {"verts3d": _n(rng, B * T, V, 3, scale=0.05), "joints3d": _n(rng, B * T, 21, 3, scale=0.05),
                "mano_pose": _rotmats(rng, B * T * 16).reshape(B * T, 16, 3, 3), "mano_shape": _n(rng, B * T, 10)}
    pred, gt = fr(), fr()
    for pre in ("fw_", "bw_"):
        pred.update({pre + k: v for k, v in fr().items() if k != "mano_shape"})
    pred.update(t_verts3d=_n(rng, B, V, 3, scale=0.05), t_joints3d=_n(rng, B, 21, 3, scale=0.05),
                t_mano_pose=_rotmats(rng, B * 16).reshape(B, 16, 3, 3))
    return pred, gt


@case("losses/mano_loss_maxmse", "losses.mano_loss")
def _(rng):
    pred, gt = _loss_dicts(rng)
    return [pred, gt], {"lambdas": {"regulshape": 100.0, "regulpose": 1.0}}


@case("losses/mano_loss_mse", "losses.mano_loss")
def _(rng):
    pred, gt = _loss_dicts(rng)
    return [pred, gt], {"loss_base": "mse"}


@case("losses/dynamic_mano_loss", "losses.dynamic_mano_loss")
def _(rng):
    pred, gt = _loss_dicts(rng)
    return [pred, gt, 2, 3], {"temporal_constrained": True}


# ----------------------------------------------------------------------------------- discriminator
def _disc(rng, H=16, L=2, bi=False, pool="attention"):
    p = {f"gru.{k}": v for k, v in _gru(rng, 46, H, L, bi).items()}
    F = H * (2 if bi else 1)
    for i in range(3):
        o = 1 if i == 2 else F
        p[f"attention.attention.{3 * i}.weight"] = _n(rng, o, F, scale=0.3)
        p[f"attention.attention.{3 * i}.bias"] = _n(rng, o, scale=0.1)
    p["fc.weight"] = _n(rng, 1, 2 * F if pool == "concat" else F, scale=0.3)
    p["fc.bias"] = _n(rng, 1, scale=0.1)
    return p


@case("discriminator/gru_2_layers", "discriminator.gru")
def _(rng):
    return [_n(rng, 3, 7, 5), _gru(rng, 5, 8, 2, False), 2], {}


@case("discriminator/gru_bidirectional_h0", "discriminator.gru")
def _(rng):
    return [_n(rng, 2, 6, 4), _gru(rng, 4, 5, 2, True), 2], {"bidirectional": True, "h0": _n(rng, 4, 2, 5)}


@case("discriminator/attention_pool", "discriminator.attention_pool")
def _(rng):
    p = {k[len("attention."):]: v for k, v in _disc(rng).items() if k.startswith("attention.")}
    return [_n(rng, 3, 7, 16), p, 3], {}


for _pool in ("attention", "concat", "last"):
    def _build(rng, pool=_pool):
        return [_n(rng, 3, 7, 46), _disc(rng, pool=pool)], {"feature_pool": pool}
    case(f"discriminator/motion_discriminator_{_pool}", "discriminator.motion_discriminator")(_build)


@case("discriminator/motion_discriminator_bidirectional", "discriminator.motion_discriminator")
def _(rng):
    return [_n(rng, 2, 7, 46), _disc(rng, bi=True)], {"bidirectional": True}


# ----------------------------------------------------------------------------------------- metrics
@case("metrics/procrustes_align_default", "metrics.procrustes_align")
def _(rng):
    gt = _n(rng, 3, 21, 3, scale=0.05)
    pred = gt * np.array([-1.0, 1, 1]) * 1.2 + _n(rng, 3, 21, 3, scale=0.005)  # mirrored: det R = -1
    return [pred, gt], {}


@case("metrics/procrustes_align_proper_rotation", "metrics.procrustes_align")
def _(rng):
    gt = _n(rng, 3, 21, 3, scale=0.05)
    pred = gt * np.array([-1.0, 1, 1]) + _n(rng, 3, 21, 3, scale=0.005)
    return [pred, gt], {"allow_reflection": False}


@case("metrics/procrustes_align_rigid", "metrics.procrustes_align")
def _(rng):
    return [_n(rng, 21, 3), _n(rng, 21, 3)], {"scale": False}


@case("metrics/mpjpe", "metrics.mpjpe")
def _(rng):
    return [_n(rng, 4, 21, 3, scale=0.05), _n(rng, 4, 21, 3, scale=0.05)], {}


@case("metrics/pa_mpjpe", "metrics.pa_mpjpe")
def _(rng):
    gt = _n(rng, 4, 21, 3, scale=0.05)
    return [gt + _n(rng, 4, 21, 3, scale=0.01), gt], {}


@case("metrics/root_aligned_mpjpe", "metrics.root_aligned_mpjpe")
def _(rng):
    return [_n(rng, 4, 21, 3, scale=0.05), _n(rng, 4, 21, 3, scale=0.05)], {"root": 0}


@case("metrics/pck_auc_with_perfect_joints", "metrics.pck_auc",
      note="some joints are exact (d = 0 <= th = 0 counts), others far from every threshold step")
def _(rng):
    gt = _n(rng, 20, 21, 3, scale=0.05)
    th = np.linspace(0.0, 0.05, 11)
    d = rng.choice(np.concatenate([[0.0], (th[:-1] + th[1:]) / 2, [0.07]]), size=(20, 21))
    pred = gt + _axes(rng, 420).reshape(20, 21, 3) * d[..., None]
    return [pred, gt], {"thresholds": th}


@case("metrics/pck_auc_visibility", "metrics.pck_auc",
      note="MET-3: per-keypoint averaging over visible samples differs from a global average")
def _(rng):
    gt = _n(rng, 30, 21, 3, scale=0.05)
    pred = gt + _n(rng, 30, 21, 3, scale=0.01) * np.linspace(0.2, 3, 21)[None, :, None]
    vis = rng.random((30, 21)) < np.linspace(0.2, 1.0, 21)[None]
    vis[0] = True
    return [pred, gt], {"visible": vis}


@case("metrics/f_score_5mm", "metrics.f_score")
def _(rng):
    gt = _n(rng, 200, 3, scale=0.05)
    return [gt + _n(rng, 200, 3, scale=0.004), gt, 0.005], {}


@case("metrics/f_score_at_threshold", "metrics.f_score",
      note="MET-4: dyadic coordinates put distances exactly at the threshold; strict d < th excludes them")
def _(rng):
    gt = rng.integers(-40, 40, size=(60, 3)) / 8.0
    pred = gt.copy()
    pred[::2, 0] += 0.125
    pred[1::4, 1] += 0.0625
    return [pred, gt, 0.125], {}


@case("metrics/accel_error_visible", "metrics.accel_error")
def _(rng):
    vis = np.ones(12, bool)
    vis[5] = False
    return [_n(rng, 12, 21, 3, scale=0.05), _n(rng, 12, 21, 3, scale=0.05)], {"visible": vis}


@case("metrics/reorder_joints", "metrics.reorder_joints")
def _(rng):
    return [_n(rng, 2, 21, 3), "ho3d", "manopth21"], {}


# ------------------------------------------------------------------------------------------- model
def _tiny(rng, B=2, T=5, **over):
    from ..model import DeformerConfig
    from ..params import init_params
    cfg = DeformerConfig.tiny(**over)
    feats = _n(rng, B, T, cfg.channels, cfg.roi_res, cfg.roi_res)
    return cfg, feats, init_params(cfg, seed=int(rng.integers(1 << 31)))


@case("model/tiny_eval_intermediates", "model.forward")
def _(rng):
    cfg, f, p = _tiny(rng)
    return [f, p, cfg, {"right": synth("right"), "left": synth("left")}], {
        "roots3d": _n(rng, 2, 5, 3, scale=0.3), "return_intermediates": True}


@case("model/tiny_train_intermediates", "model.forward")
def _(rng):
    cfg, f, p = _tiny(rng)
    return [f, p, cfg, {"right": synth("right"), "left": synth("left")}], {
        "side": np.array([[0] * 5, [1] * 5]), "mode": "train", "return_intermediates": True}


@case("model/tiny_eval_T1_left", "model.forward")
def _(rng):
    cfg, f, p = _tiny(rng, B=2, T=1)
    return [f, p, cfg, {"left": synth("left")}], {"side": np.ones((2, 1), np.int64)}


@case("model/tiny_eval_ho3d_fusion_all", "model.forward")
def _(rng):
    cfg, f, p = _tiny(rng, B=1, T=4, mano_preset="deformer_ho3d", fusion="all")
    return [f, p, cfg, synth("right")], {"roots3d": _n(rng, 1, 4, 3, scale=0.3)}


@case("model/decode_pose6d", "model.decode_pose6d")
def _(rng):
    return [_n(rng, 2, 3, 96)], {}


@case("model/paper_scale_eval", "model.forward", large=True,
      note="paper scale (C=256, 32x32, 3+3 layers, T=7); generated on demand with --include-large")
def _(rng):
    from ..model import DeformerConfig
    from ..params import init_params
    cfg = DeformerConfig()
    return [_n(rng, 1, 7, 256, 32, 32), init_params(cfg, seed=0), cfg, synth("right")], {
        "roots3d": _n(rng, 1, 7, 3, scale=0.3), "return_intermediates": True}


def get(case_id) -> Case:
    for c in CASES:
        if c.id == case_id:
            return c
    raise KeyError(case_id)


def select(only=None, include_large=False):
    """Cases matching `only` (fnmatch pattern or substring of the id, comma-separated)."""
    import fnmatch
    pats = [p.strip() for p in only.split(",")] if only else None
    out = []
    for c in CASES:
        if c.large and not include_large:
            continue
        if pats and not any(fnmatch.fnmatch(c.id, p) or p in c.id for p in pats):
            continue
        out.append(c)
    return out



