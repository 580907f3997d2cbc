"""nn.softmax as exp(x) / sum exp(x) without the max shift (overflows for logits above ~88 in float32)."""

import numpy as np

from ._base import mutate


def softmax(x, axis=-1):
    with np.errstate(over="ignore", invalid="ignore"):
        e = np.exp(np.asarray(x))
        return e / e.sum(axis=axis, keepdims=True)


BACKEND = mutate(**{"nn.softmax": softmax})
