"""Calling an official-contract DeformerNet from ROI features or from pixels (spec/porting.md PORT-8).

The official `net_forward(imgs, bbox_hand, mano_side=..., roots3d=...)` needs a `(B, T, 4)` box
tensor, always runs `self.base_net(imgs)` and the module-level `ops.roi_align` of the module that
defines the net, and takes `mano_side` as a FLOAT `(B, T)` tensor. `ROIForward` feeds it ROI
features: inside its forward only, `base_net` is replaced by a module returning the (flattened)
ROI features as P2 and the defining module's `ops` by a proxy whose `roi_align` returns its input;
both are restored on exit, whatever happens. A rewrite that starts at ROI features says so by
having no `base_net` attribute: its `net_forward` is then called as is. `ImagesForward` runs the
whole net from images and boxes. Both are `torch.nn.Module`s, so they can be traced or exported.
"""

from __future__ import annotations

import contextlib
import sys

import numpy as np
import torch

from ._torch_tensors import to_torch


class _P2(torch.nn.Module):
    """The backbone's stand-in: `base_net(x)[0]` is x itself (the ROI features, (B*T, C, H, W))."""

    def forward(self, x):
        return (x,)


class _OpsProxy:
    """torchvision.ops with `roi_align` returning its input (the features are the ROIs already)."""

    def __init__(self, ops):
        self._ops = ops

    def __getattr__(self, name):
        return getattr(self._ops, name)

    @staticmethod
    def roi_align(input, boxes, output_size, spatial_scale=1.0, sampling_ratio=-1, aligned=False):  # noqa: A002
        return input


@contextlib.contextmanager
def _bypassed(net):
    """base_net and the defining module's `ops.roi_align` bypassed for the block, then restored."""
    mod = sys.modules.get(type(net).__module__)
    ops = getattr(mod, "ops", None) if mod is not None else None
    base = net._modules.get("base_net")
    net._modules["base_net"] = _P2()
    if ops is not None:
        mod.ops = _OpsProxy(ops)
    try:
        yield
    finally:
        if base is None:
            del net._modules["base_net"]
        else:
            net._modules["base_net"] = base
        if ops is not None:
            mod.ops = ops


def _boxes(rois):
    B, T = rois.shape[:2]
    return torch.zeros((B, T, 4), dtype=rois.dtype)  # required by the official net_forward; unused here


class ROIForward(torch.nn.Module):
    """forward(rois (B, T, C, H, W), side (B, T) float, roots3d (B, T, 3) or None) -> what the
    official net_forward returns: (joints2d (B*T, 21, 2), [pred dict], gt)."""

    def __init__(self, net):
        super().__init__()
        if not callable(getattr(net, "net_forward", None)):
            raise TypeError(f"net: expected a DeformerNet with a net_forward method, got {type(net).__name__}")
        self.net = net

    def forward(self, rois, side, roots3d=None):
        if not hasattr(self.net, "base_net"):  # a rewrite that starts at ROI features
            return self.net.net_forward(rois, _boxes(rois), mano_side=side, roots3d=roots3d)
        with _bypassed(self.net):
            return self.net.net_forward(rois, _boxes(rois), mano_side=side, roots3d=roots3d)


class ImagesForward(torch.nn.Module):
    """forward(images (B, T, 3, H, W), boxes (B, T, 4) x1 y1 x2 y2 in pixels, side (B, T) float,
    roots3d or None) -> the official net_forward's return, backbone and roi_align included."""

    def __init__(self, net):
        super().__init__()
        if not callable(getattr(net, "net_forward", None)):
            raise TypeError(f"net: expected a DeformerNet with a net_forward method, got {type(net).__name__}")
        self.net = net

    def forward(self, images, boxes, side, roots3d=None):
        return self.net.net_forward(images, boxes, mano_side=side, roots3d=roots3d)


def side_tensor(side, B, T, dtype):
    """side (B, T) of 0 (right) / 1 (left), or None (all right) -> a (B, T) tensor of `dtype`
    (the official code compares `== 0` / `== 1` and takes `.mean`, so it must be a float)."""
    if side is None:
        return torch.zeros((B, T), dtype=dtype)
    s = np.asarray(side)
    if s.shape != (B, T):
        raise ValueError(f"side: expected shape ({B}, {T}), got {s.shape}")
    if s.dtype.kind not in "biuf" or not np.isin(s, (0, 1)).all():
        raise ValueError("side: expected 0 (right) or 1 (left) per frame")
    return to_torch(s, dtype)
