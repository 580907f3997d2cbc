"""A torch assembly of the official FPN-ResNet50 front end (module names = the official state_dict
names), written from spec/backbone.md for the cross-checks and the image benchmark; plus a
grid_sample route to ROIAlign (spec/roi.md) and the whole DeformerNet from images."""

import math

import torch
from torch import nn
from torch.nn import functional as F


class Block(nn.Module):
    """Bottleneck v1.5: 1x1, 3x3 (stride), 1x1 (x4), LeakyReLU after bn1, bn2 and the residual add."""

    def __init__(self, cin, planes, stride, slope=0.01):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, planes, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = nn.Conv2d(planes, planes, 3, stride, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.conv3 = nn.Conv2d(planes, 4 * planes, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(4 * planes)
        self.act = nn.LeakyReLU(slope)
        if stride != 1 or cin != 4 * planes:
            self.downsample = nn.Sequential(
                nn.Conv2d(cin, 4 * planes, 1, stride, bias=False), nn.BatchNorm2d(4 * planes)
            )
        else:
            self.downsample = None

    def forward(self, x):
        h = self.act(self.bn1(self.conv1(x)))
        h = self.act(self.bn2(self.conv2(h)))
        h = self.bn3(self.conv3(h))
        return self.act(h + (x if self.downsample is None else self.downsample(x)))


class FPN(nn.Module):
    """layer0 = (conv1 7x7/2, bn1, LeakyReLU, maxpool 3/2/1); layer{i} = Sequential(Sequential(blocks))."""

    def __init__(self, base=64, out=256, blocks=(3, 4, 6, 3), slope=0.01):
        super().__init__()
        self.toplayer = nn.Conv2d(32 * base, out, 1)
        self.layer0 = nn.Sequential(
            nn.Conv2d(3, base, 7, 2, 3, bias=False), nn.BatchNorm2d(base), nn.LeakyReLU(slope), nn.MaxPool2d(3, 2, 1)
        )
        cin = base
        for i, n in enumerate(blocks, start=1):
            planes = base * 2 ** (i - 1)
            stage = []
            for b in range(n):
                stage.append(Block(cin, planes, 2 if (b == 0 and i > 1) else 1, slope))
                cin = 4 * planes
            setattr(self, f"layer{i}", nn.Sequential(nn.Sequential(*stage)))
        self.smooth3 = nn.Conv2d(out, out, 3, 1, 1)
        self.latlayer1 = nn.Conv2d(16 * base, out, 1)
        self.latlayer2 = nn.Conv2d(8 * base, out, 1)
        self.latlayer3 = nn.Conv2d(4 * base, out, 1)

    @staticmethod
    def up_add(x, y):
        return F.interpolate(x, size=y.shape[2:], mode="bilinear", align_corners=False) + y

    def forward(self, x):
        c2 = self.layer1(self.layer0(x))
        c3 = self.layer2(c2)
        c4 = self.layer3(c3)
        c5 = self.layer4(c4)
        p4 = self.up_add(self.toplayer(c5), self.latlayer1(c4))
        p3 = self.up_add(p4, self.latlayer2(c3))
        return self.smooth3(self.up_add(p3, self.latlayer3(c2)))


class ListFPN(FPN):
    """The FPN returning [P2], as the official FPN.forward does."""

    def forward(self, x):
        return [super().forward(x)]


def roi_align_grid_sample(features, boxes, output_size, spatial_scale=1.0, sampling_ratio=-1, aligned=False):
    """ROI-2..6 by a second route: sample points built per box, bilinear values from
    F.grid_sample(align_corners=True, padding zeros) after clamping the in-range points to
    [0, H-1] x [0, W-1] (the clamp makes zero padding irrelevant), the out-of-range rule applied
    as a mask, then the mean over each bin's grid."""
    oh, ow = (output_size, output_size) if isinstance(output_size, int) else output_size
    N, C, H, W = features.shape
    outs = []
    for row in boxes.tolist():
        b, x1, y1, x2, y2 = row
        off = 0.5 if aligned else 0.0
        sx, sy = x1 * spatial_scale - off, y1 * spatial_scale - off
        w, h = x2 * spatial_scale - off - sx, y2 * spatial_scale - off - sy
        if not aligned:
            w, h = max(w, 1.0), max(h, 1.0)
        gh = sampling_ratio if sampling_ratio > 0 else math.ceil(h / oh)
        gw = sampling_ratio if sampling_ratio > 0 else math.ceil(w / ow)
        if gh <= 0 or gw <= 0:
            outs.append(features.new_zeros(C, oh, ow))
            continue
        ys = (
            sy
            + torch.arange(oh, dtype=features.dtype)[:, None] * (h / oh)
            + (torch.arange(gh, dtype=features.dtype)[None, :] + 0.5) * (h / oh) / gh
        )  # (oh, gh)
        xs = (
            sx
            + torch.arange(ow, dtype=features.dtype)[:, None] * (w / ow)
            + (torch.arange(gw, dtype=features.dtype)[None, :] + 0.5) * (w / ow) / gw
        )  # (ow, gw)
        Y = ys.reshape(-1)[:, None].expand(-1, ow * gw)
        X = xs.reshape(-1)[None, :].expand(oh * gh, -1)
        keep = (Y >= -1) & (Y <= H) & (X >= -1) & (X <= W)
        Yc, Xc = Y.clamp(0, H - 1), X.clamp(0, W - 1)
        # align_corners=True: normalised -1 -> pixel 0, +1 -> pixel size - 1
        grid = torch.stack([2 * Xc / max(W - 1, 1) - 1, 2 * Yc / max(H - 1, 1) - 1], dim=-1)[None]
        vals = F.grid_sample(features[int(b)][None], grid, mode="bilinear", padding_mode="zeros", align_corners=True)[
            0
        ]  # (C, oh*gh, ow*gw)
        vals = vals * keep
        outs.append(vals.reshape(C, oh, gh, ow, gw).sum((2, 4)) / (gh * gw))
    return torch.stack(outs) if outs else features.new_zeros(0, C, oh, ow)
