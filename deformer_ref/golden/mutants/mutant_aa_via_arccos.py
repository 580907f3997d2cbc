"""Matrix -> axis-angle by the naive arccos((trace - 1) / 2) formula (fails near 0 and pi)."""

import numpy as np

from ._base import mutate


def matrix_to_axis_angle(R, *, compat=None):
    R = np.asarray(R)
    t = np.arccos(np.clip((np.trace(R, axis1=-2, axis2=-1) - 1) / 2, -1, 1))
    v = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return v * (t / (2 * np.sin(t)))[..., None]


BACKEND = mutate(**{"rotation.matrix_to_axis_angle": matrix_to_axis_angle})
