"""2-D sine embedding with the x (column) block before the y (row) block."""

import numpy as np

from deformer_ref import posenc

from ._base import mutate


def sine_2d(*a, **kw):
    pe = posenc.sine_2d(*a, **kw)
    f = pe.shape[-1] // 2
    return np.concatenate([pe[..., f:], pe[..., :f]], -1)


BACKEND = mutate(**{"posenc.sine_2d": sine_2d})
