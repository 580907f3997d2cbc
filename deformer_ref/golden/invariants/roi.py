"""INV-46..49: the image front end, roi and backbone (spec/invariants.md).

The expectations are written here from spec/roi.md and spec/backbone.md: bilinear interpolation is
exact on affine maps, the mean of a bin's samples of an affine map is its value at the bin centre,
and the sampling grid and residual activation are computed directly in float64.
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import strategies as st

from ._core import invariant
from ._draw import a64, close, dyadic, seeds

_H = _W = 12  # feature maps (1, C, 12, 12): fast, and room for boxes of several pixels per bin
_coef = st.tuples(st.sampled_from([-1.0, 1.0]), st.integers(1, 16)).map(lambda t: t[0] * t[1] / 8)  # |c| >= 1/8


def _affine_map(data, c, h, w):
    """(1, C, h, w) with channel k = a_k + b_k x + c_k y (x the column, y the row), dyadic coefficients."""
    a = data.draw(dyadic((c,), k=256, denom=16), label="a (constant)")
    b = np.array([data.draw(_coef, label=f"b[{k}] (x slope)") for k in range(c)])
    cy = np.array([data.draw(_coef, label=f"c[{k}] (y slope)") for k in range(c)])
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    f = a[:, None, None] + b[:, None, None] * x + cy[:, None, None] * y
    return f[None], a, b, cy


def _box(data, aligned, scale, min_size=1 / 16):
    """One box [0, x1, y1, x2, y2] whose ROI (ROI-2, the max(., 1) rule included) lies in [0, W-1] x [0, H-1].

    Drawn in feature-map coordinates on the 1/16 grid, mapped back by (v + o) / scale (exact for
    scale a power of two). -> box (5,), (x_s, y_s, roi_w, roi_h) of ROI-2."""
    o = 0.5 if aligned else 0.0
    out = []
    for n, label in ((_W, "x"), (_H, "y")):
        size = data.draw(st.integers(round(min_size * 16), (n - 1) * 16), label=f"roi {label} size") / 16
        eff = size if aligned else max(size, 1.0)
        start = data.draw(st.integers(0, round((n - 1 - eff) * 16)), label=f"roi {label} start") / 16
        out.append((start, size, eff))
    (xs, xw, xe), (ys, yw, ye) = out
    box = np.array([0.0, (xs + o) / scale, (ys + o) / scale, (xs + xw + o) / scale, (ys + yw + o) / scale])
    return box, (xs, ys, xe, ye)


def _bilinear(f, y, x):
    """f (C, H, W) at a point inside [0, H-1] x [0, W-1]: the bilinear interpolation of ROI-4."""
    H, W = f.shape[1:]
    y0, x0 = min(int(math.floor(y)), H - 1), min(int(math.floor(x)), W - 1)
    y1, x1 = min(y0 + 1, H - 1), min(x0 + 1, W - 1)
    ly, lx = y - y0, x - x0
    return (
        (1 - ly) * (1 - lx) * f[:, y0, x0]
        + (1 - ly) * lx * f[:, y0, x1]
        + ly * (1 - lx) * f[:, y1, x0]
        + ly * lx * f[:, y1, x1]
    )


_roi_args = dict(
    data=st.data(),
    aligned=st.booleans(),
    scale=st.sampled_from([1.0, 0.5, 0.25]),
    out=st.tuples(st.integers(1, 4), st.integers(1, 4)),
)


# ----------------------------------------------------------------------------------------- roi
@invariant(
    "INV-46",
    "roi_align_affine_map_bin_centres",
    "roi",
    ["roi.roi_align"],
    sampling_ratio=st.sampled_from([-1, 0, 1, 2, 3]),
    **_roi_args,
)
def _(be, ctx, data, aligned, scale, out, sampling_ratio):
    """ROI-2/3/5: on an affine map each bin is the map at the bin centre, x_s + (q + 0.5) roi_w / ow
    (y likewise), with x_s = x1 scale - 0.5 only when aligned, whatever the sampling grid."""
    c = data.draw(st.integers(1, 2), label="C")
    f, a, b, cy = _affine_map(data, c, _H, _W)
    box, (xs, ys, rw, rh) = _box(data, aligned, scale)
    oh, ow = out
    got = a64(be.roi.roi_align(f, box[None], (oh, ow), scale, sampling_ratio, aligned))
    yc = ys + (np.arange(oh) + 0.5) * rh / oh
    xc = xs + (np.arange(ow) + 0.5) * rw / ow
    want = a[:, None, None] + b[:, None, None] * xc[None, None, :] + cy[:, None, None] * yc[None, :, None]
    close(got, want[None], ctx.tol(1e-4), what=f"bins vs the map at the bin centres (aligned={aligned})")


@invariant(
    "INV-47",
    "roi_align_mean_of_the_sampling_grid",
    "roi",
    ["roi.roi_align"],
    sampling_ratio=st.sampled_from([-1, -1, 0, 1, 3]),
    **_roi_args,
)
def _(be, ctx, data, aligned, scale, out, sampling_ratio):
    """ROI-3/4/5: on any map each bin is the mean of bilinear samples at y_s + p bin_h + (i + 0.5) bin_h / g_h
    (x likewise) over a g_h x g_w grid, g = sampling_ratio if > 0 else ceil(roi size / output size)."""
    f = data.draw(dyadic((1, 2, _H, _W), k=256, denom=64), label="features")
    box, (xs, ys, rw, rh) = _box(data, aligned, scale)
    oh, ow = out
    got = a64(be.roi.roi_align(f, box[None], (oh, ow), scale, sampling_ratio, aligned))
    bh, bw = rh / oh, rw / ow
    gh = sampling_ratio if sampling_ratio > 0 else math.ceil(bh)
    gw = sampling_ratio if sampling_ratio > 0 else math.ceil(bw)
    want = np.zeros((2, oh, ow))
    for p in range(oh):
        for q in range(ow):
            pts = [
                (ys + p * bh + (i + 0.5) * bh / gh, xs + q * bw + (j + 0.5) * bw / gw)
                for i in range(gh)
                for j in range(gw)
            ]
            want[:, p, q] = np.mean([_bilinear(f[0], y, x) for y, x in pts], axis=0)
    close(
        got, want[None], ctx.tol(1e-4), what=f"bins vs the mean of a {gh} x {gw} grid (sampling_ratio={sampling_ratio})"
    )


# ------------------------------------------------------------------------------------ backbone
@invariant(
    "INV-48",
    "resize_bilinear_half_pixel_on_affine_maps",
    "backbone",
    ["backbone.resize_bilinear"],
    data=st.data(),
    size_in=st.tuples(st.integers(1, 8), st.integers(1, 8)),
    size_out=st.tuples(st.integers(1, 12), st.integers(1, 12)),
)
def _(be, ctx, data, size_in, size_out):
    """BB-4: bilinear resize is exact on an affine map, so output pixel (i, j) is the map at
    src = clamp((dst + 0.5) in / out - 0.5, 0, in - 1) per axis (align_corners=False); equal sizes give x."""
    (h, w), (oh, ow) = size_in, size_out
    f, a, b, cy = _affine_map(data, 2, h, w)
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
    "INV-49",
    "bottleneck_zero_branch_is_leaky_residual",
    "backbone",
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
