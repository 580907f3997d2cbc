"""metrics: MET-1..MET-6 against independent routes (scipy) and invariants."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.linalg import orthogonal_procrustes

from deformer_ref import metrics as M


def _align_w_scale(gt, pred):
    """HO3D / DexYCB evaluation align_w_scale, via scipy.linalg.orthogonal_procrustes."""
    t1, t2 = gt.mean(0), pred.mean(0)
    a, b = gt - t1, pred - t2
    s1, s2 = np.linalg.norm(a) + 1e-8, np.linalg.norm(b) + 1e-8
    R, s = orthogonal_procrustes(a / s1, b / s2)
    return (b / s2) @ R.T * s * s1 + t1


def _vibe_similarity(S1, S2):
    """VIBE compute_similarity_transform(S1=pred, S2=gt) written from its formula (3 x N layout)."""
    X1, X2 = S1.T, S2.T
    mu1, mu2 = X1.mean(1, keepdims=True), X2.mean(1, keepdims=True)
    X1c, X2c = X1 - mu1, X2 - mu2
    K = X1c @ X2c.T
    U, s, Vh = np.linalg.svd(K)
    Z = np.eye(3)
    Z[-1, -1] = np.sign(np.linalg.det(U @ Vh))
    R = Vh.T @ Z @ U.T
    scale = np.trace(R @ K) / np.sum(X1c**2)
    t = mu2 - scale * R @ mu1
    return (scale * R @ X1 + t).T


@given(st.integers(0, 10_000))
def test_align_matches_scipy_and_vibe(seed):  # MET-1
    rng = np.random.default_rng(seed)
    gt, pred = rng.normal(size=(21, 3)), rng.normal(size=(21, 3))
    np.testing.assert_allclose(M.procrustes_align(pred, gt), _align_w_scale(gt, pred), atol=1e-12)
    np.testing.assert_allclose(
        M.procrustes_align(pred, gt, allow_reflection=False), _vibe_similarity(pred, gt), atol=1e-12
    )


def test_batched_align(rng):
    gt, pred = rng.normal(size=(3, 2, 21, 3)), rng.normal(size=(3, 2, 21, 3))
    out = M.procrustes_align(pred, gt)
    for i in range(3):
        for j in range(2):
            np.testing.assert_allclose(out[i, j], _align_w_scale(gt[i, j], pred[i, j]), atol=1e-12)
    assert M.pa_mpjpe(pred, gt).shape == (3, 2)


def test_similarity_invariance(oracle_holds):  # MET-1: stated once, by INV-36
    assert oracle_holds("MET-1") == ["INV-36"]


def test_reflection_handling(rng):  # MET-1 special case: det R = -1
    gt = rng.normal(size=(21, 3))
    mirrored = gt * np.array([-1.0, 1, 1])
    assert M.pa_mpjpe(mirrored, gt) < 1e-7  # reflection allowed: a mirror image aligns perfectly
    assert M.mpjpe(M.procrustes_align(mirrored, gt, allow_reflection=False), gt) > 1e-2


def test_mpjpe_and_root(rng):  # MET-2
    gt = rng.normal(size=(4, 21, 3))
    off = rng.normal(size=(4, 1, 3))
    np.testing.assert_allclose(M.root_aligned_mpjpe(gt + off, gt), 0, atol=1e-14)
    np.testing.assert_allclose(M.mpjpe(gt + off, gt), np.linalg.norm(off[:, 0], axis=-1), rtol=1e-13)


def test_pck_auc(rng):  # MET-3
    gt = rng.normal(size=(10, 21, 3))
    auc, curve = M.pck_auc(gt, gt)
    assert auc == pytest.approx(1.0) and np.all(curve == 1)
    auc, curve = M.pck_auc(gt + 0.051, gt)
    assert auc == 0.0
    # d <= th counts at the threshold itself; trapezoid AUC by hand for one keypoint set
    d = np.linspace(0, 0.06, 10)
    pred = np.zeros((10, 1, 3))
    pred[:, 0, 0] = d
    th = np.linspace(0, 0.05, 11)
    auc, curve = M.pck_auc(pred, np.zeros((10, 1, 3)), thresholds=th)
    ref = np.array([np.mean(d <= t) for t in th])
    np.testing.assert_allclose(curve, ref)
    assert auc == pytest.approx(np.sum((ref[1:] + ref[:-1]) / 2 * np.diff(th)) / 0.05, rel=1e-13)
    vis = np.ones((10, 21), bool)
    vis[:, 3] = False
    assert M.pck_auc(gt, gt + 0.01, visible=vis)[1].shape == (100,)


def test_f_score(rng):  # MET-4
    a = rng.normal(size=(100, 3))
    assert M.f_score(a, a, 0.005) == (1.0, 1.0, 1.0)
    b = a + rng.normal(scale=0.01, size=a.shape)
    f1, p1, r1 = M.f_score(a, b, 0.015)
    f2, p2, r2 = M.f_score(b, a, 0.015)
    assert f1 == pytest.approx(f2) and p1 == r2 and r1 == p2
    far = M.f_score(a + 10, a, 0.015)
    assert far == (0.0, 0.0, 0.0)
    # strict inequality: a point exactly at the threshold does not count
    assert M.f_score(np.array([[0.5, 0, 0]]), np.array([[0.0, 0, 0]]), 0.5)[1] == 0.0
    # brute force distances
    d = np.linalg.norm(b[:, None] - a[None], axis=-1)
    assert p2 == np.mean(d.min(1) < 0.015) and r2 == np.mean(d.min(0) < 0.015)


def test_accel_error(rng):  # MET-5
    gt = rng.normal(size=(10, 21, 3))
    t = np.arange(10.0)[:, None, None]
    np.testing.assert_allclose(M.accel_error(gt + 0.3 * t + 1.0, gt), 0, atol=1e-13)
    q = M.accel_error(gt + 0.01 * t**2, gt)
    np.testing.assert_allclose(q, 0.02 * np.sqrt(3), rtol=1e-10)
    assert M.accel_error(gt + 0.02 * t**2, gt).mean() > q.mean()
    vis = np.ones(10, bool)
    vis[4] = False
    assert M.accel_error(gt + 0.01 * t**2, gt, visible=vis).shape == (5,)  # t = 2, 3, 4 dropped


def test_reorder_joints(rng):  # MET-6
    j = rng.normal(size=(2, 21, 3))
    back = M.reorder_joints(M.reorder_joints(j, "ho3d", "manopth21"), "manopth21", "ho3d")
    np.testing.assert_array_equal(back, j)
    np.testing.assert_array_equal(M.reorder_joints(j, "ho3d", "dexycb")[:, 1], j[:, 13])  # thumb base
    np.testing.assert_array_equal(M.reorder_joints(j, "manopth21", "dexycb"), j)


def test_bad_input():
    with pytest.raises(ValueError, match="same shape"):
        M.mpjpe(np.zeros((21, 3)), np.zeros((20, 3)))
    with pytest.raises(ValueError, match="axis N is empty"):
        M.mpjpe(np.zeros((0, 3)), np.zeros((0, 3)))
    with pytest.raises(ValueError, match=r"pred: expected shape \(T >= 3, J, 3\)"):
        M.accel_error(np.zeros((2, 21, 3)), np.zeros((2, 21, 3)))
    with pytest.raises(ValueError, match=r"expected shape \(\.\.\., N, 3\), got \(21, 2\)"):
        M.pa_mpjpe(np.zeros((21, 2)), np.zeros((21, 2)))
