"""Golden cases of the attention component (spec/attention.md)."""

from __future__ import annotations

import numpy as np

from .builders import mha_params, normal
from .registry import case


@case("attention/sdpa_no_mask", "attention.scaled_dot_product_attention")
def _(rng):
    return [normal(rng, 2, 3, 5, 8), normal(rng, 2, 3, 7, 8), normal(rng, 2, 3, 7, 4)], {}


@case("attention/sdpa_bool_mask", "attention.scaled_dot_product_attention")
def _(rng):
    m = rng.random((5, 7)) < 0.4
    m[:, 0] = False
    return [normal(rng, 2, 5, 8), normal(rng, 2, 7, 8), normal(rng, 2, 7, 4), m], {}


@case("attention/sdpa_float_mask", "attention.scaled_dot_product_attention")
def _(rng):
    return [normal(rng, 5, 8), normal(rng, 7, 8), normal(rng, 7, 4), normal(rng, 5, 7)], {}


@case("attention/mha_self", "attention.multi_head_attention")
def _(rng):
    x = normal(rng, 2, 6, 16)
    return [x, x, x, mha_params(rng, 16), 4], {}


@case("attention/mha_cross_key_padding", "attention.multi_head_attention")
def _(rng):
    kpm = rng.random((3, 9)) < 0.3
    kpm[:, 0] = False
    return [normal(rng, 3, 2, 16), normal(rng, 3, 9, 16), normal(rng, 3, 9, 16), mha_params(rng, 16), 2], {
        "key_padding_mask": kpm
    }


@case("attention/mha_bool_and_float_masks", "attention.multi_head_attention")
def _(rng):
    am = rng.random((4, 5)) < 0.3
    am[:, 1] = False
    x = normal(rng, 2, 4, 8)
    k = normal(rng, 2, 5, 8)
    return [x, k, k, mha_params(rng, 8), 2], {"attn_mask": am, "key_padding_mask": normal(rng, 2, 5)}


@case("attention/mha_per_head_mask", "attention.multi_head_attention")
def _(rng):
    x = normal(rng, 2, 4, 8)
    return [x, x, x, mha_params(rng, 8), 2], {"attn_mask": normal(rng, 2, 2, 4, 4)}


@case(
    "attention/mha_fully_masked_row_nan",
    "attention.multi_head_attention",
    note="ATTN-5: the first query row sees no key: NaN, as torch",
)
def _(rng):
    am = np.zeros((3, 3), bool)
    am[0] = True
    x = normal(rng, 3, 8)
    return [x, x, x, mha_params(rng, 8), 2], {"attn_mask": am}


@case(
    "attention/sdpa_1024_keys",
    "attention.scaled_dot_product_attention",
    note="SUM-2: softmax and the value contraction over 32 x 32 = 1024 keys, as in the spatial encoder",
)
def _(rng):
    return [normal(rng, 4, 16), normal(rng, 1024, 16), normal(rng, 1024, 8)], {}
