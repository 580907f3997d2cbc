"""1-D sine embedding as [all sines | all cosines] instead of DETR's interleaved sin/cos pairs."""

import numpy as np

from deformer_ref import posenc

from ._base import mutate


def sine_1d(*a, **kw):
    pe = posenc.sine_1d(*a, **kw)
    return np.concatenate([pe[..., 0::2], pe[..., 1::2]], -1)


BACKEND = mutate(**{"posenc.sine_1d": sine_1d})
