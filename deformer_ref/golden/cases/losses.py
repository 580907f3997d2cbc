"""Golden cases of the losses component (spec/losses.md)."""

from __future__ import annotations

import numpy as np

from .builders import normal, rotmats
from .registry import case


@case("losses/max_mse_mean", "losses.max_mse")
def _(rng):
    return [normal(rng, 2, 3, 50, 3, scale=0.01), normal(rng, 2, 3, 50, 3, scale=0.01)], {}


@case(
    "losses/max_mse_none_with_zero_error",
    "losses.max_mse",
    note="LOSS-1: a sample with zero error gives 0",
    erratum="E-8",
)
def _(rng):
    t = normal(rng, 3, 21, 3)
    p = t + normal(rng, 3, 21, 3, scale=0.1)
    p[1] = t[1]
    return [p, t], {"reduction": "none"}


@case("losses/max_mse_weights", "losses.max_mse_weights")
def _(rng):
    return [normal(rng, 2, 21, 3), normal(rng, 2, 21, 3)], {}


@case("losses/mse", "losses.mse")
def _(rng):
    return [normal(rng, 4, 16, 3, 3), normal(rng, 4, 16, 3, 3)], {}


@case("losses/joint2d_loss", "losses.joint2d_loss", note="LOSS-4: exact zeros in gt are invalid (gt > 0)")
def _(rng):
    gt = rng.uniform(-0.3, 1, (4, 21, 2))
    gt[:, ::3] = 0.0
    return [rng.uniform(0, 1, (4, 21, 2)), gt], {"weight": 100.0}


@case("losses/lsgan_generator", "losses.lsgan_generator_loss")
def _(rng):
    return [normal(rng, 6, 1)], {"weight": 10.0}


@case("losses/lsgan_discriminator", "losses.lsgan_discriminator_loss")
def _(rng):
    return [normal(rng, 6, 1), normal(rng, 4, 1)], {}


@case(
    "losses/lsgan_generator_per_batch_not_mean",
    "losses.lsgan_generator_loss",
    note="LOSS-5: the sum is divided by the batch (first dim), not by the number of elements",
)
def _(rng):
    return [normal(rng, 5, 3)], {}


@case("losses/lsgan_discriminator_per_batch", "losses.lsgan_discriminator_loss")
def _(rng):
    return [normal(rng, 3, 2), normal(rng, 5, 2)], {}


@case("losses/smooth_loss", "losses.smooth_loss", erratum="E-6")
def _(rng):
    return [np.cumsum(normal(rng, 2, 7, 48, scale=0.1), axis=1)], {"lambda_vel": 1.0, "lambda_acc": 10.0}


def _loss_dicts(rng, B=2, T=3, V=30):
    def fr():
        return {
            "verts3d": normal(rng, B * T, V, 3, scale=0.05),
            "joints3d": normal(rng, B * T, 21, 3, scale=0.05),
            "mano_pose": rotmats(rng, B * T * 16).reshape(B * T, 16, 3, 3),
            "mano_shape": normal(rng, B * T, 10),
        }

    pred, gt = fr(), fr()
    for pre in ("fw_", "bw_"):
        pred.update({pre + k: v for k, v in fr().items() if k != "mano_shape"})
    pred.update(
        t_verts3d=normal(rng, B, V, 3, scale=0.05),
        t_joints3d=normal(rng, B, 21, 3, scale=0.05),
        t_mano_pose=rotmats(rng, B * 16).reshape(B, 16, 3, 3),
    )
    return pred, gt


@case("losses/mano_loss_maxmse", "losses.mano_loss")
def _(rng):
    pred, gt = _loss_dicts(rng)
    return [pred, gt], {"lambdas": {"regulshape": 100.0, "regulpose": 1.0}}


@case("losses/mano_loss_mse", "losses.mano_loss")
def _(rng):
    pred, gt = _loss_dicts(rng)
    return [pred, gt], {"loss_base": "mse"}


@case("losses/dynamic_mano_loss", "losses.dynamic_mano_loss")
def _(rng):
    pred, gt = _loss_dicts(rng)
    return [pred, gt, 2, 3], {"temporal_constrained": True}


@case(
    "losses/mano_loss_paper_lengths",
    "losses.mano_loss",
    note="SUM-2: paper-scale reductions (B*T = 8 frames of 778 vertices) for running-sum float32 backends",
)
def _(rng):
    pred, gt = _loss_dicts(rng, B=1, T=8, V=778)
    return [pred, gt], {"loss_base": "mse"}
