"""model: MODEL-1..MODEL-14 invariants on the tiny config (torch agreement in tests/crosscheck)."""

import dataclasses

import numpy as np
import pytest

from deformer_ref import fusion, mano, model
from deformer_ref import params as P
from deformer_ref.model import DeformerConfig, decode_pose6d

CFG = DeformerConfig.tiny()
PARAMS = P.init_params(CFG, seed=1)
MODELS = {"right": mano.synthetic("right"), "left": mano.synthetic("left")}


def _feats(B=2, T=5, seed=0, cfg=CFG):
    return np.random.default_rng(seed).normal(size=(B, T, cfg.channels, cfg.roi_res, cfg.roi_res))


def test_eval_outputs_and_confidences():  # MODEL-12
    out = model.forward(_feats(), PARAMS, CFG, MODELS)
    assert out["verts3d"].shape == (2, 778, 3) and out["joints3d"].shape == (2, 21, 3)
    np.testing.assert_allclose(out["confidences"].sum(-1), 1, rtol=1e-13)
    assert np.all((out["joints2d"] >= 0) & (out["joints2d"] <= 1))


def test_batch_permutation_equivariance():
    f = _feats(B=3)
    a = model.forward(f, PARAMS, CFG, MODELS)
    b = model.forward(f[[2, 0, 1]], PARAMS, CFG, MODELS)
    for k in a:
        np.testing.assert_allclose(b[k], a[k][[2, 0, 1]], atol=1e-12)


def test_shape_shared_by_frames_and_train_structure():  # MODEL-13
    out = model.forward(_feats(), PARAMS, CFG, MODELS, mode="train", return_intermediates=True)
    np.testing.assert_array_equal(out["mano_shape"], np.broadcast_to(out["mano_shape"][:, :1], out["mano_shape"].shape))
    it = out["intermediates"]
    rot, aa = decode_pose6d(it["pose6d"] + it["d_fw"])
    np.testing.assert_array_equal(out["fw_mano_pose"], rot)
    np.testing.assert_array_equal(out["expanded_fw_mano_pose_aa"], aa)
    fused = fusion.fuse_center(it["pose6d"], it["d_fw"], it["d_bw"], it["confidence_logits"])
    np.testing.assert_array_equal(it["fused_pose6d"], fused)
    np.testing.assert_allclose(out["t_mano_pose"], decode_pose6d(fused)[0], atol=0)


def test_zero_motion_equal_confidence_fuses_to_mean():  # MODEL-11
    p = dict(PARAMS)
    for head in ("fw_dynamic_pose_reg", "bw_dynamic_pose_reg", "confidence_reg"):
        p[f"mano_branch.{head}.weight"] = np.zeros_like(p[f"mano_branch.{head}.weight"])
        p[f"mano_branch.{head}.bias"] = np.zeros_like(p[f"mano_branch.{head}.bias"])
    out = model.forward(_feats(), p, CFG, MODELS, return_intermediates=True)
    it = out["intermediates"]
    np.testing.assert_allclose(it["fused_pose6d"], it["pose6d"].mean(1), atol=1e-14)
    np.testing.assert_allclose(out["confidences"], 0.2, atol=1e-15)


def test_pose_feature_has_joints2d():  # MODEL-7, errata E-5
    out = model.forward(_feats(), PARAMS, CFG, MODELS, return_intermediates=True)
    it = out["intermediates"]
    np.testing.assert_array_equal(
        it["pose_input"][..., : CFG.channels], it[f"temporal_encoder.{CFG.temporal_layers - 1}"]
    )
    assert f"spatial_encoder.{CFG.spatial_layers - 1}" in it
    np.testing.assert_array_equal(it["pose_input"][..., CFG.channels :], out["joints2d"].reshape(2, 5, 42))


def test_roots_and_coordinate_change(oracle_holds):  # MODEL-12: stated once, by INV-42
    assert oracle_holds("MODEL-12") == ["INV-42"]


def test_dexycb_reads_pca_slots():  # MODEL-10, errata E-10
    out = model.forward(_feats(), PARAMS, CFG, MODELS)
    m = MODELS["right"]
    direct = mano.forward(m, out["mano_pose_aa"], out["mano_shape"], config=mano.PRESETS["deformer_dexycb"])
    np.testing.assert_allclose(out["verts3d"], direct.vertices * [1, -1, -1], atol=1e-15)
    as_aa = mano.forward(
        m,
        out["mano_pose_aa"],
        out["mano_shape"],
        config=dataclasses.replace(mano.PRESETS["deformer_dexycb"], pose_space="axis_angle"),
    )
    assert np.abs(as_aa.vertices * [1, -1, -1] - out["verts3d"]).max() > 1e-4  # PCA reading is not axis-angle


def test_ho3d_preset_and_fusion_all():  # errata E-3
    cfg = dataclasses.replace(CFG, mano_preset="deformer_ho3d", fusion="all")
    out = model.forward(_feats(), PARAMS, cfg, MODELS, return_intermediates=True)
    assert out["verts3d"].shape == (2, 5, 778, 3)
    it = out["intermediates"]
    np.testing.assert_allclose(
        it["fused_pose6d"][:, 2],
        fusion.fuse_center(it["pose6d"], it["d_fw"], it["d_bw"], it["confidence_logits"]),
        atol=1e-15,
    )
    np.testing.assert_allclose(out["joints3d"][:, :, 0], 0, atol=1e-15)  # wrist-centred HO3D layer, no roots


def test_mixed_sides():  # MODEL-10, errata E-13
    f = _feats()
    side = np.array([[1] * 5, [0] * 5])
    out = model.forward(f, PARAMS, CFG, MODELS, side=side)
    alone = model.forward(f[:1], PARAMS, CFG, MODELS, side=side[:1])
    np.testing.assert_allclose(out["verts3d"][:1], alone["verts3d"], atol=1e-14)
    with pytest.raises(ValueError, match="mixes right and left"):
        model.forward(f, PARAMS, CFG, MODELS, side=np.array([[1, 0, 0, 0, 0], [0] * 5]))
    with pytest.raises(ValueError, match="no 'left' model"):
        model.forward(f, PARAMS, CFG, MODELS["right"], side=side)


def test_bad_input():  # MODEL-14
    with pytest.raises(ValueError, match=r"features: expected shape \(B, T, 16, 4, 4\)"):
        model.forward(np.zeros((2, 5, 8, 4, 4)), PARAMS, CFG, MODELS)
    with pytest.raises(ValueError, match=r"side: expected shape \(2, 5\), got \(2, 4\)"):
        model.forward(_feats(), PARAMS, CFG, MODELS, side=np.zeros((2, 4)))
    with pytest.raises(ValueError, match=r"roots3d: expected shape \(2, 5, 3\)"):
        model.forward(_feats(), PARAMS, CFG, MODELS, roots3d=np.zeros((2, 4, 3)))
    with pytest.raises(ValueError, match="missing parameter 'in_proj_weight'"):
        p = dict(PARAMS)
        del p["hand_transformer.encoder.layers.1.self_attn.in_proj_weight"]
        model.forward(_feats(), p, CFG, MODELS)
    with pytest.raises(ValueError, match=r"hand_hm_layer.betas'\]: expected shape \(21, 1\)"):
        model.forward(_feats(), {**PARAMS, "hand_hm_layer.betas": np.ones(21)}, CFG, MODELS)


@pytest.mark.parametrize("mode", ["eval", "train"])
def test_batch_invariance(mode):  # MODEL-15: one sequence alone vs inside a batch
    B, T = 3, 4
    f = _feats(B=B, T=T, seed=3)
    side = np.array([[0] * T, [1] * T, [0] * T])
    roots = np.random.default_rng(4).normal(size=(B, T, 3))
    out = model.forward(f, PARAMS, CFG, MODELS, side=side, roots3d=roots, mode=mode, return_intermediates=True)
    mesh = {k for k in out if "verts3d" in k or "joints3d" in k}  # MANO outputs: whole-batch GEMMs (MANO-22)
    for i in range(B):
        one = model.forward(
            f[i : i + 1],
            PARAMS,
            CFG,
            MODELS,
            side=side[i : i + 1],
            roots3d=roots[i : i + 1],
            mode=mode,
            return_intermediates=True,
        )
        for k, v in one.items():
            if k == "intermediates":
                for name, a in v.items():
                    got = out[k][name]
                    if name.endswith("_pos"):
                        assert np.array_equal(got, a), name
                    elif name == "spatial_decoder":
                        assert np.array_equal(got[:, i], a[:, 0]), name
                    else:
                        assert np.array_equal(got[i], a[0]), name
            elif k in mesh:
                assert np.abs(out[k][i] - v[0]).max() <= 2e-15 * np.abs(v[0]).max(), k
            else:
                assert np.array_equal(out[k][i], v[0]), k
