"""Seeded builders of golden-case inputs, shared by the case files (golden/cases/) and the tests.

Parameters come out in the official layouts (torch state_dict names, torch shapes). Every
builder draws from the `rng` it is given, in a fixed order, so a case's inputs follow from its seed.
"""

from __future__ import annotations

import functools

import numpy as np

from ...mano import MANOModel, synthetic
from ...rotation import axis_angle_to_matrix

__all__ = [
    "normal",
    "mha_params",
    "layer_params",
    "stack_params",
    "gru_params",
    "discriminator_params",
    "unit_axes",
    "rotmats",
    "synthetic_model",
    "roi_boxes",
    "bottleneck_params",
    "backbone_params",
]


def normal(rng, *shape, scale=1.0):  # -> shape
    return rng.normal(scale=scale, size=shape)


def mha_params(rng, e, prefix=""):
    """torch.nn.MultiheadAttention(e, h) state_dict: in_proj (3e, e), (3e,); out_proj (e, e), (e,)."""
    return {
        f"{prefix}in_proj_weight": normal(rng, 3 * e, e, scale=0.3),
        f"{prefix}in_proj_bias": normal(rng, 3 * e, scale=0.1),
        f"{prefix}out_proj.weight": normal(rng, e, e, scale=0.3),
        f"{prefix}out_proj.bias": normal(rng, e, scale=0.1),
    }


def layer_params(rng, e, ff, decoder=False, prefix=""):
    """A DETR encoder (or decoder) layer: self_attn (+ multihead_attn), linear1/2, norm1..2 (3)."""
    p = mha_params(rng, e, prefix + "self_attn.")
    if decoder:
        p.update(mha_params(rng, e, prefix + "multihead_attn."))
    p.update(
        {
            prefix + "linear1.weight": normal(rng, ff, e, scale=e**-0.5),
            prefix + "linear1.bias": normal(rng, ff, scale=0.1),
            prefix + "linear2.weight": normal(rng, e, ff, scale=ff**-0.5),
            prefix + "linear2.bias": normal(rng, e, scale=0.1),
        }
    )
    for nm in ("norm1", "norm2", "norm3") if decoder else ("norm1", "norm2"):
        p[f"{prefix}{nm}.weight"] = 1 + normal(rng, e, scale=0.1)
        p[f"{prefix}{nm}.bias"] = normal(rng, e, scale=0.1)
    return p


def stack_params(rng, e, ff, n, decoder=False, norm=True):
    """`layers.{i}.*` for i < n, plus the final `norm.*` when `norm`."""
    p = {}
    for i in range(n):
        p.update(layer_params(rng, e, ff, decoder, f"layers.{i}."))
    if norm:
        p["norm.weight"], p["norm.bias"] = 1 + normal(rng, e, scale=0.1), normal(rng, e, scale=0.1)
    return p


def gru_params(rng, i, h, layers, bi):
    """torch.nn.GRU(i, h, layers, bidirectional=bi) state_dict (gate rows r | z | n)."""
    p = {}
    for k in range(layers):
        for sfx in [""] + (["_reverse"] if bi else []):
            ins = i if k == 0 else h * (2 if bi else 1)
            p[f"weight_ih_l{k}{sfx}"] = normal(rng, 3 * h, ins, scale=0.3)
            p[f"weight_hh_l{k}{sfx}"] = normal(rng, 3 * h, h, scale=0.3)
            p[f"bias_ih_l{k}{sfx}"] = normal(rng, 3 * h, scale=0.1)
            p[f"bias_hh_l{k}{sfx}"] = normal(rng, 3 * h, scale=0.1)
    return p


def discriminator_params(rng, H=16, L=2, bi=False, pool="attention"):
    """The motion discriminator's state_dict (gru.*, attention.attention.{0,3,6}.*, fc.*), input 46."""
    p = {f"gru.{k}": v for k, v in gru_params(rng, 46, H, L, bi).items()}
    F = H * (2 if bi else 1)
    for i in range(3):
        o = 1 if i == 2 else F
        p[f"attention.attention.{3 * i}.weight"] = normal(rng, o, F, scale=0.3)
        p[f"attention.attention.{3 * i}.bias"] = normal(rng, o, scale=0.1)
    p["fc.weight"] = normal(rng, 1, 2 * F if pool == "concat" else F, scale=0.3)
    p["fc.bias"] = normal(rng, 1, scale=0.1)
    return p


def unit_axes(rng, n):  # -> (n, 3) unit vectors
    a = rng.normal(size=(n, 3))
    return a / np.linalg.norm(a, axis=-1, keepdims=True)


def rotmats(rng, n):  # -> (n, 3, 3) rotations with angles in [0.1, 3]
    return axis_angle_to_matrix(unit_axes(rng, n) * rng.uniform(0.1, 3.0, size=(n, 1)))


@functools.lru_cache(maxsize=None)
def synthetic_model(side="right", seed=0) -> MANOModel:
    """mano.synthetic(side, seed), built once per process (the cases only read it)."""
    return synthetic(side, seed)


def roi_boxes(rng, n, batch, height, width, scale=1.0, spread=0.5):
    """(n, 5) ROIAlign rows [batch index, x1, y1, x2, y2] in input coordinates, on a 1/8 grid (exact
    in float32, so a float32 backend sees the same boxes): corners up to `spread` of the map
    outside it, sizes from -10% to 110% of the map (negative = x2 < x1)."""
    size = np.array([width, height]) / scale
    a = rng.uniform(-spread * size, (1 + spread) * size, size=(n, 2))
    b = a + rng.uniform(-0.1, 1.1, size=(n, 2)) * size
    return np.c_[rng.integers(0, batch, n), np.round(np.c_[a, b] * 8) / 8].astype(np.float64)


def bottleneck_params(rng, cin, planes, downsample):
    """One official Bottleneck's state_dict (conv1..3, bn1..3, optional downsample.0/.1), PARAM-6 init."""
    from ...params import backbone_shapes, init_backbone

    names = {
        k[len("layer1.0.0.") :]: v for k, v in backbone_shapes(planes, 1, (1,)).items() if k.startswith("layer1.0.0.")
    }
    names = {
        k: ((v[0], cin) + v[2:] if k in ("conv1.weight", "downsample.0.weight") else v)
        for k, v in names.items()
        if downsample or not k.startswith("downsample.")
    }
    return init_backbone(rng, names)


def backbone_params(rng, base=2, out_channels=16):
    """The official FPN state_dict (ResNet-50 layout, widths from `base`), PARAM-6 init."""
    from ...params import backbone_shapes, init_backbone

    return init_backbone(rng, backbone_shapes(base, out_channels))
