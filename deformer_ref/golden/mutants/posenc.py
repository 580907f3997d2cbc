"""The mutants of posenc (spec/posenc.md): each a one-bug backend, the float32 self-backend with the
function named in @mutant replaced (the docstring says the bug)."""

import numpy as np

from deformer_ref import posenc

from ._base import mutant


@mutant("posenc.sine_1d")
def sine_1d_not_interleaved(*a, **kw):
    """1-D sine embedding as [all sines | all cosines] instead of DETR's interleaved sin/cos pairs."""
    pe = posenc.sine_1d(*a, **kw)
    return np.concatenate([pe[..., 0::2], pe[..., 1::2]], -1)


@mutant("posenc.sine_1d")
def sine_temperature_ignored(length, num_pos_feats=256, temperature=10000.0, **kw):
    """1-D sine embedding that ignores the temperature argument (always 10000)."""
    return posenc.sine_1d(length, num_pos_feats, 10000.0, **kw)


@mutant("posenc.sine_2d")
def sine_x_before_y(*a, **kw):
    """2-D sine embedding with the x (column) block before the y (row) block."""
    pe = posenc.sine_2d(*a, **kw)
    f = pe.shape[-1] // 2
    return np.concatenate([pe[..., f:], pe[..., :f]], -1)
