"""The backbone with ReLU (torchvision's ResNet, the one the ImageNet weights were trained with)
instead of the official code's LeakyReLU(0.01) (errata E-14)."""

from deformer_ref import backbone

from ._base import mutate


def bottleneck(x, params, stride, negative_slope=0.01):
    return backbone.bottleneck(x, params, stride, negative_slope=0.0)


def fpn(images, params, negative_slope=0.01):
    return backbone.fpn(images, params, negative_slope=0.0)


BACKEND = mutate(**{"backbone.bottleneck": bottleneck, "backbone.fpn": fpn})
