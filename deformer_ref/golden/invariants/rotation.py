"""Invariants of rotation (spec/rotation.md), INV-17..20 in spec/invariants.md.

Reference matrices come from float64 Rodrigues (_ref.rodrigues) with a Taylor branch below 1e-3.
"""

from __future__ import annotations

import numpy as np
from hypothesis import assume
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from ._core import invariant
from ._draw import a64, arrays, close, floats
from ._ref import rodrigues, sinc_terms, skew


def _axes_angles(data):  # (n, 3) unit axes and (n,) angles; one array draw shrinks fast
    n = data.draw(st.integers(1, 6), label="n")
    k = data.draw(arrays((n, 3), -1, 1), label="axes (normalised)")
    assume(np.all(np.linalg.norm(k, axis=-1) >= 0.1))
    t = np.array([data.draw(_angles, label=f"angle {i}") for i in range(n)])
    return k / np.linalg.norm(k, axis=-1, keepdims=True), t


_HARD_ANGLES = [0.0, 1e-12, 1e-8, 1e-6, 1e-4, 1e-3, np.pi / 2, np.pi - 1e-4, np.pi - 1e-6, np.pi]
_angles = st.one_of(floats(0.0, float(np.pi)), st.sampled_from(_HARD_ANGLES))
# the numerically hard corners of common ports: 0, smplx's NaN point (aa + 1e-8 = 0), half turns
_CORNERS = [np.zeros(3), np.full(3, -1e-8), np.array([np.pi, 0, 0]), np.array([0, 0, -np.pi])]


def _axis_angle(data, n_max=6):  # (n, 3): free vectors in [-4, 4]^3, unit axis x hard angle, or a corner
    n = data.draw(st.integers(1, n_max), label="n")
    kind = data.draw(hnp.arrays(np.int64, (n,), elements=st.integers(0, 2)), label="kind (free, axis*angle, corner)")
    aa = data.draw(arrays((n, 3), -4, 4), label="vectors")
    for i in range(n):
        if kind[i] == 1:
            r = np.linalg.norm(aa[i])
            aa[i] = aa[i] / r * data.draw(_angles, label=f"angle {i}") if r >= 0.1 else 0.0
        elif kind[i] == 2:
            aa[i] = _CORNERS[data.draw(st.integers(0, len(_CORNERS) - 1), label=f"corner {i}")]
    return aa


def _orthonormal(R, ctx, what):
    close(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), ctx.tol(1e-5), what=f"{what}: R R^T")
    close(np.linalg.det(R), np.ones(R.shape[:-2]), ctx.tol(1e-5), what=f"{what}: det R")


@invariant(
    "ROT-1",
    "INV-17",
    "axis_angle_to_matrix_rotation_about_the_axis",
    ["rotation.axis_angle_to_matrix"],
    data=st.data(),
)
def _(be, ctx, data):
    """ROT-1: R(aa) is finite and orthonormal with det +1, fixes the axis (R aa = aa), has
    (R - R^T)/2 = sin(t) [k]x and trace 1 + 2 cos t, including near 0, at smplx's NaN point and at pi
    (the corners are checked in every example, not left to the draw)."""
    aa = np.concatenate([_axis_angle(data), _CORNERS])
    R = a64(be.rotation.axis_angle_to_matrix(aa))
    assert np.all(np.isfinite(R)), f"non-finite matrix for aa = {aa[~np.isfinite(R).all((-1, -2))]}"
    _orthonormal(R, ctx, "axis_angle_to_matrix")
    close(np.einsum("...ij,...j->...i", R, aa), aa, ctx.tol(1e-5), what="R aa = aa")
    t = np.linalg.norm(aa, axis=-1)
    A, _ = sinc_terms(t)
    close((R - np.swapaxes(R, -1, -2)) / 2, skew(aa * A[:, None]), ctx.tol(2e-6), what="skew part sin(t) [k]x")
    close(np.trace(R, axis1=-2, axis2=-1), 1 + 2 * np.cos(t), ctx.tol(1e-5), what="trace")


@invariant("ROT-8", "INV-18", "matrix_axis_angle_round_trips", ["rotation.matrix_to_axis_angle"], data=st.data())
def _(be, ctx, data):
    """ROT-8: matrix_to_axis_angle inverts ROT-1 on rotations: R(aa(R)) = R for every angle in [0, pi]
    (0 and pi included), |aa| <= pi, and aa(R(aa)) = aa for angles below 3 rad (unique there)."""
    k, t = _axes_angles(data)
    aa = k * t[:, None]
    R = rodrigues(aa)
    got = a64(be.rotation.matrix_to_axis_angle(R))
    assert np.all(np.isfinite(got)), f"non-finite axis-angle for angles {t}"
    assert np.all(np.linalg.norm(got, axis=-1) <= np.pi + ctx.tol(1e-6)), "angle above pi"
    close(rodrigues(got), R, ctx.tol(1e-5), what="R(matrix_to_axis_angle(R))")
    u = t < 3.0
    close(got[u], aa[u], ctx.tol(1e-6), rtol=ctx.tol(1e-5), what="matrix_to_axis_angle(R(aa)) for angles < 3")


@invariant(
    "ROT-7",
    "INV-19",
    "rot6d_gram_schmidt_columns",
    ["rotation.rot6d_to_matrix", "rotation.matrix_to_rot6d"],
    x=hnp.arrays(np.float64, (4, 6), elements=floats(-2, 2)),
)
def _(be, ctx, x):
    """ROT-7/10: R = rot6d_to_matrix(a1, a2) is a rotation with first column a1/|a1| and second column in
    span(a1, a2) on a2's side; matrix_to_rot6d(R) = its first two columns and maps back to R."""
    a1, a2 = x[:, :3], x[:, 3:]
    assume(np.all(np.linalg.norm(a1, axis=-1) >= 0.1))
    perp = a2 - np.sum(a1 * a2, -1, keepdims=True) / np.sum(a1 * a1, -1, keepdims=True) * a1
    assume(np.all(np.linalg.norm(a1, axis=-1) >= 0.1) and np.all(np.linalg.norm(perp, axis=-1) >= 0.1))
    R = a64(be.rotation.rot6d_to_matrix(x))
    _orthonormal(R, ctx, "rot6d_to_matrix")
    close(R[..., :, 0], a1 / np.linalg.norm(a1, axis=-1, keepdims=True), ctx.tol(1e-6), what="first column")
    close(R[..., :, 1], perp / np.linalg.norm(perp, axis=-1, keepdims=True), ctx.tol(1e-5), what="second column")
    six = a64(be.rotation.matrix_to_rot6d(R))
    close(six, np.concatenate([R[..., :, 0], R[..., :, 1]], -1), ctx.tol(1e-7), what="matrix_to_rot6d(R)")
    close(be.rotation.rot6d_to_matrix(six), R, ctx.tol(1e-5), what="rot6d_to_matrix(matrix_to_rot6d(R))")


@invariant(
    "ROT-6",
    "INV-20",
    "quaternion_consistency",
    ["rotation.matrix_to_quaternion", "rotation.quaternion_to_matrix", "rotation.axis_angle_to_quaternion"],
    data=st.data(),
    scale=floats(0.1, 10),
)
def _(be, ctx, data, scale):
    """ROT-4..6: q(R) is a unit (w, x, y, z) = +-(cos t/2, sin t/2 k) with w >= 0; quaternion_to_matrix
    inverts it and ignores the norm; axis_angle_to_quaternion(aa) = +-q(R(aa))."""
    k, t = _axes_angles(data)
    aa = k * t[:, None]
    want = np.concatenate([np.cos(t / 2)[:, None], np.sin(t / 2)[:, None] * k], -1)
    q = a64(be.rotation.matrix_to_quaternion(rodrigues(aa)))
    sign = np.where(np.sum(q * want, -1) < 0, -1.0, 1.0)[:, None]
    close(q * sign, want, ctx.tol(2e-6), what="matrix_to_quaternion vs (cos t/2, sin t/2 k)")
    assert np.all(q[:, 0] >= -ctx.tol(1e-7)), f"w < 0: {q[:, 0]}"
    close(be.rotation.quaternion_to_matrix(scale * q), rodrigues(aa), ctx.tol(1e-5), what="quaternion_to_matrix(s q)")
    qa = a64(be.rotation.axis_angle_to_quaternion(aa))
    sign = np.where(np.sum(qa * want, -1) < 0, -1.0, 1.0)[:, None]
    close(qa * sign, want, ctx.tol(2e-6), what="axis_angle_to_quaternion")
