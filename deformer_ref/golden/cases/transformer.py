"""Golden cases of the transformer component (spec/transformer.md)."""

from __future__ import annotations

import numpy as np

from .builders import layer_params, normal, stack_params
from .registry import case


@case("transformer/encoder_layer_post_norm", "transformer.encoder_layer")
def _(rng):
    return [normal(rng, 2, 10, 16), layer_params(rng, 16, 24), 4], {"pos": normal(rng, 10, 16)}


@case("transformer/encoder_layer_pre_norm_padding", "transformer.encoder_layer")
def _(rng):
    kpm = np.zeros((2, 10), bool)
    kpm[1, 7:] = True
    return [normal(rng, 2, 10, 16), layer_params(rng, 16, 24), 4], {
        "pos": normal(rng, 2, 10, 16),
        "key_padding_mask": kpm,
        "normalize_before": True,
    }


@case("transformer/decoder_layer_post_norm", "transformer.decoder_layer")
def _(rng):
    return [normal(rng, 2, 1, 16), normal(rng, 2, 12, 16), layer_params(rng, 16, 24, decoder=True), 4], {
        "pos": normal(rng, 12, 16),
        "query_pos": normal(rng, 1, 16),
    }


@case("transformer/decoder_layer_pre_norm", "transformer.decoder_layer")
def _(rng):
    return [normal(rng, 2, 3, 16), normal(rng, 2, 12, 16), layer_params(rng, 16, 24, decoder=True), 2], {
        "pos": normal(rng, 12, 16),
        "query_pos": normal(rng, 3, 16),
        "normalize_before": True,
    }


@case("transformer/encoder_with_final_norm", "transformer.encoder")
def _(rng):
    return [normal(rng, 3, 8, 16), stack_params(rng, 16, 24, 2), 2, 4], {"pos": normal(rng, 8, 16)}


@case("transformer/decoder_return_intermediate", "transformer.decoder")
def _(rng):
    return [np.zeros((2, 1, 16)), normal(rng, 2, 9, 16), stack_params(rng, 16, 24, 3, decoder=True), 3, 4], {
        "pos": normal(rng, 9, 16),
        "query_pos": normal(rng, 1, 16),
        "return_intermediate": True,
    }


@case("transformer/decoder_last_only", "transformer.decoder")
def _(rng):
    return [normal(rng, 2, 2, 16), normal(rng, 2, 9, 16), stack_params(rng, 16, 24, 2, decoder=True), 2, 2], {
        "pos": normal(rng, 9, 16),
        "query_pos": normal(rng, 2, 16),
    }


@case(
    "transformer/encoder_key_padding",
    "transformer.encoder",
    note="TF-3: padded tokens (True) are never attended to, in every layer",
)
def _(rng):
    pad = np.zeros((3, 8), bool)
    pad[0, 6:], pad[1, 1:4] = True, True
    return [normal(rng, 3, 8, 16), stack_params(rng, 16, 24, 2, norm=False), 2, 4], {
        "pos": normal(rng, 8, 16),
        "key_padding_mask": pad,
    }
