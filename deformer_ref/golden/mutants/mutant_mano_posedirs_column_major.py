"""Pose blend shapes fed vec(R - I) flattened column-major (numpy order="F") instead of row-major."""

import dataclasses

import numpy as np

from deformer_ref import mano

from ._base import mutate

_PERM = np.array([9 * k + 3 * b + a for k in range(15) for a in range(3) for b in range(3)])


def forward(model, pose, betas=None, trans=None, config=mano.MANOConfig()):
    return mano.forward(dataclasses.replace(model, posedirs=model.posedirs[:, :, _PERM]), pose, betas, trans, config)


BACKEND = mutate(**{"mano.forward": forward})
