"""The mutants of rotation (spec/rotation.md): each a one-bug backend, the float32 self-backend with the
function named in @mutant replaced (the docstring says the bug)."""

import numpy as np

from deformer_ref import rotation

from ._base import mutant


@mutant("rotation.matrix_to_axis_angle")
def aa_via_arccos(R, *, compat=None):
    """Matrix -> axis-angle by the naive arccos((trace - 1) / 2) formula (fails near 0 and pi)."""
    R = np.asarray(R)
    t = np.arccos(np.clip((np.trace(R, axis1=-2, axis2=-1) - 1) / 2, -1, 1))
    v = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return v * (t / (2 * np.sin(t)))[..., None]


@mutant("rotation.matrix_to_quaternion")
def quaternion_xyzw(R):
    """matrix_to_quaternion returning (x, y, z, w) (scipy's order) instead of (w, x, y, z)."""
    return np.roll(rotation.matrix_to_quaternion(R), -1, axis=-1)


@mutant("rotation.axis_angle_to_matrix")
def rodrigues_eps_float32(aa, *, compat=None):
    """Exact Rodrigues replaced by smplx's +1e-8 trick, computed in float32 (a float32 port of batch_rodrigues)."""
    r = np.asarray(aa, dtype=np.float32)
    t = np.linalg.norm(r + np.float32(1e-8), axis=-1, keepdims=True)  # 0 at r = -1e-8 (1, 1, 1): NaN below
    with np.errstate(divide="ignore", invalid="ignore"):
        x, y, z = np.moveaxis(r / t, -1, 0)
        zero = np.zeros_like(x)
        k = np.stack([zero, -z, y, z, zero, -x, -y, x, zero], axis=-1).reshape(r.shape[:-1] + (3, 3))
        s, c = np.sin(t)[..., None], np.cos(t)[..., None]
        return np.eye(3, dtype=np.float32) + s * k + (1 - c) * (k @ k)


@mutant("rotation.rot6d_to_matrix")
def rot6d_rows(x):
    """6D -> matrix with b1, b2, b3 stacked as rows (pytorch3d's layout) instead of columns."""
    return np.swapaxes(rotation.rot6d_to_matrix(x), -1, -2)
