"""rotation: ROT-1..ROT-10, against scipy.spatial.transform.Rotation and invariants."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from deformer_ref import rotation as R


def _axes(rng, n):
    a = rng.normal(size=(n, 3))
    return a / np.linalg.norm(a, axis=-1, keepdims=True)


def _angles():
    return np.concatenate(
        [[0.0, 1e-12, 1e-9, 1e-6, 1e-4, 1e-3, 2e-3, 0.5, 2.0, np.pi - 1e-3], np.pi - np.array([1e-6, 1e-9])]
    )


def test_axis_angle_to_matrix_vs_scipy(rng):  # ROT-1
    aa = np.concatenate([_axes(rng, 12) * _angles()[:, None], rng.normal(size=(200, 3)) * 2])
    np.testing.assert_allclose(R.axis_angle_to_matrix(aa), Rotation.from_rotvec(aa).as_matrix(), rtol=0, atol=1e-15 * 4)


def test_matrix_to_axis_angle_vs_scipy_near_0_and_pi(rng):  # ROT-8
    aa = np.concatenate([_axes(rng, 11) * _angles()[1:, None], rng.normal(size=(200, 3))])
    aa = aa[np.linalg.norm(aa, axis=-1) < np.pi]
    mats = Rotation.from_rotvec(aa).as_matrix()
    scipy_aa = Rotation.from_matrix(mats).as_rotvec()
    for compat in (None, "kornia"):
        got = R.matrix_to_axis_angle(mats, compat=compat)
        np.testing.assert_allclose(got, scipy_aa, rtol=0, atol=1e-13)
        np.testing.assert_allclose(got, aa, rtol=0, atol=1e-13)
    # relative accuracy for tiny angles (scipy is not relatively accurate there; use the truth)
    tiny = _axes(rng, 5) * 1e-10
    np.testing.assert_allclose(R.matrix_to_axis_angle(R.axis_angle_to_matrix(tiny)), tiny, rtol=1e-12)


def test_exactly_zero_and_pi():  # ROT-8 special cases
    np.testing.assert_array_equal(R.matrix_to_axis_angle(np.eye(3)), np.zeros(3))
    for axis in np.eye(3):
        Rpi = 2 * np.outer(axis, axis) - np.eye(3)
        got = R.matrix_to_axis_angle(Rpi)
        np.testing.assert_allclose(got, np.pi * axis, atol=1e-15)  # largest component positive
    n = np.array([-1.0, 2.0, -2.0]) / 3.0  # largest |component| (y or z tie broken by argmax) is made positive
    got = R.matrix_to_axis_angle(2 * np.outer(n, n) - np.eye(3))
    np.testing.assert_allclose(np.abs(got), np.pi * np.abs(n), atol=1e-14)
    np.testing.assert_allclose(R.axis_angle_to_matrix(got), 2 * np.outer(n, n) - np.eye(3), atol=1e-14)


def test_orthonormal_det1_and_round_trip(oracle_holds):  # ROT-1, ROT-8: stated once, by INV-17 and INV-18
    assert oracle_holds("ROT-1", "ROT-8") == ["INV-17", "INV-18"]


def test_compat_modes_are_biased_by_1e8_and_differ(rng):  # ROT-2, ROT-3
    aa = rng.normal(size=(50, 3))
    exact = R.axis_angle_to_matrix(aa)
    mp, sx = R.axis_angle_to_matrix(aa, compat="manopth"), R.axis_angle_to_matrix(aa, compat="smplx")
    for m in (mp, sx):
        err = np.abs(m - exact).max()
        assert 1e-10 < err < 1e-7
    assert np.abs(mp - sx).max() > 1e-12
    # smplx: I + sin(t) K + (1 - cos t) K^2 with k = r / t (not unit), K^2 = k k^T - |k|^2 I
    t = np.linalg.norm(aa + 1e-8, axis=-1)
    k = aa / t[:, None]
    K = np.cross(k[:, None, :], -np.eye(3)[None])  # rows: k x (-e_i) -> skew matrix
    kk = np.einsum("ni,nj->nij", k, k) - np.sum(k * k, -1)[:, None, None] * np.eye(3)
    ref = np.eye(3) + np.sin(t)[:, None, None] * K + (1 - np.cos(t))[:, None, None] * kk
    np.testing.assert_allclose(sx, ref, atol=1e-14)
    assert np.abs(np.linalg.det(sx) - 1).max() > 1e-10  # not exactly a rotation
    # manopth's quaternion is normalised, so its angle is 2*atan2(sin(t/2)|r|/t, cos(t/2))
    half = np.arctan2(np.sin(t / 2) * np.linalg.norm(aa, axis=-1) / t, np.cos(t / 2))
    ref = Rotation.from_rotvec(aa / np.linalg.norm(aa, axis=-1, keepdims=True) * 2 * half[:, None]).as_matrix()
    np.testing.assert_allclose(mp, ref, atol=1e-14)
    # smplx's NaN point
    assert np.all(np.isnan(R.axis_angle_to_matrix(np.full(3, -1e-8), compat="smplx")))


def test_quaternions_vs_scipy(rng):  # ROT-4..6
    aa = np.concatenate([rng.normal(size=(100, 3)), _axes(rng, 12) * _angles()[:, None]])
    q = R.axis_angle_to_quaternion(aa)
    sq = Rotation.from_rotvec(aa).as_quat(scalar_first=True)
    sign = np.sign(np.sum(q * sq, -1, keepdims=True))  # q and -q are the same rotation
    np.testing.assert_allclose(q, sign * sq, atol=1e-15 * 4)
    mats = R.quaternion_to_matrix(q)
    np.testing.assert_allclose(mats, Rotation.from_quat(q, scalar_first=True).as_matrix(), atol=1e-15 * 4)
    back = R.matrix_to_quaternion(mats)
    np.testing.assert_allclose(np.abs(np.sum(back * q, -1)), 1, atol=1e-14)
    assert np.all(back[:, 0] >= 0)
    np.testing.assert_allclose(R.quaternion_to_matrix(3.0 * q), mats, atol=1e-15 * 4)  # normalised first


def test_rot6d_round_trip(oracle_holds):  # ROT-7, ROT-10: stated once, by INV-19
    assert oracle_holds("ROT-7") == ["INV-19"]


def test_rot6d_columns_layout_and_degenerate():  # ROT-7 special cases
    M = R.axis_angle_to_matrix(np.array([0.3, -0.2, 0.9]))
    np.testing.assert_allclose(R.rot6d_to_matrix(np.concatenate([M[:, 0], M[:, 1]])), M, atol=1e-15)
    z = R.rot6d_to_matrix(np.array([0, 0, 0, 1.0, 0, 0]))
    assert np.all(np.isfinite(z)) and np.all(z[:, 0] == 0) and np.all(z[:, 2] == 0)
    np.testing.assert_array_equal(z[:, 1], [1, 0, 0])
    par = R.rot6d_to_matrix(np.array([1.0, 0, 0, 2.0, 0, 0]))
    assert np.all(np.isfinite(par)) and np.all(par[:, 1] == 0) and np.linalg.det(par) == 0


def test_bad_input():
    with pytest.raises(ValueError, match=r"x: expected shape \(\.\.\., 6\), got \(2, 5\)"):
        R.rot6d_to_matrix(np.zeros((2, 5)))
    with pytest.raises(ValueError, match=r"R: expected shape \(\.\.\., 3, 3\)"):
        R.matrix_to_axis_angle(np.zeros((3, 4)))
    with pytest.raises(ValueError, match="compat"):
        R.axis_angle_to_matrix(np.zeros(3), compat="torch")
