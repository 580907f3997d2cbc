"""heatmap: HM-1..HM-4."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from deformer_ref.heatmap import spatial_soft_argmax


def test_matches_loop(rng):  # HM-1/2
    lg, b = rng.normal(size=(2, 3, 4, 5)), rng.uniform(0.5, 2, size=(3, 1))
    coords, heat = spatial_soft_argmax(lg, b)
    for n in range(2):
        for j in range(3):
            e = np.exp(lg[n, j] * b[j, 0])
            e /= e.sum()
            np.testing.assert_allclose(heat[n, j], e, rtol=1e-13)
            u = sum(e[r, c] * (c + 0.5) / 5 for r in range(4) for c in range(5))
            v = sum(e[r, c] * (r + 0.5) / 4 for r in range(4) for c in range(5))
            np.testing.assert_allclose(coords[n, j], [u, v], rtol=1e-13)
    np.testing.assert_array_equal(spatial_soft_argmax(lg, b[:, 0])[0], coords)


def test_one_hot_converges_to_pixel_centre(oracle_holds):  # HM-3: stated once, by INV-15
    assert oracle_holds("HM-3") == ["INV-15"]


@given(st.integers(0, 1000), st.floats(-1e3, 1e3))
def test_coords_in_unit_square(seed, beta):  # HM-4
    lg = np.random.default_rng(seed).normal(scale=30, size=(2, 6, 6))
    coords, heat = spatial_soft_argmax(lg, np.array([beta, 1.0]))
    assert np.all(coords >= 0) and np.all(coords <= 1)
    np.testing.assert_allclose(heat.sum((-1, -2)), 1, rtol=1e-12)


def test_zero_beta_gives_centre():  # HM-2: beta = 0 -> uniform -> grid centre
    coords, _ = spatial_soft_argmax(np.random.default_rng(0).normal(size=(1, 4, 6)), [0.0])
    np.testing.assert_allclose(coords[0], [0.5, 0.5], atol=1e-15)


def test_bad_input():
    with pytest.raises(ValueError, match=r"betas: expected shape \(3,\) or \(3, 1\), got \(4,\)"):
        spatial_soft_argmax(np.zeros((3, 4, 4)), np.ones(4))
    with pytest.raises(ValueError, match="logits"):
        spatial_soft_argmax(np.zeros((4, 4)), np.ones(4))
