"""Golden cases of the nn component (spec/nn.md)."""

from __future__ import annotations

from .builders import normal
from .registry import case


@case("nn/linear_batched", "nn.linear")
def _(rng):
    return [normal(rng, 2, 3, 5), normal(rng, 4, 5), normal(rng, 4)], {}


@case("nn/linear_no_bias", "nn.linear")
def _(rng):
    return [normal(rng, 7, 6), normal(rng, 3, 6)], {}


@case("nn/layer_norm", "nn.layer_norm")
def _(rng):
    return [normal(rng, 2, 4, 16, scale=3.0) + 5.0, 1 + normal(rng, 16, scale=0.2), normal(rng, 16, scale=0.2)], {}


@case("nn/layer_norm_small_variance", "nn.layer_norm", note="NN-2: std ~1e-2, so eps = 1e-5 matters")
def _(rng):
    return [normal(rng, 3, 16, scale=0.01), 1 + normal(rng, 16, scale=0.2), normal(rng, 16, scale=0.2)], {}


@case("nn/relu", "nn.relu")
def _(rng):
    return [normal(rng, 3, 9)], {}


@case("nn/leaky_relu_default_slope", "nn.leaky_relu")
def _(rng):
    return [normal(rng, 3, 9)], {}


@case("nn/softmax_large_logits", "nn.softmax")
def _(rng):
    return [normal(rng, 4, 6, scale=300.0)], {"axis": -1}


@case("nn/softmax_axis0", "nn.softmax")
def _(rng):
    return [normal(rng, 5, 3)], {"axis": 0}


@case("nn/mlp_detr_3_layers", "nn.mlp")
def _(rng):
    p = {
        "layers.0.weight": normal(rng, 8, 8, scale=0.4),
        "layers.0.bias": normal(rng, 8, scale=0.1),
        "layers.1.weight": normal(rng, 8, 8, scale=0.4),
        "layers.1.bias": normal(rng, 8, scale=0.1),
        "layers.2.weight": normal(rng, 21, 8, scale=0.4),
        "layers.2.bias": normal(rng, 21, scale=0.1),
    }
    return [normal(rng, 2, 10, 8), p, 3], {}


@case(
    "nn/linear_1024_inputs",
    "nn.linear",
    note="SUM-2: a dot product of paper length (C + 42 = 298 .. 1024 inputs of the MANO head)",
)
def _(rng):
    return [normal(rng, 4, 1024), normal(rng, 8, 1024, scale=1024**-0.5), normal(rng, 8, scale=0.1)], {}
