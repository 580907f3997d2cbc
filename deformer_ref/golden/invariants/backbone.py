"""Invariants of backbone (spec/backbone.md), INV-48..49 in spec/invariants.md.

Bilinear resizing is exact on affine maps; the residual activation is computed directly in float64.
"""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

from ._core import invariant
from ._draw import a64, affine_map, close, dyadic, seeds


@invariant(
    "BB-4",
    "INV-48",
    "resize_bilinear_half_pixel_on_affine_maps",
    ["backbone.resize_bilinear"],
    data=st.data(),
    size_in=st.tuples(st.integers(1, 8), st.integers(1, 8)),
    size_out=st.tuples(st.integers(1, 12), st.integers(1, 12)),
)
def _(be, ctx, data, size_in, size_out):
    """BB-4: bilinear resize is exact on an affine map, so output pixel (i, j) is the map at
    src = clamp((dst + 0.5) in / out - 0.5, 0, in - 1) per axis (align_corners=False); equal sizes give x."""
    (h, w), (oh, ow) = size_in, size_out
    f, a, b, cy = affine_map(data, 2, h, w)
    got = a64(be.backbone.resize_bilinear(f, (oh, ow)))
    sy = np.clip((np.arange(oh) + 0.5) * h / oh - 0.5, 0, h - 1)
    sx = np.clip((np.arange(ow) + 0.5) * w / ow - 0.5, 0, w - 1)
    want = a[:, None, None] + b[:, None, None] * sx[None, None, :] + cy[:, None, None] * sy[None, :, None]
    close(got, want[None], ctx.tol(2e-5), what=f"resize {size_in} -> {size_out} of an affine map")
    x = data.draw(dyadic((1, 2, h, w)), label="x (any map)")
    close(be.backbone.resize_bilinear(x, (h, w)), x, ctx.tol(1e-6), what="resize to the same size")


def _bn(rng, n):  # eval BatchNorm buffers and affine -> dict, (scale, shift) of BB-2
    p = {
        "running_mean": rng.normal(0, 0.5, n),
        "running_var": rng.uniform(0.5, 2.0, n),
        "weight": rng.uniform(0.5, 1.5, n),
        "bias": rng.normal(0, 0.5, n),
    }
    p = {k: v.astype(np.float32).astype(np.float64) for k, v in p.items()}  # a float32 backend sees the same
    s = p["weight"] / np.sqrt(p["running_var"] + 1e-5)
    return p, s, p["bias"] - p["running_mean"] * s


@invariant(
    "BB-5",
    "INV-49",
    "bottleneck_zero_branch_is_leaky_residual",
    ["backbone.bottleneck"],
    data=st.data(),
    seed=seeds,
    planes=st.integers(1, 2),
    stride=st.integers(1, 2),
    slope=st.sampled_from([None, 0.0, 0.1, 0.5]),
)
def _(be, ctx, data, seed, planes, stride, slope):
    """BB-5/12: with conv3 = 0 the branch is bn3's shift t3 whatever conv1, conv2, bn1, bn2 are, so
    out = LeakyReLU(t3 + r), r = x or the downsample (a strided 1x1 conv + BN); default slope 0.01."""
    rng = np.random.default_rng(seed)
    down = stride == 2 or data.draw(st.booleans(), label="downsample")
    cin = data.draw(st.integers(1, 5), label="Cin") if down else 4 * planes
    x = data.draw(dyadic((1, cin, 6, 6), k=512, denom=64), label="x")
    P, E = planes, 4 * planes
    p = {"conv1.weight": rng.normal(0, 0.5, (P, cin, 1, 1)), "conv2.weight": rng.normal(0, 0.3, (P, P, 3, 3))}
    p["conv3.weight"] = np.zeros((E, P, 1, 1))
    for name, n in (("bn1", P), ("bn2", P), ("bn3", E)):
        p.update({f"{name}.{k}": v for k, v in _bn(rng, n)[0].items()})
    bn3 = {k: p[f"bn3.{k}"] for k in ("running_mean", "running_var", "weight", "bias")}
    t3 = bn3["bias"] - bn3["running_mean"] * bn3["weight"] / np.sqrt(bn3["running_var"] + 1e-5)
    xs = x[:, :, ::stride, ::stride]
    if down:
        wd = rng.normal(0, 0.5, (E, cin)).astype(np.float32).astype(np.float64)
        bnd, sd, td = _bn(rng, E)
        p["downsample.0.weight"] = wd[:, :, None, None]
        p.update({f"downsample.1.{k}": v for k, v in bnd.items()})
        r = np.einsum("oc,nchw->nohw", wd, xs) * sd[None, :, None, None] + td[None, :, None, None]
    else:
        r = xs
    p = {k: v.astype(np.float32).astype(np.float64) for k, v in p.items()}
    v = r + t3[None, :, None, None]
    s = 0.01 if slope is None else slope
    want = np.where(v >= 0, v, s * v)
    kw = {} if slope is None else {"negative_slope": slope}
    got = a64(be.backbone.bottleneck(x, p, stride, **kw))
    close(got, want, ctx.tol(2e-5), rtol=ctx.tol(1e-5), what=f"bottleneck with conv3 = 0 (slope {s})")
