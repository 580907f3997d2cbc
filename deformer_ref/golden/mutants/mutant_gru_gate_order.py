"""GRU gate rows read as [z | r | n] instead of torch's [r | z | n]."""

import numpy as np

from deformer_ref import discriminator as D

from ._base import mutate


def gru(x, params, num_layers, **kw):
    swapped = {}
    for k, v in params.items():
        v = np.asarray(v)
        h = v.shape[0] // 3
        swapped[k] = np.concatenate([v[h : 2 * h], v[:h], v[2 * h :]]) if k.startswith(("weight", "bias")) else v
    return D.gru(x, swapped, num_layers, **kw)


BACKEND = mutate(**{"discriminator.gru": gru})
