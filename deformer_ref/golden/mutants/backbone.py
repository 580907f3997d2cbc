"""The mutants of backbone (spec/backbone.md): each a one-bug backend, the float32 self-backend with the
function named in @mutant replaced (the docstring says the bug)."""

import numpy as np

from deformer_ref import backbone

from ._base import mutant


def _relu_fpn(images, params, negative_slope=0.01):
    return backbone.fpn(images, params, negative_slope=0.0)


@mutant("backbone.bottleneck", also={"backbone.fpn": _relu_fpn})
def backbone_relu(x, params, stride, negative_slope=0.01):
    """The backbone with ReLU (torchvision's ResNet, the one the ImageNet weights were trained with)
    instead of the official code's LeakyReLU(0.01) (errata E-14)."""
    return backbone.bottleneck(x, params, stride, negative_slope=0.0)


def _taps(n_in, n_out):
    src = np.arange(n_out) * ((n_in - 1) / (n_out - 1) if n_out > 1 else 0.0)
    i0 = np.minimum(np.floor(src).astype(int), n_in - 1)
    i1 = np.minimum(i0 + 1, n_in - 1)
    return i0, i1, src - i0


@mutant("backbone.resize_bilinear")
def resize_align_corners(x, size):
    """Bilinear resize with align_corners=True (src = dst (in - 1) / (out - 1)) instead of the FPN's
    align_corners=False (src = (dst + 0.5) in / out - 0.5, clamped at 0)."""
    x = np.asarray(x)
    oh, ow = (size, size) if np.isscalar(size) else size
    h0, h1, a = _taps(x.shape[2], oh)
    w0, w1, b = _taps(x.shape[3], ow)
    rows = x[:, :, :, w0] * (1 - b) + x[:, :, :, w1] * b
    return rows[:, :, h0] * (1 - a)[:, None] + rows[:, :, h1] * a[:, None]
