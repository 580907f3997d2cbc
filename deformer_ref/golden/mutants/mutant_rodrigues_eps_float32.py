"""Exact Rodrigues replaced by smplx's +1e-8 trick, run in float32."""
from deformer_ref import rotation

from ._base import mutate


def axis_angle_to_matrix(aa, *, compat=None):
    return rotation.axis_angle_to_matrix(aa, compat=compat or "smplx")


BACKEND = mutate(**{"rotation.axis_angle_to_matrix": axis_angle_to_matrix})
