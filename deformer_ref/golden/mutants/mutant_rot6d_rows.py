"""6D -> matrix with b1, b2, b3 stacked as rows (pytorch3d's layout) instead of columns."""

import numpy as np

from deformer_ref import rotation

from ._base import mutate


def rot6d_to_matrix(x):
    return np.swapaxes(rotation.rot6d_to_matrix(x), -1, -2)


BACKEND = mutate(**{"rotation.rot6d_to_matrix": rot6d_to_matrix})
