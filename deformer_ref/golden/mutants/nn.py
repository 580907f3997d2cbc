"""The mutants of nn (spec/nn.md): each a one-bug backend, the float32 self-backend with the
function named in @mutant replaced (the docstring says the bug)."""

import numpy as np

from deformer_ref import nn

from ._base import mutant


@mutant("nn.layer_norm")
def layer_norm_eps_outside_sqrt(x, weight, bias, eps=1e-5):
    """LayerNorm as (x - mean) / (std + eps) instead of torch's (x - mean) / sqrt(var + eps)."""
    x = np.asarray(x)
    return (x - x.mean(-1, keepdims=True)) / (x.std(-1, keepdims=True) + eps) * weight + bias


@mutant("nn.layer_norm")
def layer_norm_rms(x, weight, bias, eps=1e-5):
    """LayerNorm without the mean subtraction (RMSNorm): x / sqrt(mean(x^2) + eps) * w + b."""
    x = np.asarray(x)
    return x / np.sqrt(np.mean(x * x, -1, keepdims=True) + eps) * weight + bias


@mutant("nn.layer_norm")
def layer_norm_unbiased(x, weight, bias, eps=1e-5):
    """LayerNorm with the unbiased (N - 1) variance instead of torch's biased one."""
    x = np.asarray(x)
    return (x - x.mean(-1, keepdims=True)) / np.sqrt(x.var(-1, ddof=1, keepdims=True) + eps) * weight + bias


@mutant("nn.leaky_relu")
def leaky_slope_02(x, negative_slope=0.2):
    """LeakyReLU with slope 0.2 (a common GAN default) instead of torch's 0.01."""
    return nn.leaky_relu(x, negative_slope)


@mutant("nn.softmax")
def nn_softmax_unshifted(x, axis=-1):
    """nn.softmax as exp(x) / sum exp(x) without the max shift (overflows for logits above ~88 in float32)."""
    with np.errstate(over="ignore", invalid="ignore"):
        e = np.exp(np.asarray(x))
        return e / e.sum(axis=axis, keepdims=True)
