"""The left-hand shapedirs fix applied although the config says off."""

import dataclasses

from deformer_ref import mano

from ._base import mutate


def forward(model, pose, betas=None, trans=None, config=mano.MANOConfig()):
    return mano.forward(model, pose, betas, trans, dataclasses.replace(config, fix_left_shapedirs=True))


BACKEND = mutate(**{"mano.forward": forward})
