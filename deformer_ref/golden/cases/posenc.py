"""Golden cases of the posenc component (spec/posenc.md)."""
from __future__ import annotations

from ..registry import case


@case("posenc/sine_2d_roi_32", "posenc.sine_2d", erratum="E-11")
def _(rng):
    return [32, 32], {"num_pos_feats": 16}


@case("posenc/sine_2d_rectangular", "posenc.sine_2d", erratum="E-11")
def _(rng):
    return [4, 7, 6], {}


@case("posenc/sine_1d_T7", "posenc.sine_1d", erratum="E-11")
def _(rng):
    return [7, 64], {}


@case("posenc/sine_1d_T1", "posenc.sine_1d", erratum="E-11")
def _(rng):
    return [1, 16], {}
