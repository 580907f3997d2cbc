"""Golden cases of the rotation component (spec/rotation.md)."""

from __future__ import annotations

import numpy as np

from .builders import normal, rotmats, unit_axes
from .registry import case


@case("rotation/axis_angle_to_matrix_random", "rotation.axis_angle_to_matrix")
def _(rng):
    return [normal(rng, 4, 5, 3)], {}


@case(
    "rotation/axis_angle_to_matrix_near_zero",
    "rotation.axis_angle_to_matrix",
    note="angles 0 .. 1e-3 (Taylor branch), and the smplx NaN point -1e-8 (1, 1, 1)",
)
def _(rng):
    ang = np.array([0.0, 1e-12, 1e-9, 1e-8, 1e-6, 1e-4, 9e-4, 1.1e-3])
    aa = unit_axes(rng, len(ang)) * ang[:, None]
    return [np.concatenate([aa, np.full((1, 3), -1e-8)])], {}


@case("rotation/axis_angle_to_matrix_near_pi", "rotation.axis_angle_to_matrix")
def _(rng):
    return [unit_axes(rng, 6) * (np.pi - np.array([0, 1e-9, 1e-6, 1e-3, -1e-3, 0.5]))[:, None]], {}


@case("rotation/axis_angle_to_matrix_manopth", "rotation.axis_angle_to_matrix")
def _(rng):
    return [normal(rng, 8, 3)], {"compat": "manopth"}


@case("rotation/axis_angle_to_matrix_smplx", "rotation.axis_angle_to_matrix")
def _(rng):
    return [normal(rng, 8, 3)], {"compat": "smplx"}


@case("rotation/matrix_to_axis_angle_random", "rotation.matrix_to_axis_angle")
def _(rng):
    return [rotmats(rng, 12)], {}


@case("rotation/matrix_to_axis_angle_near_zero", "rotation.matrix_to_axis_angle")
def _(rng):
    from ...rotation import axis_angle_to_matrix

    return [axis_angle_to_matrix(unit_axes(rng, 5) * np.array([0, 1e-9, 1e-6, 1e-4, 1e-2])[:, None])], {}


@case("rotation/matrix_to_axis_angle_near_pi", "rotation.matrix_to_axis_angle")
def _(rng):
    from ...rotation import axis_angle_to_matrix

    aa = unit_axes(rng, 5) * (np.pi - np.array([1e-6, 1e-5, 1e-4, 1e-3, 1e-2]))[:, None]
    return [axis_angle_to_matrix(aa)], {}


@case("rotation/matrix_to_axis_angle_kornia", "rotation.matrix_to_axis_angle")
def _(rng):
    return [rotmats(rng, 12)], {"compat": "kornia"}


@case("rotation/rot6d_to_matrix_random", "rotation.rot6d_to_matrix")
def _(rng):
    return [normal(rng, 3, 16, 6)], {}


@case(
    "rotation/rot6d_to_matrix_degenerate",
    "rotation.rot6d_to_matrix",
    note="ROT-7: a1 = 0 and a2 exactly parallel to a1 give finite matrices with zero columns "
    "(nearly parallel input is ill-posed: its b2 is rounding noise, so it is not a golden case)",
)
def _(rng):
    return [np.array([[0, 0, 0, 1.0, 2, 3], [2.0, 0, 0, -3, 0, 0], [0.3, -1, 2, 0.5, 0.1, -0.2]])], {}


@case("rotation/matrix_to_rot6d", "rotation.matrix_to_rot6d")
def _(rng):
    return [rotmats(rng, 6)], {}


@case("rotation/axis_angle_to_quaternion", "rotation.axis_angle_to_quaternion")
def _(rng):
    return [np.concatenate([normal(rng, 6, 3), unit_axes(rng, 2) * 1e-5])], {}


@case("rotation/quaternion_to_matrix", "rotation.quaternion_to_matrix")
def _(rng):
    return [normal(rng, 7, 4)], {}


@case("rotation/matrix_to_quaternion", "rotation.matrix_to_quaternion")
def _(rng):
    return [rotmats(rng, 10)], {}


@case("rotation/quaternion_to_axis_angle", "rotation.quaternion_to_axis_angle")
def _(rng):
    return [normal(rng, 7, 4)], {}
