"""fusion: FUSION-1..FUSION-6."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from deformer_ref import fusion


def _exact_motions(theta):
    z = np.zeros_like(theta[..., :1, :])
    d_fw = np.concatenate([np.diff(theta, axis=-2), z], axis=-2)  # theta[t+1] - theta[t]
    d_bw = np.concatenate([z, -np.diff(theta, axis=-2)], axis=-2)  # theta[t-1] - theta[t]
    return d_fw, d_bw


def _paper_eq2(theta, d_fw, d_bw, i, j):
    """The paper's literal Eq. 2: j < i uses sum_{k=j}^{i-1} d_bw[k]."""
    if j > i:
        return theta[i] + d_fw[i:j].sum(0)
    if j < i:
        return theta[i] + d_bw[j:i].sum(0)
    return theta[i]


def test_exact_motions_recover_every_target(oracle_holds):  # FUSION-2: stated once, by INV-27
    assert oracle_holds("FUSION-2") == ["INV-27"]


def test_warp_matches_loop_definition(rng):  # FUSION-1
    theta, d_fw, d_bw = rng.normal(size=(3, 6, 4))
    w = fusion.warp_poses(theta, d_fw, d_bw)
    for i in range(6):
        for j in range(6):
            ref = theta[i] + (d_fw[i:j].sum(0) if j > i else d_bw[j + 1 : i + 1].sum(0) if j < i else 0)
            np.testing.assert_allclose(w[i, j], ref, atol=1e-14)
    np.testing.assert_array_equal(w[np.arange(6), np.arange(6)], theta)  # theta_{i->i} = theta_i


def test_paper_eq2_is_off_by_one(rng):  # errata E-1
    theta = rng.normal(size=(7, 3))
    d_fw, d_bw = _exact_motions(theta)
    i, j = 5, 2
    paper = _paper_eq2(theta, d_fw, d_bw, i, j)
    np.testing.assert_allclose(paper, theta[i] + theta[j - 1] - theta[i - 1], atol=1e-14)
    assert np.abs(paper - theta[j]).max() > 1e-3
    np.testing.assert_allclose(fusion.warp_poses(theta, d_fw, d_bw)[i, j], theta[j], atol=1e-14)


def test_fusion_weights_and_fuse(oracle_holds):  # FUSION-3/4: stated once, by INV-28 and INV-29
    assert oracle_holds("FUSION-3", "FUSION-4") == ["INV-28", "INV-29"]


def test_huge_and_equal_confidences(rng):  # FUSION-3 special cases
    warped = rng.normal(size=(5, 5, 2))
    np.testing.assert_allclose(fusion.fuse(warped, np.zeros(5)), warped.mean(0), atol=1e-15)
    c = np.array([1e300, -1e300, 0, 1e300, 5])
    w = fusion.fusion_weights(c)
    np.testing.assert_allclose(w, [0.5, 0, 0, 0.5, 0])
    assert np.all(np.isfinite(fusion.fuse(warped, c)))


@given(st.integers(0, 10_000), st.integers(1, 8))
def test_fuse_center_is_center_slice(seed, T):  # FUSION-5
    rng = np.random.default_rng(seed)
    theta, d_fw, d_bw = rng.normal(size=(3, 2, T, 96))
    c = rng.normal(size=(2, T))
    np.testing.assert_array_equal(
        fusion.fuse_center(theta, d_fw, d_bw, c), fusion.fuse(fusion.warp_poses(theta, d_fw, d_bw), c)[:, T // 2]
    )


def test_official_center_formula(rng):  # FUSION-5: reversed cumsum forward, cumsum backward
    B, T, D = 2, 7, 96
    theta, d_fw, d_bw = rng.normal(size=(3, B, T, D))
    conf = rng.normal(size=(B, T))
    c = T // 2
    fw = theta[:, :c] + np.flip(np.cumsum(np.flip(d_fw[:, :c], 1), 1), 1)
    bw = theta[:, c + 1 :] + np.cumsum(d_bw[:, c + 1 :], 1)
    allp = np.concatenate([fw, theta[:, c : c + 1], bw], 1)
    e = np.exp(conf - conf.max(1, keepdims=True))
    ref = np.sum(allp * (e / e.sum(1, keepdims=True))[..., None], 1)
    np.testing.assert_allclose(fusion.fuse_center(theta, d_fw, d_bw, conf), ref, atol=1e-13)


def test_bad_input():  # FUSION-6
    with pytest.raises(ValueError, match=r"d_fw: expected the shape of theta \(7, 3\) .* got \(6, 3\)"):
        fusion.warp_poses(np.zeros((7, 3)), np.zeros((6, 3)), np.zeros((7, 3)))
    with pytest.raises(ValueError, match=r"confidences: expected shape \(2, 4\), got \(4,\)"):
        fusion.fuse(np.zeros((2, 4, 4, 3)), np.zeros(4))
    with pytest.raises(ValueError, match="warped"):
        fusion.fuse(np.zeros((4, 3, 3)), np.zeros(4))
