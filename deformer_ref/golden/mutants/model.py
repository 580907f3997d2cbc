"""Model forward that takes the hand side of the first sequence for the whole batch."""

import numpy as np

from deformer_ref import model

from ._base import mutate


def forward(features, params, config, mano, *, side=None, **kw):
    if side is not None:
        side = np.broadcast_to(np.asarray(side)[:1], np.shape(side))
    return model.forward(features, params, config, mano, side=side, **kw)


BACKEND = mutate(**{"model.forward": forward})
