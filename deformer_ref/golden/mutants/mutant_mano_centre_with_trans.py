"""manopth centring applied even when a non-zero trans is given (centre, then add trans)."""

import dataclasses

import numpy as np

from deformer_ref import mano

from ._base import mutate


def forward(model, pose, betas=None, trans=None, config=mano.MANOConfig()):
    if trans is not None and np.any(np.asarray(trans) != 0) and config.center_idx is not None:
        config = dataclasses.replace(config, center_mode="always")
    return mano.forward(model, pose, betas, trans, config)


BACKEND = mutate(**{"mano.forward": forward})
