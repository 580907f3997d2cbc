"""Eval path adding roots3d after the coordinate change diag(1, -1, -1) instead of before it."""

import numpy as np

from deformer_ref import model

from ._base import mutate


def forward(features, params, config, mano, *, roots3d=None, **kw):
    if roots3d is not None:
        roots3d = np.asarray(roots3d) * np.array([1.0, -1.0, -1.0])
    return model.forward(features, params, config, mano, roots3d=roots3d, **kw)


BACKEND = mutate(**{"model.forward": forward})
