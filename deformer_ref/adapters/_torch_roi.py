"""A torch ROIAlign with torchvision's kernel semantics (spec/roi.md ROI-1..10, ROI-11..13), for
ports whose torchvision has no compiled ops (PORT-17); re-exported by deformer_ref.adapters.torch.

Written from spec/roi.md: every step runs in the features' dtype, as torchvision's CPU kernel
runs in the tensor's type, including the adaptive grid count `ceil(roi_size / out)` (ROI-11).
"""

from __future__ import annotations

import math

import torch

__all__ = ["roi_align"]

_MAX_SAMPLES = 1 << 22  # ROI-7: samples per box beyond which a box is refused


def _as_rows(boxes, features):
    """boxes (K, 5) tensor, or a list of (L_i, 4) tensors (one per image, torchvision's form)."""
    if isinstance(boxes, (list, tuple)):
        rows = []
        for i, b in enumerate(boxes):
            if not isinstance(b, torch.Tensor) or b.ndim != 2 or b.shape[1] != 4:
                raise ValueError(f"boxes[{i}]: expected a (L, 4) tensor, got {getattr(b, 'shape', type(b).__name__)}")
            rows.append(
                torch.cat([torch.full((b.shape[0], 1), float(i), dtype=features.dtype), b.to(features.dtype)], 1)
            )
        return torch.cat(rows) if rows else features.new_zeros((0, 5))
    if not isinstance(boxes, torch.Tensor):
        raise TypeError(f"boxes: expected a tensor (K, 5) or a list of (L, 4) tensors, got {type(boxes).__name__}")
    if boxes.ndim != 2 or boxes.shape[1] != 5:
        raise ValueError(f"boxes: expected shape (K, 5) rows [batch index, x1, y1, x2, y2], got {tuple(boxes.shape)}")
    return boxes.to(features.dtype)


def _axis(start, bin_size, bins, grid, taken, size, dt, pure):
    """ROI-3/4 along one axis -> (in_range, low, high, w_low, w_high), each (bins, taken)."""
    p = torch.arange(bins, dtype=dt)[:, None]
    i = torch.arange(taken, dtype=dt)[None, :]
    g = torch.tensor(float(grid), dtype=dt)
    c = start + p * bin_size + ((i + 0.5) * (bin_size / g) if pure else (i + 0.5) * bin_size / g)
    ok = torch.ones_like(c, dtype=torch.bool) if pure else (c >= -1.0) & (c <= size)
    c = torch.clamp(c, min=0.0)
    low = torch.floor(c).to(torch.int64)
    end = low >= size - 1
    low = torch.where(end, torch.full_like(low, size - 1), low)
    high = torch.where(end, low, low + 1)
    frac = torch.where(end, torch.zeros_like(c), c - low.to(dt))
    return ok, low, high, 1.0 - frac, frac


def _one_box(fmap, box, oh, ow, scale, sampling_ratio, aligned, pure):
    dt, (Cn, H, W) = fmap.dtype, fmap.shape
    off = 0.5 if aligned else 0.0
    x1, y1, x2, y2 = (box[k] * torch.tensor(scale, dtype=dt) - off for k in range(4))  # ROI-2, in dt
    roi_w, roi_h = x2 - x1, y2 - y1
    if not aligned:
        one = torch.ones((), dtype=dt)
        roi_w, roi_h = torch.maximum(roi_w, one), torch.maximum(roi_h, one)
    bin_h, bin_w = roi_h / oh, roi_w / ow
    if sampling_ratio > 0:
        gh = gw = sampling_ratio
    else:  # ROI-11: the ceiling of the size quotient in the features' dtype
        gh, gw = int(torch.ceil(roi_h / oh)), int(torch.ceil(roi_w / ow))
    if gh <= 0 or gw <= 0:  # ROI-6
        return fmap.new_zeros((Cn, oh, ow))
    if gh * gw * oh * ow > _MAX_SAMPLES:
        raise ValueError(
            f"boxes: a {float(roi_h):.3g} x {float(roi_w):.3g} ROI needs a {gh} x {gw} sampling grid per bin, "
            f"more than {_MAX_SAMPLES:,} samples per box (pass a sampling_ratio > 0)"
        )
    th, tw = (min(gh, H), min(gw, W)) if pure and sampling_ratio <= 0 else (gh, gw)  # ROI-10
    vy, y0, y1_, hy, ly = _axis(y1, bin_h, oh, gh, th, H, dt, pure)
    vx, x0, x1_, hx, lx = _axis(x1, bin_w, ow, gw, tw, W, dt, pure)
    ok = vy[:, :, None, None] & vx[None, None, :, :]  # (oh, th, ow, tw)
    flat = fmap.reshape(Cn, H * W)
    acc = None
    for yi, wy in ((y0, hy), (y1_, ly)):
        for xi, wx in ((x0, hx), (x1_, lx)):
            # an out-of-range sample reads cell (0, 0) with weight 0 (ROI-8: NaN there propagates)
            pos = torch.where(ok, yi[:, :, None, None] * W + xi[None, None, :, :], 0)
            w = torch.where(ok, wy[:, :, None, None] * wx[None, None, :, :], torch.zeros((), dtype=dt))
            term = flat[:, pos] * w
            acc = term if acc is None else acc + term
    return acc.sum(dim=(2, 4)) / float(gh * gw)


def roi_align(features, boxes, output_size, spatial_scale=1.0, sampling_ratio=-1, aligned=False, *, compat=None):
    """PORT-17. torchvision.ops.roi_align in torch (ROI-1..11): features (N, C, H, W) tensor, boxes
    (K, 5) rows [batch index, x1, y1, x2, y2] (or a list of (L_i, 4) tensors, one per image) ->
    (K, C, oh, ow) in the features' dtype, every step computed in that dtype (the CPU kernel's
    arithmetic; ROI-11 for the grid count); bfloat16 / float16 features are computed in float32 and
    the result rounded back (torchvision's autocast runs roi_align in float32). compat="pure_torch"
    reproduces torchvision's pure-PyTorch `_roi_align` (ROI-10); None = the compiled kernels.
    """
    if compat not in (None, "pure_torch"):
        raise ValueError(f"compat: expected None or 'pure_torch', got {compat!r}")
    if not isinstance(features, torch.Tensor) or not features.is_floating_point():
        raise TypeError(f"features: expected a floating torch.Tensor, got {type(features).__name__}")
    if features.ndim != 4 or features.shape[2] < 1 or features.shape[3] < 1:
        raise ValueError(f"features: expected shape (N, C, H, W) with H, W >= 1, got {tuple(features.shape)}")
    if features.dtype in (torch.bfloat16, torch.float16):  # torchvision's autocast policy: float32 inside
        wide = [b.float() for b in boxes] if isinstance(boxes, (list, tuple)) else boxes
        wide = wide.float() if isinstance(wide, torch.Tensor) else wide
        out = roi_align(features.float(), wide, output_size, spatial_scale, sampling_ratio, aligned, compat=compat)
        return out.to(features.dtype)
    rows = _as_rows(boxes, features)
    if isinstance(output_size, int) and not isinstance(output_size, bool):
        output_size = (output_size, output_size)
    if (
        not isinstance(output_size, (tuple, list))
        or len(output_size) != 2
        or not all(isinstance(s, int) and not isinstance(s, bool) and s > 0 for s in output_size)
    ):
        raise ValueError(f"output_size: expected an int or a pair of positive ints, got {output_size!r}")
    if isinstance(sampling_ratio, bool) or not isinstance(sampling_ratio, int):
        raise TypeError(f"sampling_ratio: expected an int (<= 0 for the adaptive grid), got {sampling_ratio!r}")
    if not isinstance(aligned, bool):
        raise TypeError(f"aligned: expected a bool, got {aligned!r}")
    scale = float(spatial_scale)
    if not math.isfinite(scale):
        raise ValueError(f"spatial_scale: expected a finite number, got {spatial_scale!r}")
    if not bool(torch.isfinite(rows).all()):
        raise ValueError("boxes: expected finite values")
    idx = rows[:, 0]
    bad = (idx != torch.floor(idx)) | (idx < 0) | (idx >= features.shape[0])
    if bool(bad.any()):
        k = int(torch.nonzero(bad)[0, 0])
        raise ValueError(
            f"boxes[:, 0]: expected integer batch indices in [0, {features.shape[0] - 1}], got {float(idx[k])!r} "
            f"at row {k}"
        )
    oh, ow = int(output_size[0]), int(output_size[1])
    outs = [
        _one_box(features[int(r[0])], r[1:], oh, ow, scale, sampling_ratio, aligned, compat == "pure_torch")
        for r in rows
    ]
    return torch.stack(outs) if outs else features.new_zeros((0, features.shape[1], oh, ow))
