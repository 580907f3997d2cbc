"""posenc: POS-1..POS-5."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from deformer_ref import posenc


def test_first_entries_and_layout():  # POS-3
    H, W, F = 4, 5, 6
    pe = posenc.sine_2d(H, W, num_pos_feats=F)
    assert pe.shape == (H, W, 2 * F)
    y0 = 1 / (H + 1e-6) * 2 * np.pi  # row 0
    x0 = 1 / (W + 1e-6) * 2 * np.pi
    np.testing.assert_allclose(pe[0, 0, 0], np.sin(y0), rtol=1e-15)
    np.testing.assert_allclose(pe[0, 0, 1], np.cos(y0), rtol=1e-15)
    np.testing.assert_allclose(pe[0, 0, 2], np.sin(y0 / 10000 ** (2 / F)), rtol=1e-15)
    np.testing.assert_allclose(pe[0, 0, F], np.sin(x0), rtol=1e-15)
    np.testing.assert_allclose(pe[0, 0, F + 3], np.cos(x0 / 10000 ** (2 / F)), rtol=1e-15)
    # y block depends on the row only, x block on the column only
    assert np.all(pe[:, :, :F] == pe[:, :1, :F]) and np.all(pe[:, :, F:] == pe[:1, :, F:])
    np.testing.assert_allclose(pe[-1, 0, 0], np.sin(H / (H + 1e-6) * 2 * np.pi), atol=1e-15)


def test_1d_matches_2d_blocks():  # POS-4
    np.testing.assert_array_equal(posenc.sine_1d(7, 8), posenc.sine_2d(7, 3, 8)[:, 0, :8])
    raw = posenc.sine_1d(3, 4, normalize=False)
    np.testing.assert_allclose(raw[2], [np.sin(3), np.cos(3), np.sin(3 / 100), np.cos(3 / 100)], rtol=1e-15)


@given(st.integers(1, 40), st.integers(1, 40), st.sampled_from([2, 8, 64]))
def test_values_in_unit_interval(h, w, f):  # POS-5
    pe = posenc.sine_2d(h, w, f)
    assert pe.shape == (h, w, 2 * f) and np.all(np.abs(pe) <= 1)


def test_bad_input():
    with pytest.raises(ValueError, match="num_pos_feats: expected an even number"):
        posenc.sine_1d(4, 5)
    with pytest.raises(ValueError, match="height"):
        posenc.sine_2d(0, 4)
