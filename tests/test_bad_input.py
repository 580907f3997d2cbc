"""The silent wrong answers of issue 10, one explicit case each (spec/inputs.md INPUT-1..INPUT-9,
spec/rotation.md ROT-11)."""

import dataclasses

import numpy as np
import pytest

from deformer_ref import attention, fusion, losses, mano, model, nn, params, rotation
from deformer_ref.discriminator import gru
from deformer_ref.golden.cases.builders import mha_params

RIGHT, LEFT = mano.synthetic("right", 0), mano.synthetic("left", 0)


# ---- INPUT-1: complex, None, strings, object, bool are refused, never converted ------------------


@pytest.mark.parametrize(
    "bad, match",
    [
        (np.array([1 + 2j, 3.0]), "x: complex input is not supported"),
        (None, "x: expected an array, got None"),
        ("1.5", "x: expected an array, got str"),
        (["1", "2"], "x: expected a numeric array, got an array of dtype <U1"),
        (np.array([1.0, None]), "x: expected a numeric array, got an array of dtype object"),
        (np.array([True, False]), "x: expected a real float array, got bool"),
        ([[1.0, 2.0], [3.0]], "x: expected a rectangular array"),
        (np.ma.masked_array([1.0, 2.0], mask=[True, False]), "x: masked arrays are not supported"),
    ],
)
def test_non_real_inputs_are_refused(bad, match):
    with pytest.raises((TypeError, ValueError), match=match):
        nn.relu(bad)


def test_complex_is_refused_everywhere_it_was_dropped():
    with pytest.raises(TypeError, match="aa: complex input"):
        rotation.axis_angle_to_matrix(np.zeros(3) + 1j)
    with pytest.raises(TypeError, match="MANOModel.v_template: complex input"):
        mano.MANOModel(**{**RIGHT.arrays(), "v_template": RIGHT.v_template + 0j})
    tiny = model.DeformerConfig.tiny()
    sd = {**params.init_params(tiny), "hand_hm_layer.betas": np.zeros((21, 1), complex)}
    with pytest.raises(TypeError, match="state_dict\\['hand_hm_layer.betas'\\]: complex input"):
        params.from_state_dict(sd, tiny)  # an unknown name is never converted (INPUT-13)


@pytest.mark.filterwarnings("ignore::PendingDeprecationWarning")
def test_matrix_subclass_is_a_plain_array():
    m = np.matrix([[1.0, 2.0], [3.0, 4.0]])
    out = nn.linear(m, np.eye(2))
    assert type(out) is np.ndarray and np.array_equal(out, np.asarray(m))


def test_integers_and_float32_are_cast_exactly():
    x = np.arange(-3, 4)
    assert nn.relu(x).dtype == np.float64 and np.array_equal(nn.relu(x), np.maximum(x, 0).astype(float))
    y = np.linspace(-1, 1, 5, dtype=np.float32)
    assert np.array_equal(nn.relu(y), np.maximum(y.astype(np.float64), 0.0))


# ---- INPUT-5: NaN propagates, only exact zeros give the defined 0 --------------------------------


def test_max_mse_of_nan_errors_is_nan():
    p = np.zeros((2, 4, 3))
    t = p.copy()
    t[0, 1, 2] = np.nan
    assert np.isnan(losses.max_mse(p, t))
    per = losses.max_mse(p, t, reduction="none")
    assert np.isnan(per[0]) and per[1] == 0.0  # exact zero errors: the defined limit 0
    w = losses.max_mse_weights(p, t)
    assert np.all(np.isnan(w[0])) and np.array_equal(w[1], np.full(4, 0.25))


def test_nan_propagates_through_procrustes_instead_of_linalg_error():
    from deformer_ref import metrics

    gt = np.random.default_rng(0).normal(size=(2, 5, 3))
    pred = gt + 0.01
    pred[0, 2, 0] = np.nan
    out = metrics.procrustes_align(pred, gt, allow_reflection=False)
    assert np.all(np.isnan(out[0])) and np.all(np.isfinite(out[1]))
    assert np.isnan(metrics.pa_mpjpe(pred, gt)[0])
    assert all(np.isnan(v) for v in metrics.f_score(pred[0], gt[0], 0.01))


# ---- INPUT-3: integer 0/1 masks are refused (torch refuses them); bool and float are not ---------


def test_integer_attention_masks_are_refused():
    rng = np.random.default_rng(1)
    q, k = rng.normal(size=(3, 4)), rng.normal(size=(5, 4))
    with pytest.raises(TypeError, match="mask: integer masks are not supported"):
        attention.scaled_dot_product_attention(q, k, k, mask=np.zeros((3, 5), int))
    x, p = rng.normal(size=(2, 5, 8)), mha_params(rng, 8)
    with pytest.raises(TypeError, match="key_padding_mask: integer masks"):
        attention.multi_head_attention(x, x, x, p, 2, key_padding_mask=np.zeros((2, 5), np.int64))
    with pytest.raises(TypeError, match="attn_mask: integer masks"):
        attention.multi_head_attention(x, x, x, p, 2, attn_mask=np.eye(5, dtype=np.uint8))
    m = rng.random((3, 5)) < 0.4
    m[:, 0] = False
    by_bool = attention.scaled_dot_product_attention(q, k, k, mask=m)[0]
    by_float = attention.scaled_dot_product_attention(q, k, k, mask=np.where(m, -np.inf, 0.0))[0]
    assert np.array_equal(by_bool, by_float)


def test_visible_masks_must_be_bool():
    from deformer_ref import metrics

    x = np.zeros((6, 2, 3))
    with pytest.raises(TypeError, match="visible: expected a bool array, got dtype int64"):
        metrics.accel_error(x, x, visible=np.ones(6, int))


# ---- ROT-11: norms scale before squaring ----------------------------------------------------------


def test_rotations_of_huge_and_tiny_inputs():
    assert np.array_equal(rotation.quaternion_to_matrix([1e200, 0, 0, 0]), np.eye(3))
    assert np.array_equal(rotation.quaternion_to_matrix([1e-200, 0, 0, 0]), np.eye(3))
    q = np.random.default_rng(2).normal(size=(20, 4))
    ref = rotation.quaternion_to_matrix(q)
    for s in (1e200, 1e-200, 1e300):
        np.testing.assert_allclose(rotation.quaternion_to_matrix(q * s), ref, rtol=0, atol=1e-15)
    R = rotation.axis_angle_to_matrix([1e160, 0, 0])
    t = 1e160  # the angle is t as libm reduces it; the matrix is the rotation about x by it
    expect = np.array([[1, 0, 0], [0, np.cos(t), -np.sin(t)], [0, np.sin(t), np.cos(t)]])
    np.testing.assert_allclose(R, expect, rtol=0, atol=1e-15)
    R = rotation.axis_angle_to_matrix([3e160, -4e160, 1e159])
    assert np.all(np.isfinite(R)) and np.abs(R @ R.T - np.eye(3)).max() < 1e-15
    assert abs(np.linalg.det(R) - 1) < 1e-15
    x = np.random.default_rng(3).normal(size=(10, 6))
    np.testing.assert_allclose(rotation.rot6d_to_matrix(x * 1e200), rotation.rot6d_to_matrix(x), atol=1e-15)
    q = rotation.axis_angle_to_quaternion([1e160, 0, 0])
    np.testing.assert_allclose(
        rotation.quaternion_to_matrix(q), rotation.axis_angle_to_matrix([1e160, 0, 0]), atol=1e-15
    )
    np.testing.assert_allclose(rotation.quaternion_to_axis_angle([1e-200, 1e-200, 0, 0]), [np.pi / 2, 0, 0], rtol=1e-15)


# ---- INPUT-8: configs validate every field --------------------------------------------------------


@pytest.mark.parametrize("neurons", [(0,), (-5,), (2.7,), "12", (True,), (), 12, None, (np.float64(8.0),)])
def test_mano_neurons_must_be_positive_ints(neurons):
    with pytest.raises(ValueError, match="DeformerConfig.mano_neurons"):
        model.DeformerConfig.tiny(mano_neurons=neurons)
    assert model.DeformerConfig.tiny(mano_neurons=[np.int64(8), 4]).mano_neurons == (8, 4)


@pytest.mark.parametrize(
    "field, value",
    [
        ("channels", 16.0),
        ("num_heads", True),
        ("num_joints", 21.0),
        ("fusion", "centre"),
        ("mano_preset", None),
        ("roi_res", 0),
    ],
)
def test_deformer_config_fields(field, value):
    with pytest.raises(ValueError, match=f"DeformerConfig.{field}"):
        model.DeformerConfig.tiny(**{field: value})


@pytest.mark.parametrize(
    "field, value",
    [
        ("center_idx", 1.5),
        ("center_idx", True),
        ("center_idx", 21),
        ("center_idx", -1),
        ("ncomps", 6.0),
        ("flat_hand_mean", 1),
        ("fix_left_shapedirs", "no"),
        ("tips", "MANOPTH"),
        ("units", None),
        ("coord_change", np.eye(2)),
        ("coord_change", np.full((3, 3), np.nan)),
        ("coord_change", np.eye(3) * 1j),
        ("rodrigues", 0),
        ("pose_space", "quat"),
    ],
)
def test_mano_config_fields(field, value):
    with pytest.raises((ValueError, TypeError), match=f"MANOConfig.{field}"):
        mano.MANOConfig(**{field: value})
    assert dataclasses.replace(mano.MANOConfig(), center_idx=np.int64(3)).center_idx == 3


# ---- INPUT-9: the MANO model's side must match its dict key ----------------------------------------


def test_model_side_must_match_the_key():
    cfg = model.DeformerConfig.tiny()
    p = params.init_params(cfg)
    feats = np.random.default_rng(4).normal(size=(1, 3, 16, 4, 4))
    with pytest.raises(ValueError, match="mano\\['right'\\]: the model's side is 'left'"):
        model.forward(feats, p, cfg, {"right": LEFT})
    with pytest.raises(ValueError, match="mano\\['left'\\]: the model's side is 'right'"):
        model.forward(feats, p, cfg, {"right": RIGHT, "left": RIGHT})
    with pytest.raises(TypeError, match="side: expected an integer array"):
        model.forward(feats, p, cfg, RIGHT, side=np.full((1, 3), "0"))
    with pytest.raises(ValueError, match="side: expected values in \\[0, 2\\)"):
        model.forward(feats, p, cfg, RIGHT, side=np.full((1, 3), 2))


# ---- INPUT-7: empty axes are named -----------------------------------------------------------------


def test_empty_axes_name_the_argument_and_axis():
    cfg = model.DeformerConfig.tiny()
    p = params.init_params(cfg)
    for shape in ((0, 3, 16, 4, 4), (1, 0, 16, 4, 4)):
        with pytest.raises(ValueError, match="features: axis [01] is empty"):
            model.forward(np.zeros(shape), p, cfg, RIGHT)
    with pytest.raises(ValueError, match="k: axis Lk is empty"):
        attention.scaled_dot_product_attention(np.zeros((2, 4)), np.zeros((0, 4)), np.zeros((0, 4)))
    with pytest.raises(ValueError, match="theta: axis T is empty"):
        fusion.warp_poses(np.zeros((0, 5)), np.zeros((0, 5)), np.zeros((0, 5)))
    with pytest.raises(ValueError, match="x: axis 1 is empty"):
        gru(np.zeros((2, 0, 3)), {"weight_hh_l0": np.zeros((6, 2))}, 1)
    with pytest.raises(ValueError, match="x: axis -1 is empty"):
        nn.softmax(np.zeros((3, 0)))
