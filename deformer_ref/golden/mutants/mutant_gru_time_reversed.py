"""Unidirectional GRU that runs from the last frame to the first (outputs returned in time order)."""

import numpy as np

from deformer_ref import discriminator

from ._base import mutate


def gru(x, params, num_layers, *, bidirectional=False, h0=None):
    out, hn = discriminator.gru(np.asarray(x)[:, ::-1], params, num_layers, bidirectional=bidirectional, h0=h0)
    return out[:, ::-1], hn


BACKEND = mutate(**{"discriminator.gru": gru})
