"""Golden cases of the model component (spec/model.md)."""
from __future__ import annotations

import numpy as np

from ..builders import normal, synthetic_model
from ..registry import case


def _tiny(rng, B=2, T=5, **over):
    from ...model import DeformerConfig
    from ...params import init_params
    cfg = DeformerConfig.tiny(**over)
    feats = normal(rng, B, T, cfg.channels, cfg.roi_res, cfg.roi_res)
    return cfg, feats, init_params(cfg, seed=int(rng.integers(1 << 31)))


@case("model/tiny_eval_intermediates", "model.forward", erratum="E-11")
def _(rng):
    cfg, f, p = _tiny(rng)
    return [f, p, cfg, {"right": synthetic_model("right"), "left": synthetic_model("left")}], {
        "roots3d": normal(rng, 2, 5, 3, scale=0.3), "return_intermediates": True}


@case("model/tiny_train_intermediates", "model.forward", erratum="E-11")
def _(rng):
    cfg, f, p = _tiny(rng)
    return [f, p, cfg, {"right": synthetic_model("right"), "left": synthetic_model("left")}], {
        "side": np.array([[0] * 5, [1] * 5]), "mode": "train", "return_intermediates": True}


@case("model/tiny_eval_T1_left", "model.forward", erratum="E-11")
def _(rng):
    cfg, f, p = _tiny(rng, B=2, T=1)
    return [f, p, cfg, {"left": synthetic_model("left")}], {"side": np.ones((2, 1), np.int64)}


@case("model/tiny_eval_ho3d_fusion_all", "model.forward", erratum="E-3")
def _(rng):
    cfg, f, p = _tiny(rng, B=1, T=4, mano_preset="deformer_ho3d", fusion="all")
    return [f, p, cfg, synthetic_model("right")], {"roots3d": normal(rng, 1, 4, 3, scale=0.3)}


@case("model/decode_pose6d", "model.decode_pose6d")
def _(rng):
    return [normal(rng, 2, 3, 96)], {}


@case("model/paper_scale_eval", "model.forward", large=True,
      note="paper scale (C=256, 32x32, 3+3 layers, T=7); generated on demand with --include-large", erratum="E-11")
def _(rng):
    from ...model import DeformerConfig
    from ...params import init_params
    cfg = DeformerConfig()
    return [normal(rng, 1, 7, 256, 32, 32), init_params(cfg, seed=0), cfg, synthetic_model("right")], {
        "roots3d": normal(rng, 1, 7, 3, scale=0.3), "return_intermediates": True}
