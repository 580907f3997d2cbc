"""manopth-tip layers using smplx's fingertip vertex ids (744, 320, 443, 554, 671)."""

import dataclasses

from deformer_ref import mano

from ._base import mutate


def forward(model, pose, betas=None, trans=None, config=mano.MANOConfig()):
    if config.tips == "manopth":
        config = dataclasses.replace(config, tips="smplx")
    return mano.forward(model, pose, betas, trans, config)


BACKEND = mutate(**{"mano.forward": forward})
