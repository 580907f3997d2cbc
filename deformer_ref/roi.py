"""ROIAlign (Mask R-CNN) with torchvision's semantics: the crop of each hand box out of P2.

Spec: spec/roi.md (ROI-1 .. ROI-10). The arithmetic follows torchvision's roi_align kernels
(CPU and CUDA share it): sample coordinates, the out-of-range rule, the clamps, the adaptive
sampling grid and the mean over the grid, evaluated in the same order.
"""

from __future__ import annotations

import math

import numpy as np

from . import _checks as C

__all__ = ["roi_align"]

# values gathered per channel chunk (bounds the temporaries for large boxes; results unchanged)
_CHUNK_VALUES = 1 << 20
_MAX_SAMPLES = 1 << 22  # ROI-7: samples per box beyond which a box is refused (memory of the taps)


def _sample_coords(start, bin_size, bins, grid, dtype, taken, pure):
    """ROI-3 along one axis: (bins, taken) sample coordinates start + p * bin + (i + 0.5) * bin / grid,
    evaluated left to right as the kernel does (ROI-10: pure-torch order (i + 0.5) * (bin / grid))."""
    p = np.arange(bins, dtype=dtype)[:, None]
    i = np.arange(taken, dtype=dtype)[None, :]
    if pure:
        return start + p * bin_size + (i + 0.5) * (bin_size / dtype.type(grid))
    return start + p * bin_size + (i + 0.5) * bin_size / dtype.type(grid)


def _axis_stencil(coord, size, pure):
    """ROI-4 along one axis: coord (...) -> (in_range, low, high, w_low, w_high).

    in_range = -1 <= coord <= size (always true for ROI-10's pure-torch route); the coordinate is
    clamped below at 0; at or past size - 1 it snaps to size - 1 (both taps there); weights
    1 - l and l with l = coord - low."""
    in_range = np.ones(coord.shape, bool) if pure else (coord >= -1.0) & (coord <= size)
    c = np.maximum(coord, 0.0)
    low = np.floor(c).astype(np.int64)
    end = low >= size - 1
    low = np.where(end, size - 1, low)
    high = np.where(end, size - 1, low + 1)
    frac = np.where(end, 0.0, c - low).astype(coord.dtype)  # c - low = 0 when snapped
    return in_range, low, high, (1.0 - frac).astype(coord.dtype), frac


def _one_box(fmap, box, oh, ow, spatial_scale, sampling_ratio, aligned, pure):
    """ROI-2..6 for one box: fmap (C, H, W), box (4,) x1 y1 x2 y2 -> (C, oh, ow)."""
    dt = fmap.dtype
    Cn, H, W = fmap.shape
    scale = dt.type(spatial_scale)
    offset = dt.type(0.5 if aligned else 0.0)
    x1, y1, x2, y2 = (b * scale - offset for b in box.astype(dt))  # ROI-2
    roi_w, roi_h = x2 - x1, y2 - y1
    if not aligned:
        roi_w, roi_h = max(roi_w, dt.type(1.0)), max(roi_h, dt.type(1.0))
    bin_h, bin_w = roi_h / dt.type(oh), roi_w / dt.type(ow)
    if sampling_ratio > 0:  # ROI-3
        gh = gw = int(sampling_ratio)
    else:
        gh, gw = int(math.ceil(roi_h / dt.type(oh))), int(math.ceil(roi_w / dt.type(ow)))
    out = np.zeros((Cn, oh, ow), dtype=dt)
    if gh <= 0 or gw <= 0:  # ROI-6: empty grid
        return out
    if gh * gw * oh * ow > _MAX_SAMPLES:  # ROI-7
        raise ValueError(
            f"boxes: a {float(roi_h):.3g} x {float(roi_w):.3g} ROI needs a {gh} x {gw} sampling grid per "
            f"bin, more than {_MAX_SAMPLES:,} samples per box (pass a sampling_ratio > 0)"
        )
    count = dt.type(gh * gw)
    # ROI-10: the pure-torch route takes at most H (W) of an adaptive grid's samples per bin axis
    th, tw = (min(gh, H), min(gw, W)) if pure and sampling_ratio <= 0 else (gh, gw)
    vy, y0, y1_, hy, ly = _axis_stencil(_sample_coords(y1, bin_h, oh, gh, dt, th, pure), H, pure)  # (oh, th)
    vx, x0, x1_, hx, lx = _axis_stencil(_sample_coords(x1, bin_w, ow, gw, dt, tw, pure), W, pure)  # (ow, tw)
    # ROI-4/5 on the (oh, gh, ow, gw) sample grid; an out-of-range sample has weights 0 and
    # reads cell (0, 0), as the kernel does (so it counts in the mean and contributes 0)
    ok = vy[:, :, None, None] & vx[None, None, :, :]
    Y = lambda a: a[:, :, None, None]  # noqa: E731
    X = lambda a: a[None, None, :, :]  # noqa: E731
    taps = [
        (np.where(ok, Y(yi) * W + X(xi), 0), np.where(ok, Y(wy) * X(wx), 0.0).astype(dt))
        for yi, wy in ((y0, hy), (y1_, ly))
        for xi, wx in ((x0, hx), (x1_, lx))
    ]
    flat = fmap.reshape(Cn, H * W)
    step = max(1, _CHUNK_VALUES // ok.size)
    for c0 in range(0, Cn, step):
        f = flat[c0 : c0 + step]
        acc = None
        for pos, w in taps:  # w1 v1 + w2 v2 + w3 v3 + w4 v4 per sample
            term = f[:, pos] * w
            acc = term if acc is None else acc + term
        out[c0 : c0 + step] = acc.sum(axis=(2, 4)) / count
    return out


def roi_align(features, boxes, output_size, spatial_scale=1.0, sampling_ratio=-1, aligned=False, *, compat=None):
    """ROI-1..8. torchvision.ops.roi_align: features (N, C, H, W), boxes (K, 5) rows
    [batch index, x1, y1, x2, y2] in input coordinates -> (K, C, oh, ow).

    Per box (ROI-2) start = x1 * spatial_scale - 0.5 * aligned, size = (x2 - x1) * scale (at least
    1 unless aligned); bin = size / out; grid = sampling_ratio if > 0 else ceil(size / out)
    per axis (ROI-3); sample (i + 0.5) * bin / grid into each bin; a sample with y < -1, y > H,
    x < -1 or x > W gives 0, else it is clamped to [0, H - 1] x [0, W - 1] and bilinearly
    interpolated (ROI-4); each bin is the mean of its grid (ROI-5; an empty grid gives 0, ROI-6).
    Each box is computed on its own: results do not depend on the other boxes (ROI-8).
    compat="pure_torch" reproduces torchvision's pure-PyTorch `_roi_align` instead (ROI-10: no
    out-of-range rule, adaptive grids truncated to H x W samples); None = the kernels.
    """
    C.choice(compat, "compat", {None, "pure_torch"})
    x = C.as_float(features, "features")
    if x.ndim != 4 or x.shape[2] < 1 or x.shape[3] < 1:
        raise ValueError(f"features: expected shape (N, C, H, W) with H, W >= 1, got {tuple(x.shape)}")
    b = C.as_float(boxes, "boxes")
    if b.ndim != 2 or b.shape[1] != 5:
        raise ValueError(f"boxes: expected shape (K, 5) rows [batch index, x1, y1, x2, y2], got {tuple(b.shape)}")
    if not np.all(np.isfinite(b)):
        raise ValueError("boxes: expected finite values")
    oh, ow = C.int_pair(output_size, "output_size", 1)
    if isinstance(sampling_ratio, bool) or not isinstance(sampling_ratio, (int, np.integer)):
        raise TypeError(f"sampling_ratio: expected an int (<= 0 for the adaptive grid), got {sampling_ratio!r}")
    if not isinstance(aligned, (bool, np.bool_)):
        raise TypeError(f"aligned: expected a bool, got {aligned!r}")
    try:
        spatial_scale = float(spatial_scale)
    except (TypeError, ValueError):
        raise TypeError(f"spatial_scale: expected a real number, got {spatial_scale!r}") from None
    if not math.isfinite(spatial_scale):
        raise ValueError(f"spatial_scale: expected a finite number, got {spatial_scale!r}")
    idx = b[:, 0]
    bad = (idx != np.floor(idx)) | (idx < 0) | (idx >= x.shape[0])
    if np.any(bad):
        k = int(np.flatnonzero(bad)[0])
        raise ValueError(
            f"boxes[:, 0]: expected integer batch indices in [0, {x.shape[0] - 1}], got {idx[k]!r} at row {k}"
        )
    out = np.empty((b.shape[0], x.shape[1], oh, ow), dtype=x.dtype)
    for k in range(b.shape[0]):
        out[k] = _one_box(
            x[int(idx[k])], b[k, 1:], oh, ow, spatial_scale, int(sampling_ratio), bool(aligned), compat == "pure_torch"
        )
    return out
