"""Golden cases of the posenc component (spec/posenc.md)."""

from __future__ import annotations

from .registry import case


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


@case(
    "posenc/sine_2d_temperature_100",
    "posenc.sine_2d",
    erratum="E-11",
    note="POS-1: dim_t = temperature ** (2 (i // 2) / num_pos_feats) with a non-default temperature",
)
def _(rng):
    return [5, 6, 8], {"temperature": 100.0}


@case("posenc/sine_1d_temperature_20", "posenc.sine_1d", erratum="E-11")
def _(rng):
    return [9, 12], {"temperature": 20.0}
