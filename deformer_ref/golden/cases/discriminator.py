"""Golden cases of the discriminator component (spec/discriminator.md)."""

from __future__ import annotations

from .builders import discriminator_params, gru_params, normal
from .registry import case


@case("discriminator/gru_2_layers", "discriminator.gru")
def _(rng):
    return [normal(rng, 3, 7, 5), gru_params(rng, 5, 8, 2, False), 2], {}


@case("discriminator/gru_bidirectional_h0", "discriminator.gru")
def _(rng):
    return [normal(rng, 2, 6, 4), gru_params(rng, 4, 5, 2, True), 2], {
        "bidirectional": True,
        "h0": normal(rng, 4, 2, 5),
    }


@case("discriminator/attention_pool", "discriminator.attention_pool")
def _(rng):
    p = {k[len("attention.") :]: v for k, v in discriminator_params(rng).items() if k.startswith("attention.")}
    return [normal(rng, 3, 7, 16), p, 3], {}


def _pooled(pool):
    def build(rng):
        return [normal(rng, 3, 7, 46), discriminator_params(rng, pool=pool)], {"feature_pool": pool}

    return build


case("discriminator/motion_discriminator_attention", "discriminator.motion_discriminator")(_pooled("attention"))
case("discriminator/motion_discriminator_concat", "discriminator.motion_discriminator")(_pooled("concat"))
case("discriminator/motion_discriminator_last", "discriminator.motion_discriminator")(_pooled("last"))


@case("discriminator/motion_discriminator_bidirectional", "discriminator.motion_discriminator")
def _(rng):
    return [normal(rng, 2, 7, 46), discriminator_params(rng, bi=True)], {"bidirectional": True}
