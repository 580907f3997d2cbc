"""LeakyReLU with slope 0.2 (a common GAN default) instead of torch's 0.01."""

from deformer_ref import nn

from ._base import mutate


def leaky_relu(x, negative_slope=0.2):
    return nn.leaky_relu(x, negative_slope)


BACKEND = mutate(**{"nn.leaky_relu": leaky_relu})
