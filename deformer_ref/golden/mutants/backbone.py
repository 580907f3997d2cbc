"""Bilinear resize with align_corners=True (src = dst (in - 1) / (out - 1)) instead of the FPN's
align_corners=False (src = (dst + 0.5) in / out - 0.5, clamped at 0)."""

import numpy as np

from ._base import mutate


def _taps(n_in, n_out):
    src = np.arange(n_out) * ((n_in - 1) / (n_out - 1) if n_out > 1 else 0.0)
    i0 = np.minimum(np.floor(src).astype(int), n_in - 1)
    i1 = np.minimum(i0 + 1, n_in - 1)
    return i0, i1, src - i0


def resize_bilinear(x, size):
    x = np.asarray(x)
    oh, ow = (size, size) if np.isscalar(size) else size
    h0, h1, a = _taps(x.shape[2], oh)
    w0, w1, b = _taps(x.shape[3], ow)
    rows = x[:, :, :, w0] * (1 - b) + x[:, :, :, w1] * b
    return rows[:, :, h0] * (1 - a)[:, None] + rows[:, :, h1] * a[:, None]


BACKEND = mutate(**{"backbone.resize_bilinear": resize_bilinear})
