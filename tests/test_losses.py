"""losses: LOSS-1..LOSS-10."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from deformer_ref import losses


def _e(p, t):
    return np.sum((p - t) ** 2, -1)


def test_max_mse_bounds_scaling_and_weights(oracle_holds):  # LOSS-1/2: stated once, by INV-30 and INV-31
    assert oracle_holds("LOSS-1", "LOSS-2") == ["INV-30", "INV-31"]


@given(st.integers(0, 10_000))
def test_max_mse_permutation_and_sse_bound(seed):  # LOSS-1: what INV-30 does not state
    rng = np.random.default_rng(seed)
    p, t = rng.normal(size=(3, 10, 3)), rng.normal(size=(3, 10, 3))
    perm = rng.permutation(10)
    m = losses.max_mse(p, t, reduction="none")
    np.testing.assert_allclose(losses.max_mse(p[:, perm], t[:, perm], reduction="none"), m, rtol=1e-13)
    assert np.all(m >= np.sum((p - t) ** 2, (-1, -2)) / 10 * (1 - 1e-12))
    np.testing.assert_allclose(m, (_e(p, t) ** 2).sum(-1) / _e(p, t).sum(-1), rtol=1e-12)


def test_max_mse_equality_and_zero_error(rng):  # LOSS-1 special cases
    t = rng.normal(size=(8, 3))
    d = rng.normal(size=3)
    p = t + d  # every e_i equal: maxMSE = mean = max
    np.testing.assert_allclose(losses.max_mse(p, t), np.sum(d * d), rtol=1e-13)
    assert losses.max_mse(t, t) == 0.0
    np.testing.assert_array_equal(losses.max_mse_weights(t, t), np.full(8, 1 / 8))
    # tiny and huge errors neither underflow nor overflow (naive e^2 would: 1e-600, 1e600)
    tiny = losses.max_mse(np.zeros_like(t) + 1e-150 * d, np.zeros_like(t))
    np.testing.assert_allclose(tiny, 1e-300 * np.sum(d * d), rtol=1e-12)
    big = losses.max_mse(t * 1e150 + d * 1e150, t * 1e150)
    np.testing.assert_allclose(big, 1e300 * np.sum(d * d), rtol=1e-12)


def test_mse_and_joint2d(rng):  # LOSS-3/4
    p, t = rng.normal(size=(4, 5)), rng.normal(size=(4, 5))
    assert losses.mse(p, t) == pytest.approx(np.mean((p - t) ** 2), rel=1e-14)
    gt = rng.uniform(-1, 1, size=(4, 21, 2))
    pred = rng.normal(size=(4, 21, 2))
    m = gt > 0
    np.testing.assert_allclose(
        losses.joint2d_loss(pred, gt, weight=100.0), 100 * np.mean((pred[m] - gt[m]) ** 2), rtol=1e-13
    )
    assert losses.joint2d_loss(pred, -np.abs(gt)) == 0.0
    with pytest.raises(ValueError, match="same shape"):
        losses.mse(p, t[:, :4])


def test_lsgan(rng):  # LOSS-5/6
    r, f = rng.normal(size=(6, 1)), rng.normal(size=(4, 1))
    assert losses.lsgan_generator_loss(f) == pytest.approx(np.sum((f - 1) ** 2) / 4, rel=1e-14)
    assert losses.lsgan_generator_loss(f, weight=10) == pytest.approx(10 * np.sum((f - 1) ** 2) / 4, rel=1e-14)
    a, b, c = losses.lsgan_discriminator_loss(r, f)
    assert a == pytest.approx(np.sum((r - 1) ** 2) / 6) and b == pytest.approx(np.sum(f**2) / 4) and c == a + b


def test_smooth_loss():  # LOSS-7
    t = np.arange(5.0)[:, None] * np.array([1.0, 2.0])  # constant velocity: acc = 0
    assert losses.smooth_loss(t, lambda_vel=0.0) == 0.0
    assert losses.smooth_loss(t, lambda_acc=0.0) == pytest.approx(5.0)
    q = (np.arange(5.0) ** 2)[:, None]
    assert losses.smooth_loss(q, lambda_vel=0.0) == pytest.approx(4.0)
    assert losses.smooth_loss(np.zeros((1, 3))) == 0.0


def _pred_gt(rng, B=2, T=3):
    def frame():
        return {
            "verts3d": rng.normal(size=(B * T, 20, 3)),
            "joints3d": rng.normal(size=(B * T, 21, 3)),
            "mano_pose": rng.normal(size=(B * T, 16, 3, 3)),
            "mano_shape": rng.normal(size=(B * T, 10)),
        }

    pred, gt = frame(), frame()
    for pre in ("fw_", "bw_"):
        pred.update({pre + k: rng.normal(size=v.shape) for k, v in frame().items() if k != "mano_shape"})
    pred.update(
        {
            "t_verts3d": rng.normal(size=(B, 20, 3)),
            "t_joints3d": rng.normal(size=(B, 21, 3)),
            "t_mano_pose": rng.normal(size=(B, 16, 3, 3)),
        }
    )
    return pred, gt


def test_mano_loss_terms(rng):  # LOSS-8
    pred, gt = _pred_gt(rng)
    out = losses.mano_loss(pred, gt)
    assert set(out) == {"mano_mesh3d_loss", "mano_joints3d_loss", "manopose_loss", "manoshape_loss", "mano_total_loss"}
    assert out["mano_mesh3d_loss"] == pytest.approx(1e4 * losses.max_mse(pred["verts3d"], gt["verts3d"]))
    assert out["manoshape_loss"] == pytest.approx(0.1 * losses.mse(pred["mano_shape"], gt["mano_shape"]))
    assert out["mano_total_loss"] == pytest.approx(sum(v for k, v in out.items() if k != "mano_total_loss"))
    m = losses.mano_loss(pred, gt, loss_base="mse")
    assert m["mano_joints3d_loss"] == pytest.approx(1e4 * losses.mse(pred["joints3d"], gt["joints3d"]))
    r = losses.mano_loss(pred, gt, lambdas={"regulshape": 1e2, "regulpose": 1.0})
    assert r["regul_manoshape_loss"] == pytest.approx(1e2 * np.mean(pred["mano_shape"] ** 2))
    assert r["regul_manopose_loss"] == pytest.approx(np.mean(pred["mano_pose"][:, 3:] ** 2))
    two = losses.mano_loss([pred, pred], gt)
    assert two["mano_total_loss"] == pytest.approx(out["mano_total_loss"])
    with pytest.raises(ValueError, match="unknown names"):
        losses.mano_loss(pred, gt, lambdas={"verts": 1})


def test_dynamic_mano_loss_terms(rng):  # LOSS-9
    B, T = 2, 3
    pred, gt = _pred_gt(rng, B, T)
    out = losses.dynamic_mano_loss(pred, gt, B, T)
    v = lambda k, s=None: pred[k].reshape((B, T) + pred[k].shape[1:])
    g = gt["verts3d"].reshape(B, T, 20, 3)
    ref = 1e4 * (losses.max_mse(v("fw_verts3d")[:, :-1], g[:, 1:]) + losses.max_mse(v("bw_verts3d")[:, 1:], g[:, :-1]))
    assert out["dynamic_mano_mesh3d_loss"] == pytest.approx(ref, rel=1e-13)
    assert out["dynamic_end2end_manopose_loss"] == pytest.approx(
        10 * losses.mse(pred["t_mano_pose"], gt["mano_pose"].reshape(B, T, 16, 3, 3)[:, T // 2])
    )
    assert "temporal_mano_mesh3d_loss" not in out
    tc = losses.dynamic_mano_loss(pred, gt, B, T, temporal_constrained=True)
    assert tc["temporal_manopose_loss"] == pytest.approx(
        10 * (losses.mse(pred["fw_mano_pose"], pred["mano_pose"]) + losses.mse(pred["bw_mano_pose"], pred["mano_pose"]))
    )
    assert len(tc) == 10
    assert tc["dynamic_mano_total_loss"] == pytest.approx(
        sum(x for k, x in tc.items() if k != "dynamic_mano_total_loss")
    )
    with pytest.raises(ValueError, match=r"gt\['verts3d'\]: expected shape \(4, 3, \.\.\.\)"):
        losses.dynamic_mano_loss(pred, gt, 4, 3)


def test_bad_input():  # LOSS-10
    with pytest.raises(ValueError, match=r"pred: expected shape \(\.\.\., N, 3\), got \(4, 2\)"):
        losses.max_mse(np.zeros((4, 2)), np.zeros((4, 2)))
    with pytest.raises(ValueError, match="axis N is empty"):
        losses.max_mse(np.zeros((0, 3)), np.zeros((0, 3)))
    with pytest.raises(ValueError, match="same shape"):
        losses.max_mse(np.zeros((4, 3)), np.zeros((5, 3)))
    with pytest.raises(ValueError, match="reduction"):
        losses.max_mse(np.zeros((4, 3)), np.zeros((4, 3)), reduction="sum")
