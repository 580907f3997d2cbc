"""params: PARAM-1..PARAM-7."""

import numpy as np
import pytest

from deformer_ref import params as P
from deformer_ref.model import DeformerConfig
from tests.hostile import BadItems, BadShape, BadStr, Declared, QuietStr, Raises, Unprintable, zero_stride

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


# ---- INPUT-12 .. INPUT-16: hostile checkpoints and values -----------------------------------------

FULL = P.init_params(TINY, 6)
NAME = "hand_query_embed.weight"  # (1, 16) in the tiny config


@pytest.mark.parametrize(("a", "b"), [("module.", ""), ("honet.module.", "honet."), ("honet.", "module.")])
def test_two_keys_with_one_name_are_refused_naming_both(a, b):  # INPUT-12
    sd = {f"{b}{k}": v for k, v in FULL.items()}
    sd[a + NAME] = FULL[NAME] + 1.0  # which one is meant? the later one used to win silently
    with pytest.raises(ValueError) as e:
        P.from_state_dict(sd, TINY)
    msg = str(e.value)
    assert msg.startswith("state_dict: 1 names given twice") and f"'{a}{NAME}'" in msg and f"'{b}{NAME}'" in msg


def test_names_and_declared_shapes_are_checked_before_anything_is_converted():  # INPUT-13
    unknown, wrong = Declared((3,)), Declared((2, 16))
    with pytest.raises(ValueError) as e:
        P.from_state_dict({**FULL, "extra.weight": unknown, NAME: wrong}, TINY)
    assert "unexpected 1: extra.weight" in str(e.value) and f"{NAME}: expected (1, 16), got (2, 16)" in str(e.value)
    assert not unknown.converted and not wrong.converted
    # 2^32 float32 elements in 4 bytes: converting it to float64 would need 32 GiB
    huge = zero_stride(2**32)
    with pytest.raises(ValueError, match="unexpected 1: unknown.x"):
        P.from_state_dict({**FULL, "unknown.x": huge}, TINY)
    with pytest.raises(ValueError, match=r"hand_hm_layer.betas: expected \(21, 1\), got \(4294967296,\)"):
        P.from_state_dict({**FULL, "hand_hm_layer.betas": huge}, TINY)
    ok = Declared((1, 16))
    assert np.array_equal(P.from_state_dict({**FULL, NAME: ok}, TINY)[NAME], np.zeros((1, 16))) and ok.converted


@pytest.mark.filterwarnings("ignore:ComplexHalf support is experimental")
def test_low_precision_torch_tensors_widen_exactly():  # INPUT-14
    torch = pytest.importorskip("torch")
    bits = np.random.default_rng(0).integers(0, 2**16, size=(1, 16), dtype=np.uint32)
    bits[0, :3] = [0x7F80, 0x0001, 0x8000]  # inf, the smallest subnormal, -0
    bits[(bits & 0x7F80) == 0x7F80] &= 0xFF7F  # no NaN (params must be finite)
    bits[0, 0] = 0x3F80  # 1.0
    want = (bits << 16).view(np.float32).astype(np.float64)  # bfloat16 = the top half of a float32
    t = torch.from_numpy(want.astype(np.float32)).to(torch.bfloat16)  # exact: the low half is zero
    got = P.from_state_dict({**FULL, NAME: t}, TINY)[NAME]
    assert got.dtype == np.float64 and np.array_equal(got, want)
    half = torch.from_numpy(np.linspace(-2, 2, 16).reshape(1, 16)).to(torch.float16)
    got = P.from_state_dict({**FULL, NAME: half}, TINY)[NAME]
    assert np.array_equal(got, half.numpy().astype(np.float64))
    with pytest.raises(TypeError, match=rf"^state_dict\['{NAME}'\]: "):
        P.from_state_dict({**FULL, NAME: torch.zeros((1, 16), dtype=torch.complex32)}, TINY)
    with pytest.raises(TypeError, match=rf"^state_dict\['{NAME}'\]: .*bool"):
        P.from_state_dict({**FULL, NAME: torch.zeros((1, 16), dtype=torch.bool)}, TINY)


@pytest.mark.parametrize(
    ("sd", "match"),
    [
        ({**FULL, BadStr(): np.zeros(2)}, r"^state_dict: names must be strings, got a key of type BadStr"),
        ({**FULL, NAME: Raises(SystemExit(3), (1, 16))}, rf"^state_dict\['{NAME}'\]: .*SystemExit: 3"),
        ({**FULL, NAME: Raises(MemoryError(), (1, 16))}, rf"^state_dict\['{NAME}'\]: .*MemoryError"),
        ({**FULL, NAME: Raises(Unprintable(), (1, 16))}, rf"^state_dict\['{NAME}'\]: "),
        ({**FULL, NAME: BadShape()}, rf"^state_dict\['{NAME}'\]: reading its .shape raised SystemExit: shape"),
        ({**FULL, NAME: Declared(("a", 16))}, rf"^state_dict\['{NAME}'\]: .shape must be a tuple"),
        (BadItems(FULL), r"^state_dict: reading its items raised SystemExit: items"),
    ],
)
def test_hostile_keys_and_values_give_named_errors(sd, match):  # INPUT-15
    with pytest.raises((TypeError, ValueError), match=match):
        P.from_state_dict(sd, TINY)


def test_str_subclass_keys_are_their_text_and_keyboard_interrupt_propagates():  # INPUT-12, INPUT-15
    got = P.from_state_dict({QuietStr("module." + k): v for k, v in FULL.items()}, TINY)
    assert set(got) == set(FULL) and all(type(k) is str for k in got)
    with pytest.raises(KeyboardInterrupt):
        P.from_state_dict({**FULL, NAME: Raises(KeyboardInterrupt(), (1, 16))}, TINY)


def test_save_and_load_refuse_the_same_hostile_input(tmp_path):  # INPUT-15, INPUT-16
    f = tmp_path / "p.npz"
    for bad, match in (
        ({BadStr(): np.zeros(2)}, r"^params: names must be strings"),
        ({"x": Raises(SystemExit(3), (1, 16))}, r"^params\['x'\]: .*SystemExit: 3"),
        ({"x": BadShape()}, r"^params\['x'\]: reading its .shape raised SystemExit"),
        (BadItems({"x": np.zeros(2)}), r"^params: reading its items raised"),
        # 2^32 elements in 8 bytes: load_params would refuse the file, so it is never written
        (
            {"x": zero_stride(2**32, np.float64)},
            r"^params\['x'\]: 4294967296",
        ),
    ):
        with pytest.raises((TypeError, ValueError), match=match):
            P.save_params(bad, f)
        assert not f.exists()
    torch = pytest.importorskip("torch")
    P.save_params({"x": torch.ones(3, dtype=torch.bfloat16)}, f)
    assert np.array_equal(P.load_params(f)["x"], np.ones(3))


def test_load_refuses_a_member_given_twice(tmp_path):  # INPUT-16
    import io
    import warnings
    import zipfile

    def npy(a):
        b = io.BytesIO()
        np.save(b, a)
        return b.getvalue()

    for first, second in (("x.npy", "x.npy"), ("x", "x.npy")):
        f = tmp_path / "dup.npz"
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # zipfile warns about the duplicate name
            with zipfile.ZipFile(f, "w") as z:
                z.writestr(first, npy(np.zeros(2)))
                z.writestr(second, npy(np.ones(2)))
        with pytest.raises(ValueError, match=r"dup.npz: member 'x': appears twice"):
            P.load_params(f)
