"""Golden cases of the backbone component (spec/backbone.md): conv, eval BN, max pool, bilinear
resize, the Bottleneck and a narrow FPN-ResNet50 (ResNet-50 layout, base width 2)."""

from __future__ import annotations

from .builders import backbone_params, bottleneck_params, normal
from .registry import case


@case("backbone/conv2d_3x3_pad1_bias", "backbone.conv2d")
def _(rng):
    return [normal(rng, 2, 4, 9, 8), normal(rng, 5, 4, 3, 3, scale=0.3), normal(rng, 5)], {"padding": 1}


@case("backbone/conv2d_stem_7x7_stride2", "backbone.conv2d", note="BB-6: conv1 7x7 / 2, pad 3, no bias")
def _(rng):
    return [normal(rng, 1, 3, 15, 12), normal(rng, 4, 3, 7, 7, scale=0.1)], {"stride": 2, "padding": 3}


@case("backbone/conv2d_1x1_stride2", "backbone.conv2d", note="BB-5: the downsample 1x1 / 2 conv")
def _(rng):
    return [normal(rng, 2, 6, 7, 9), normal(rng, 8, 6, 1, 1, scale=0.4)], {"stride": 2}


@case("backbone/conv2d_rectangular", "backbone.conv2d", note="BB-1: (kh, kw), stride and padding pairs")
def _(rng):
    return [normal(rng, 1, 3, 10, 7), normal(rng, 2, 3, 3, 2, scale=0.4), normal(rng, 2)], {
        "stride": [2, 1],
        "padding": [1, 0],
    }


@case("backbone/batch_norm_eval", "backbone.batch_norm", note="BB-2: running statistics, eps 1e-5")
def _(rng):
    return [
        normal(rng, 2, 5, 4, 3),
        normal(rng, 5, scale=0.5),
        0.5 + rng.uniform(size=5),
        1 + normal(rng, 5, scale=0.2),
        normal(rng, 5, scale=0.2),
    ], {}


@case("backbone/max_pool2d_stem", "backbone.max_pool2d", note="BB-3: 3 / 2, pad 1 (-inf), floor mode, odd size")
def _(rng):
    return [normal(rng, 2, 3, 9, 8)], {"kernel_size": 3, "stride": 2, "padding": 1}


@case("backbone/resize_bilinear_2x", "backbone.resize_bilinear", note="BB-4: the FPN's exact 2x upsampling")
def _(rng):
    return [normal(rng, 1, 3, 4, 5), [8, 10]], {}


@case(
    "backbone/resize_bilinear_odd_sizes",
    "backbone.resize_bilinear",
    note="BB-4: non-integer ratios up and down (an odd image gives c_k sizes that are not 2x)",
)
def _(rng):
    return [normal(rng, 2, 2, 5, 7), [9, 4]], {}


@case(
    "backbone/bottleneck_downsample_stride2",
    "backbone.bottleneck",
    note="BB-5: the first block of layer2..4: stride 2 on the 3x3 conv, 1x1 / 2 downsample + BN",
)
def _(rng):
    return [normal(rng, 2, 8, 7, 6), bottleneck_params(rng, 8, 4, True), 2], {}


@case(
    "backbone/bottleneck_identity",
    "backbone.bottleneck",
    note="BB-5: a later block: identity residual, LeakyReLU 0.01 after the add",
)
def _(rng):
    return [normal(rng, 1, 16, 5, 5), bottleneck_params(rng, 16, 4, False), 1], {}


@case(
    "backbone/fpn_narrow_resnet50",
    "backbone.fpn",
    note="BB-6..10: ResNet-50 layout [3, 4, 6, 3], widths 2..64, FPN width 16, odd image size",
)
def _(rng):
    return [normal(rng, 1, 3, 29, 26), backbone_params(rng, 2, 16)], {}
