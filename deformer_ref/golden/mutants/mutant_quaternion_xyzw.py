"""matrix_to_quaternion returning (x, y, z, w) (scipy's order) instead of (w, x, y, z)."""

import numpy as np

from deformer_ref import rotation

from ._base import mutate


def matrix_to_quaternion(R):
    return np.roll(rotation.matrix_to_quaternion(R), -1, axis=-1)


BACKEND = mutate(**{"rotation.matrix_to_quaternion": matrix_to_quaternion})
