"""Exact Rodrigues replaced by smplx's +1e-8 trick, computed in float32 (a float32 port of batch_rodrigues)."""

import numpy as np

from ._base import mutate


def axis_angle_to_matrix(aa, *, compat=None):
    r = np.asarray(aa, dtype=np.float32)
    t = np.linalg.norm(r + np.float32(1e-8), axis=-1, keepdims=True)  # 0 at r = -1e-8 (1, 1, 1): NaN below
    with np.errstate(divide="ignore", invalid="ignore"):
        x, y, z = np.moveaxis(r / t, -1, 0)
        zero = np.zeros_like(x)
        k = np.stack([zero, -z, y, z, zero, -x, -y, x, zero], axis=-1).reshape(r.shape[:-1] + (3, 3))
        s, c = np.sin(t)[..., None], np.cos(t)[..., None]
        return np.eye(3, dtype=np.float32) + s * k + (1 - c) * (k @ k)


BACKEND = mutate(**{"rotation.axis_angle_to_matrix": axis_angle_to_matrix})
