"""1-D sine embedding that ignores the temperature argument (always 10000)."""

from deformer_ref import posenc

from ._base import mutate


def sine_1d(length, num_pos_feats=256, temperature=10000.0, **kw):
    return posenc.sine_1d(length, num_pos_feats, 10000.0, **kw)


BACKEND = mutate(**{"posenc.sine_1d": sine_1d})
