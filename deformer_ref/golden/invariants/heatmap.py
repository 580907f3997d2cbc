"""Invariants of heatmap (spec/heatmap.md), INV-15..16 in spec/invariants.md."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from ._core import invariant
from ._draw import a64, arrays, close, floats


def _grid(data):
    lead = data.draw(st.sampled_from([(), (2,)]), label="batch")
    J, H, W = (data.draw(st.integers(1, n), label=s) for n, s in ((3, "J"), (8, "H"), (8, "W")))
    return lead, J, H, W


@invariant("HM-3", "INV-15", "soft_argmax_one_hot_peak_and_roi", ["heatmap.spatial_soft_argmax"], data=st.data())
def _(be, ctx, data):
    """HM-3/4: a one-hot logit times a large beta lands on its pixel centre ((c + 0.5)/W, (r + 0.5)/H);
    beta = 0 gives (0.5, 0.5); any coordinates lie in [0.5/W, 1 - 0.5/W] x [0.5/H, 1 - 0.5/H]."""
    lead, J, H, W = _grid(data)
    r = data.draw(hnp.arrays(np.int64, lead + (J,), elements=st.integers(0, H - 1)), label="peak row")
    c = data.draw(hnp.arrays(np.int64, lead + (J,), elements=st.integers(0, W - 1)), label="peak column")
    logits = np.zeros(lead + (J, H, W))
    idx = np.indices(lead + (J,))
    logits[(*idx, r, c)] = 1.0
    coords = a64(be.heatmap.spatial_soft_argmax(logits, np.full(J, 80.0))[0])
    close(coords, np.stack([(c + 0.5) / W, (r + 0.5) / H], -1), ctx.tol(1e-6), what="coords of a one-hot peak")
    close(
        be.heatmap.spatial_soft_argmax(logits, np.zeros(J))[0],
        np.full(lead + (J, 2), 0.5),
        ctx.tol(1e-6),
        what="coords with beta = 0",
    )
    x = data.draw(arrays(lead + (J, H, W), -30, 30), label="logits")
    u = a64(be.heatmap.spatial_soft_argmax(x, data.draw(arrays((J,), 0, 4), label="betas"))[0])
    lo, hi = np.array([0.5 / W, 0.5 / H]), np.array([1 - 0.5 / W, 1 - 0.5 / H])
    assert np.all(u >= lo - ctx.tol(1e-6)) and np.all(u <= hi + ctx.tol(1e-6)), f"coords outside the ROI: {u}"


@invariant(
    "HM-1",
    "INV-16",
    "soft_argmax_expectation_and_beta",
    ["heatmap.spatial_soft_argmax"],
    data=st.data(),
    a=floats(0.25, 4.0),
)
def _(be, ctx, data, a):
    """HM-1..3: heatmaps are distributions over H x W; coords are the expected pixel centres under them;
    beta multiplies the logits before the softmax: f(a x, beta) = f(x, a beta); betas (J,) == (J, 1)."""
    lead, J, H, W = _grid(data)
    x = data.draw(arrays(lead + (J, H, W), -5, 5), label="logits")
    beta = data.draw(arrays((J,), 0.1, 3), label="betas")
    coords, heat = map(a64, be.heatmap.spatial_soft_argmax(x, beta))
    assert np.all(heat >= 0), "negative heatmap value"
    close(heat.sum((-1, -2)), np.ones(lead + (J,)), ctx.tol(1e-5), what="heatmap sums")
    u = np.sum(heat * ((np.arange(W) + 0.5) / W), (-1, -2))
    v = np.sum(heat * ((np.arange(H)[:, None] + 0.5) / H), (-1, -2))
    close(coords, np.stack([u, v], -1), ctx.tol(1e-6), what="coords vs expectation of pixel centres")
    c2, h2 = map(a64, be.heatmap.spatial_soft_argmax(a * x, beta))
    c3, h3 = map(a64, be.heatmap.spatial_soft_argmax(x, (a * beta)[:, None]))
    close(c2, c3, ctx.tol(1e-6), what="f(a x, beta) vs f(x, a beta[:, None])")
    close(h2, h3, ctx.tol(1e-6), what="heatmaps of f(a x, beta) vs f(x, a beta[:, None])")
