"""float64 reference formulas that the invariants of several components compare against."""

from __future__ import annotations

import numpy as np

from ._draw import a64

__all__ = ["softmax", "skew", "sinc_terms", "rodrigues"]


def softmax(x):  # over the last axis (NN-4)
    e = np.exp(x - x.max(-1, keepdims=True))
    return e / e.sum(-1, keepdims=True)


def skew(v):  # (..., 3) -> (..., 3, 3) with skew(v) u = v x u
    z = np.zeros(v.shape[:-1])
    return np.stack(
        [
            np.stack([z, -v[..., 2], v[..., 1]], -1),
            np.stack([v[..., 2], z, -v[..., 0]], -1),
            np.stack([-v[..., 1], v[..., 0], z], -1),
        ],
        -2,
    )


def sinc_terms(t):  # A = sin t / t, B = (1 - cos t) / t^2, Taylor below 1e-3
    small = t < 1e-3
    ts = np.where(small, 1.0, t)
    A = np.where(small, 1 - t**2 / 6 + t**4 / 120, np.sin(ts) / ts)
    B = np.where(small, 0.5 - t**2 / 24 + t**4 / 720, (1 - np.cos(ts)) / ts**2)
    return A, B


def rodrigues(aa):  # (..., 3) -> (..., 3, 3): ROT-1
    aa = a64(aa)
    A, B = sinc_terms(np.linalg.norm(aa, axis=-1))
    K = skew(aa)
    return np.eye(3) + A[..., None, None] * K + B[..., None, None] * (K @ K)
