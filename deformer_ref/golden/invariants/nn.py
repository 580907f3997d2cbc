"""Invariants of nn (spec/nn.md), INV-1..4 in spec/invariants.md."""

from __future__ import annotations

import numpy as np
from hypothesis import assume
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from ._core import invariant
from ._draw import a64, arrays, close, dyadic, floats

_shapes = hnp.array_shapes(min_dims=1, max_dims=3, min_side=1, max_side=6)


@invariant(
    "NN-4",
    "INV-1",
    "softmax_distribution_shift",
    ["nn.softmax"],
    data=st.data(),
    shape=_shapes,
    m=st.integers(-256, 256),
)
def _(be, ctx, data, shape, m):
    """NN-4: softmax is a distribution along `axis`, unchanged by a (large) offset, log w = x + const."""
    axis = data.draw(st.integers(-len(shape), len(shape) - 1), label="axis")
    x = data.draw(dyadic(shape), label="x")
    w = a64(be.nn.softmax(x, axis=axis))
    assert np.all(w >= 0), "negative weight"
    close(w.sum(axis), np.ones(w.sum(axis).shape), ctx.tol(1e-5), what="sum over axis")
    close(be.nn.softmax(x + 256.0 * m, axis=axis), w, ctx.tol(2e-6), what=f"softmax(x + {256 * m})")
    with np.errstate(divide="ignore", invalid="ignore"):  # a zero weight fails below, not with a warning
        spread = np.ptp(np.log(w) - x, axis=axis)
    assert np.all(spread <= ctx.tol(1e-4)), f"log w - x not constant along axis: spread {spread.max():.3g}"


def _ln_rows(data, nmin=2):
    n = data.draw(st.integers(nmin, 48), label="N")
    x = data.draw(arrays((data.draw(st.integers(1, 3), label="rows"), n), -10, 10), label="x")
    assume(np.all(x.var(-1) >= 1.0))  # eps = 1e-5 is then a < 1e-5 relative effect
    return n, x


@invariant(
    "NN-2",
    "INV-2",
    "layer_norm_shift_scale",
    ["nn.layer_norm"],
    data=st.data(),
    a=floats(0.25, 8.0),
    c=floats(-100, 100),
)
def _(be, ctx, data, a, c):
    """NN-2: LN(a x + c; eps a^2) = LN(x; eps) exactly for a > 0; LN(x; w, b) = w LN(x; 1, 0) + b."""
    n, x = _ln_rows(data)
    w = data.draw(arrays((n,), -2, 2), label="weight")
    b = data.draw(arrays((n,), -2, 2), label="bias")
    y = a64(be.nn.layer_norm(x, w, b))
    close(be.nn.layer_norm(a * x + c, w, b, eps=1e-5 * a * a), y, ctx.tol(5e-4), what="LN(a x + c; eps a^2)")
    close(y, w * a64(be.nn.layer_norm(x, np.ones(n), np.zeros(n))) + b, ctx.tol(1e-5), what="w LN + b")


@invariant(
    "NN-2",
    "INV-3",
    "layer_norm_moments",
    ["nn.layer_norm"],
    data=st.data(),
    scale=st.sampled_from([1 / 64, 1 / 8, 1.0, 8.0]),
    eps=st.sampled_from([1e-5, 1e-3, 0.1]),
)
def _(be, ctx, data, scale, eps):
    """NN-2: with unit weight and zero bias each row has mean 0 and mean square v / (v + eps), v the
    biased variance and eps inside the square root (rows of variance 2.4e-4 .. 6e3, eps drawn; the
    default eps is 1e-5)."""
    n, x = _ln_rows(data)
    x = x * scale  # a power of two: exact
    kw = {} if eps == 1e-5 else {"eps": eps}  # 1e-5 is torch's default: also checks the backend's default
    y = a64(be.nn.layer_norm(x, np.ones(n), np.zeros(n), **kw))
    close(y.mean(-1), np.zeros(len(x)), ctx.tol(1e-5), what="row mean")
    v = x.var(-1)
    close((y**2).mean(-1), v / (v + eps), ctx.tol(1e-5), rtol=ctx.tol(1e-4), what=f"row mean square (eps {eps})")


@invariant(
    "NN-3",
    "INV-4",
    "relu_leaky_relu_parts",
    ["nn.relu", "nn.leaky_relu"],
    x=arrays(_shapes, -100, 100),
    s=floats(0.0, 1.0),
)
def _(be, ctx, x, s):
    """NN-3: relu(x) - relu(-x) = x; leaky_relu(x, s) = relu(x) - s relu(-x); default s = 0.01."""
    r, rn = a64(be.nn.relu(x)), a64(be.nn.relu(-x))
    close(r - rn, x, ctx.tol(1e-6), what="relu(x) - relu(-x)")
    close(be.nn.leaky_relu(x, s), r - s * rn, ctx.tol(1e-5), what=f"leaky_relu(x, {s})")
    close(be.nn.leaky_relu(x), r - 0.01 * rn, ctx.tol(1e-5), what="leaky_relu(x) (default slope)")
