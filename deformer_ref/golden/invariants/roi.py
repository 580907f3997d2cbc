"""Invariants of roi (spec/roi.md), INV-46..47 in spec/invariants.md.

Bilinear interpolation is exact on affine maps, the mean of a bin's samples of an affine map is its
value at the bin centre, and the sampling grid is computed directly in float64.
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import strategies as st

from ._core import invariant
from ._draw import a64, affine_map, close, dyadic

_H = _W = 12  # feature maps (1, C, 12, 12): fast, and room for boxes of several pixels per bin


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


@invariant(
    "ROI-2",
    "INV-46",
    "roi_align_affine_map_bin_centres",
    ["roi.roi_align"],
    sampling_ratio=st.sampled_from([-1, 0, 1, 2, 3]),
    **_roi_args,
)
def _(be, ctx, data, aligned, scale, out, sampling_ratio):
    """ROI-2/3/5: on an affine map each bin is the map at the bin centre, x_s + (q + 0.5) roi_w / ow
    (y likewise), with x_s = x1 scale - 0.5 only when aligned, whatever the sampling grid."""
    c = data.draw(st.integers(1, 2), label="C")
    f, a, b, cy = affine_map(data, c, _H, _W)
    box, (xs, ys, rw, rh) = _box(data, aligned, scale)
    oh, ow = out
    got = a64(be.roi.roi_align(f, box[None], (oh, ow), scale, sampling_ratio, aligned))
    yc = ys + (np.arange(oh) + 0.5) * rh / oh
    xc = xs + (np.arange(ow) + 0.5) * rw / ow
    want = a[:, None, None] + b[:, None, None] * xc[None, None, :] + cy[:, None, None] * yc[None, :, None]
    close(got, want[None], ctx.tol(1e-4), what=f"bins vs the map at the bin centres (aligned={aligned})")


@invariant(
    "ROI-3",
    "INV-47",
    "roi_align_mean_of_the_sampling_grid",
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
