"""params: PARAM-1..PARAM-7."""

import numpy as np
import pytest

from deformer_ref import params as P
from deformer_ref.model import DeformerConfig

TINY = DeformerConfig.tiny()


def test_paper_scale_count():  # PARAM-1, errata E-9
    s = P.param_shapes(DeformerConfig())
    assert len(s) == 207 and sum(int(np.prod(v)) for v in s.values()) == 7_451_733
    # the same count from the architecture (spec/model.md MODEL-1..11), term by term
    C, FF, J = 256, 256, 21
    mha = 3 * C * C + 3 * C + C * C + C
    ffn = FF * C + FF + C * FF + C
    enc, dec = mha + ffn + 2 * 2 * C, 2 * mha + ffn + 3 * 2 * C
    stacks = 2 * (3 * enc + 3 * dec + 2 * C)  # spatial and temporal, each with decoder.norm
    heads = 2 * C + (C * C + C) * 2 + J * C + J + J  # two queries, hand_hm_embed, betas
    mano = (C + 2 * J) * 1024 + 1024 + 1024 * 512 + 512 + 3 * (96 * 512 + 96) + 512 + 1 + 10 * C + 10
    assert sum(int(np.prod(v)) for v in s.values()) == stacks + heads + mano
    assert s["hand_transformer.encoder.layers.0.linear1.weight"] == (256, 256)  # dim_feedforward 256
    assert s["mano_branch.mano_base_layer.0.weight"] == (1024, 298)
    assert s["mano_branch.shape_reg.weight"] == (10, 256)
    assert "hand_transformer.encoder.norm.weight" not in s and "hand_transformer.decoder.norm.weight" in s


def test_init_deterministic_and_scaled():  # PARAM-2
    a, b, c = P.init_params(TINY, 0), P.init_params(TINY, 0), P.init_params(TINY, 1)
    assert all(np.array_equal(a[k], b[k]) for k in a) and not np.array_equal(
        a["hand_query_embed.weight"], c["hand_query_embed.weight"]
    )
    assert list(a) == list(P.param_shapes(TINY))
    w = a["mano_branch.mano_base_layer.0.weight"]
    assert np.abs(w).max() <= np.sqrt(6 / sum(w.shape))


def test_round_trip_and_state_dict_prefixes(tmp_path):  # PARAM-3/4
    p = P.init_params(TINY, 4)
    P.save_params(p, tmp_path / "p.npz")
    q = P.load_params(tmp_path / "p.npz", TINY)
    assert all(np.array_equal(p[k], q[k]) for k in p)
    for prefix in ("", "module.", "honet.", "honet.module."):
        sd = {prefix + k: v for k, v in p.items()}
        sd[prefix + "base_net.layer1.0.conv1.weight"] = np.zeros(3)
        sd[prefix + "hand_hm_layer.uu"] = np.zeros((4, 4))
        sd[prefix + "mano_branch.mano_layer_right.th_betas"] = np.zeros((1, 10))
        got = P.from_state_dict({"state_dict": sd}, TINY, backbone=False)  # PARAM-7: backbone dropped
        assert set(got) == set(p) and all(np.array_equal(got[k], p[k]) for k in p)


def test_one_error_lists_everything():  # PARAM-5
    p = P.init_params(TINY)
    del p["hand_query_embed.weight"]
    p["mano_branch.pose_reg.weight"] = np.zeros((95, 16))
    p["extra.weight"] = np.zeros(2)
    p["hand_hm_layer.betas"] = np.full((21, 1), np.nan)
    with pytest.raises(ValueError) as e:
        P.from_state_dict(p, TINY)
    msg = str(e.value)
    for part in (
        "missing 1: hand_query_embed.weight",
        "unexpected 1: extra.weight",
        "mano_branch.pose_reg.weight: expected (96, 16), got (95, 16)",
        "non-finite 1: hand_hm_layer.betas",
    ):
        assert part in msg


def test_backbone_shapes_paper_count():  # PARAM-6: ResNet-50 (no fc) + the FPN's five convs
    bb = P.backbone_shapes()
    learn = sum(int(np.prod(v)) for k, v in bb.items() if not k.endswith(("running_mean", "running_var")))
    # torchvision's ResNet-50 has 25,557,032 parameters, 2,049,000 of them in fc; FPN convs (with
    # biases): toplayer 2048x256, latlayers 1024/512/256 x 256, smooth3 256x256x3x3
    fpn = (2048 + 1024 + 512 + 256) * 256 + 256 * 256 * 9 + 5 * 256
    assert learn == 25_557_032 - 2_049_000 + fpn
    assert sum(1 for k in bb if k.endswith(".conv1.weight")) == 16 and len(P.param_shapes(DeformerConfig())) == 207
    assert P.param_shapes(DeformerConfig(), backbone=True)["base_net.smooth3.weight"] == (256, 256, 3, 3)
    narrow = P.backbone_shapes(2, 16)
    assert narrow["layer4.0.2.conv3.weight"] == (64, 16, 1, 1) and narrow["toplayer.weight"] == (16, 64, 1, 1)


def test_init_backbone_keeps_head_and_positive_variances():  # PARAM-2/6
    head, full = P.init_params(TINY, 3), P.init_params(TINY, 3, backbone=True)
    assert all(np.array_equal(head[k], full[k]) for k in head)
    assert list(full) == list(P.param_shapes(TINY, backbone=True))
    var = [v for k, v in full.items() if k.endswith("running_var")]
    assert len(var) == 53 and all(np.all(v > 0) for v in var)


def test_from_state_dict_keeps_backbone():  # PARAM-7
    p = P.init_params(TINY, 5, backbone=True)
    sd = {"honet.module." + k: v for k, v in p.items()}
    sd["honet.module.base_net.layer0.1.num_batches_tracked"] = np.array(7)
    sd["honet.module.base_net.smooth1.weight"] = np.zeros((16, 16, 3, 3))
    got = P.from_state_dict(sd, TINY)
    assert set(got) == set(p) and all(np.array_equal(got[k], p[k]) for k in p)
    head_only = P.from_state_dict({k: v for k, v in sd.items() if ".base_net." not in k}, TINY)
    assert not any(k.startswith("base_net.") for k in head_only)
    with pytest.raises(ValueError, match="missing 275: base_net.toplayer.weight"):
        P.from_state_dict({k: v for k, v in sd.items() if ".base_net." not in k}, TINY, backbone=True)
    del sd["honet.module.base_net.layer2.0.1.conv2.weight"]
    with pytest.raises(ValueError, match="missing 1: base_net.layer2.0.1.conv2.weight"):
        P.from_state_dict(sd, TINY)
