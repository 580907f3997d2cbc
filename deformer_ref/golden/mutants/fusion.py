"""Backward warping by the paper's literal Eq. 2: sum of d_bw over k = j .. i-1 (off by one)."""

import numpy as np

from ._base import mutate


def warp_poses(theta, d_fw, d_bw):
    theta, d_fw, d_bw = map(np.asarray, (theta, d_fw, d_bw))
    T = theta.shape[-2]
    out = np.empty(theta.shape[:-2] + (T, T, theta.shape[-1]), theta.dtype)
    for i in range(T):
        for j in range(T):
            if j > i:
                m = d_fw[..., i:j, :].sum(-2)
            elif j < i:
                m = d_bw[..., j:i, :].sum(-2)
            else:
                m = 0
            out[..., i, j, :] = theta[..., i, :] + m
    return out


BACKEND = mutate(**{"fusion.warp_poses": warp_poses})
