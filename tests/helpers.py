"""Shared test helpers: random params in the official layouts."""
import numpy as np


def mha_params(rng, e, scale=0.3):
    return {
        "in_proj_weight": rng.normal(scale=scale, size=(3 * e, e)),
        "in_proj_bias": rng.normal(scale=0.1, size=(3 * e,)),
        "out_proj.weight": rng.normal(scale=scale, size=(e, e)),
        "out_proj.bias": rng.normal(scale=0.1, size=(e,)),
    }


def layer_params(rng, e, ff, decoder=False):
    p = {}
    for a in (["self_attn", "multihead_attn"] if decoder else ["self_attn"]):
        p.update({f"{a}.{k}": v for k, v in mha_params(rng, e).items()})
    p["linear1.weight"] = rng.normal(scale=1 / np.sqrt(e), size=(ff, e))
    p["linear1.bias"] = rng.normal(scale=0.1, size=(ff,))
    p["linear2.weight"] = rng.normal(scale=1 / np.sqrt(ff), size=(e, ff))
    p["linear2.bias"] = rng.normal(scale=0.1, size=(e,))
    for n in (["norm1", "norm2", "norm3"] if decoder else ["norm1", "norm2"]):
        p[f"{n}.weight"] = 1 + rng.normal(scale=0.1, size=(e,))
        p[f"{n}.bias"] = rng.normal(scale=0.1, size=(e,))
    return p


def stack_params(rng, e, ff, n, decoder=False, norm=True):
    p = {}
    for i in range(n):
        p.update({f"layers.{i}.{k}": v for k, v in layer_params(rng, e, ff, decoder).items()})
    if norm:
        p["norm.weight"] = 1 + rng.normal(scale=0.1, size=(e,))
        p["norm.bias"] = rng.normal(scale=0.1, size=(e,))
    return p
