"""Bidirectional GRU returning its outputs as [backward, forward] instead of torch's [forward, backward]."""

import numpy as np

from deformer_ref import discriminator

from ._base import mutate


def gru(x, params, num_layers, *, bidirectional=False, h0=None):
    out, hn = discriminator.gru(x, params, num_layers, bidirectional=bidirectional, h0=h0)
    if bidirectional:
        H = out.shape[-1] // 2
        out = np.concatenate([out[..., H:], out[..., :H]], -1)
    return out, hn


BACKEND = mutate(**{"discriminator.gru": gru})
