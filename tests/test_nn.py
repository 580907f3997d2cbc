"""nn: NN-1..NN-6."""

import warnings

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from deformer_ref import nn


def test_linear_matches_loop(rng):  # NN-1
    x, w, b = rng.normal(size=(2, 3, 4)), rng.normal(size=(5, 4)), rng.normal(size=5)
    y = nn.linear(x, w, b)
    ref = np.array(
        [[[sum(x[i, j, k] * w[o, k] for k in range(4)) + b[o] for o in range(5)] for j in range(3)] for i in range(2)]
    )
    np.testing.assert_allclose(y, ref, rtol=1e-13, atol=1e-13)
    assert y.dtype == np.float64
    np.testing.assert_allclose(nn.linear(x, w), ref - b, rtol=1e-13, atol=1e-13)


def test_linear_bad_shapes():
    with pytest.raises(ValueError, match=r"x: expected shape \(\.\.\., 4\), got \(2, 3\)"):
        nn.linear(np.zeros((2, 3)), np.zeros((5, 4)))
    with pytest.raises(ValueError, match="weight"):
        nn.linear(np.zeros((2, 4)), np.zeros(4))
    with pytest.raises(ValueError, match="bias"):
        nn.linear(np.zeros((2, 4)), np.zeros((5, 4)), np.zeros(4))


def test_layer_norm_standardises(oracle_holds):  # NN-2: stated once, by INV-2 and INV-3
    assert oracle_holds("NN-2") == ["INV-2", "INV-3"]


def test_layer_norm_affine_and_eps(rng):
    x = rng.normal(size=(4, 6))
    w, b = rng.normal(size=6), rng.normal(size=6)
    mu, var = x.mean(-1, keepdims=True), x.var(-1, keepdims=True)
    np.testing.assert_allclose(nn.layer_norm(x, w, b), (x - mu) / np.sqrt(var + 1e-5) * w + b, rtol=1e-13)
    # a constant row: output = bias (eps keeps it finite)
    np.testing.assert_array_equal(nn.layer_norm(np.full((1, 6), 3.0), w, b)[0], b)


def test_activations():  # NN-3
    x = np.array([-2.0, -0.0, 0.0, 3.0, np.nan])
    np.testing.assert_array_equal(nn.relu(x)[:4], [0, 0, 0, 3])
    assert np.isnan(nn.relu(x)[4])
    np.testing.assert_array_equal(nn.leaky_relu(x)[:4], [-0.02, 0, 0, 3])
    np.testing.assert_array_equal(nn.leaky_relu(x, 0.2)[:1], [-0.4])


@given(arrays(np.float64, (4, 5), elements=st.floats(-1e300, 1e300, allow_nan=False)))
def test_softmax_stochastic_no_overflow(x):  # NN-4
    s = nn.softmax(x, axis=-1)
    assert np.all(np.isfinite(s)) and np.all(s >= 0)
    np.testing.assert_allclose(s.sum(-1), 1, rtol=1e-12)


def test_softmax_shift_invariant_and_masked_row(rng):
    x = rng.normal(size=(3, 5))
    np.testing.assert_allclose(nn.softmax(x + 1e3), nn.softmax(x), rtol=1e-12)
    e = np.exp(x)
    np.testing.assert_allclose(nn.softmax(x, axis=0), e / e.sum(0), rtol=1e-13)
    assert np.all(np.isnan(nn.softmax(np.full(4, -np.inf))))


@pytest.mark.parametrize("rows", [2, 100])  # nn._FEW = 64: the maxes checked in Python, or errstate always
def test_softmax_non_finite_rows_are_nan_and_silent(rows, rng):  # NN-4: as torch, no warning
    x = rng.normal(size=(rows, 5))
    ref = nn.softmax(x)
    x[0], x[1, 2] = -np.inf, np.inf
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        got = nn.softmax(x)
        assert np.isnan(nn.softmax(np.full((rows, 3), np.nan))).all()
    assert np.isnan(got[:2]).all()
    np.testing.assert_array_equal(got[2:], ref[2:])  # the other rows: the same bits on either route


def test_softmax_accuracy_at_any_magnitude(rng):  # NN-4: the max shift keeps every slice finite and accurate
    import mpmath as mp

    mp.mp.dps = 40

    def exact(row):
        e = [mp.e ** (mp.mpf(float(v)) - mp.mpf(float(row.max()))) for v in row]
        s = mp.fsum(e)
        return np.array([float(v / s) for v in e])

    base = rng.normal(scale=3.0, size=64)
    for top in (0.0, 599.0, 600.5, -601.0, 710.0, -750.0, -1e300, 1e300):
        x = base - base.max() + top  # the row's max is `top`
        got = nn.softmax(x)
        assert np.all(np.isfinite(got)), top
        np.testing.assert_allclose(got, exact(x), rtol=2e-14, atol=1e-300, err_msg=str(top))


@given(st.integers(0, 10_000), st.integers(1, 40), st.integers(1, 140))
def test_softmax_bits_do_not_depend_on_the_memory_layout(seed, n, length):  # NN-4 on views
    rng = np.random.default_rng(seed)
    x = rng.normal(scale=5.0, size=(n, length))
    rows = np.stack([nn.softmax(r) for r in x])  # each row alone, contiguous
    assert np.array_equal(nn.softmax(x), rows)
    assert np.array_equal(nn.softmax(x[::-1])[::-1], rows)  # negative strides
    assert np.array_equal(nn.softmax(x.T, axis=0).T, rows)  # transposed, softmax down the columns
    wide = np.broadcast_to(x[0], (3, 5, length))  # stride-0 leading dims
    assert np.array_equal(nn.softmax(wide), np.broadcast_to(rows[0], wide.shape))


def test_softmax_out_is_softmax(rng):  # NN-4: out= (attention's in-place use) gives the same bits, in x
    for shape in [(7,), (5, 33), (3, 4, 129)]:
        x = rng.normal(scale=30.0, size=shape)
        buf = x.copy()
        got = nn._softmax(buf, out=buf)
        assert got is buf and np.array_equal(got, nn.softmax(x))
    x = np.array([[-np.inf, -np.inf], [0.0, -np.inf]])
    got = nn._softmax(x.copy(), out=None)
    assert np.isnan(got[0]).all() and np.array_equal(got[1], [1.0, 0.0])


@given(st.integers(0, 10_000), st.integers(1, 6), st.integers(1, 9))
def test_softmax_is_batch_invariant(seed, n, length):  # NN-4: a slice's result depends on that slice only
    rng = np.random.default_rng(seed)
    x = rng.normal(scale=5.0, size=(n, length)) + rng.choice([0.0, 650.0, -800.0, 1e5], size=(n, 1))
    batch = nn.softmax(x, axis=-1)
    for i in range(n):
        assert np.array_equal(batch[i], nn.softmax(x[i])), i  # bit-identical, row by row
        assert np.array_equal(batch[i], nn.softmax(x[i : i + 1])[0]), i
    cols = nn.softmax(x.T, axis=0)
    for i in range(n):
        assert np.array_equal(cols[:, i], nn.softmax(x[i])), i


@given(st.integers(0, 10_000))
def test_softmax_shift_invariant_per_slice(seed):  # NN-4: softmax(x + c_row) = softmax(x), exactly
    rng = np.random.default_rng(seed)
    x = np.round(rng.normal(scale=4.0, size=(5, 7)) * 2**20) / 2**20  # on a grid: x + c and x - max are exact
    c = rng.integers(-1000, 1000, size=(5, 1)).astype(np.float64)  # a different shift per row
    assert np.array_equal(nn.softmax(x + c), nn.softmax(x))


def test_mlp_and_scope(rng):  # NN-5, NN-6
    p = {
        "head.layers.0.weight": rng.normal(size=(4, 3)),
        "head.layers.0.bias": rng.normal(size=4),
        "head.layers.1.weight": rng.normal(size=(2, 4)),
        "head.layers.1.bias": rng.normal(size=2),
        "other.x": np.zeros(1),
    }
    sub = nn.scope(p, "head")
    assert sorted(sub) == ["layers.0.bias", "layers.0.weight", "layers.1.bias", "layers.1.weight"]
    x = rng.normal(size=(5, 3))
    h = np.maximum(x @ sub["layers.0.weight"].T + sub["layers.0.bias"], 0)
    np.testing.assert_allclose(nn.mlp(x, sub, 2), h @ sub["layers.1.weight"].T + sub["layers.1.bias"], rtol=1e-13)
    with pytest.raises(ValueError, match="no parameter under prefix 'hed'"):
        nn.scope(p, "hed")
    with pytest.raises(ValueError, match="missing parameter 'layers.2.weight'"):
        nn.mlp(x, sub, 3)
