"""Pose blend shapes from vec(R) instead of vec(R - I): posedirs . vec(I) is added even at rest
(folded into the template, so the joints regressed from it move too)."""

import dataclasses

import numpy as np

from deformer_ref import mano

from ._base import mutate


def forward(model, pose, betas=None, trans=None, config=mano.MANOConfig()):
    offset = model.posedirs @ np.tile(np.eye(3).ravel(), 15)
    return mano.forward(dataclasses.replace(model, v_template=model.v_template + offset), pose, betas, trans, config)


BACKEND = mutate(**{"mano.forward": forward})
