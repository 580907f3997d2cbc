"""Invariants of fusion (spec/fusion.md), INV-27..29 in spec/invariants.md."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

from ._core import invariant
from ._draw import a64, arrays, batch, close, dyadic
from ._ref import softmax


@invariant(
    "FUSION-2",
    "INV-27",
    "warp_telescopes_and_center_is_fuse",
    ["fusion.warp_poses", "fusion.fuse_center"],
    data=st.data(),
)
def _(be, ctx, data):
    """FUSION-1/2/5: with exact motions d_fw[t] = theta[t+1] - theta[t], d_bw[t] = theta[t-1] - theta[t]
    every candidate theta_{i->j} is theta_j; d_fw[T-1], d_bw[0] are unused; fuse_center = fuse(warp)[T//2]."""
    lead = data.draw(batch, label="batch")
    T, D = data.draw(st.integers(1, 6), label="T"), data.draw(st.integers(1, 5), label="D")
    theta = data.draw(dyadic(lead + (T, D), k=256, denom=32), label="theta")
    fw, bw = np.zeros_like(theta), np.zeros_like(theta)
    fw[..., :-1, :] = theta[..., 1:, :] - theta[..., :-1, :]
    bw[..., 1:, :] = theta[..., :-1, :] - theta[..., 1:, :]
    fw[..., -1, :], bw[..., 0, :] = 5.0, -7.0  # never used
    w = a64(be.fusion.warp_poses(theta, fw, bw))
    want = np.broadcast_to(theta[..., None, :, :], lead + (T, T, D))
    close(w, want, ctx.tol(1e-5), what="warped[i, j] vs theta_j for exact motions")
    fw2 = data.draw(arrays(lead + (T, D), -1, 1), label="d_fw")
    bw2 = data.draw(arrays(lead + (T, D), -1, 1), label="d_bw")
    c = data.draw(arrays(lead + (T,), -3, 3), label="confidences")
    w2 = a64(be.fusion.warp_poses(theta, fw2, bw2))
    fused = np.einsum("...i,...ijd->...jd", softmax(c), w2)[..., T // 2, :]
    close(be.fusion.fuse_center(theta, fw2, bw2, c), fused, ctx.tol(2e-5), what="fuse_center vs fuse(warp)[T//2]")


@invariant(
    "FUSION-3",
    "INV-28",
    "fusion_weights_softmax_over_frames",
    ["fusion.fusion_weights"],
    data=st.data(),
    m=st.integers(-256, 256),
)
def _(be, ctx, data, m):
    """FUSION-3: weights are a distribution over T with log w_i - log w_j = c_i - c_j, unchanged by an
    offset of the confidences (including 6.5e4, where an unshifted exp overflows)."""
    lead = data.draw(batch, label="batch")
    c = data.draw(dyadic(lead + (data.draw(st.integers(1, 7), label="T"),)), label="confidences")
    w = a64(be.fusion.fusion_weights(c))
    assert np.all(w >= 0), "negative weight"
    close(w.sum(-1), np.ones(lead), ctx.tol(1e-5), what="sum over T")
    with np.errstate(divide="ignore", invalid="ignore"):
        spread = np.ptp(np.log(w) - c, axis=-1)
    close(spread, np.zeros(lead), ctx.tol(1e-4), what="spread of log w - c")
    close(be.fusion.fusion_weights(c + 256.0 * m), w, ctx.tol(2e-6), what=f"weights of c + {256 * m}")


@invariant("FUSION-4", "INV-29", "fuse_is_softmax_weighted_and_linear", ["fusion.fuse"], data=st.data())
def _(be, ctx, data):
    """FUSION-4: fuse(X, c)[j] = sum_i softmax(c)_i X[i, j]: linear in the candidates with weights that do
    not depend on them, the identity on identical candidates, equivariant under a permutation of the frames."""
    lead = data.draw(batch, label="batch")
    T, D = data.draw(st.integers(1, 6), label="T"), data.draw(st.integers(1, 4), label="D")
    X = data.draw(arrays(lead + (T, T, D), -2, 2), label="warped")
    Y = data.draw(arrays(lead + (T, T, D), -2, 2), label="warped 2")
    c = data.draw(arrays(lead + (T,), -4, 4), label="confidences")
    f = a64(be.fusion.fuse(X, c))
    close(f, np.einsum("...i,...ijd->...jd", softmax(c), X), ctx.tol(1e-5), what="fuse vs softmax(c)-weighted sum")
    close(be.fusion.fuse(X + 2 * Y, c), f + 2 * a64(be.fusion.fuse(Y, c)), ctx.tol(3e-5), what="linearity")
    same = np.broadcast_to(X[..., :1, :, :], X.shape)
    close(be.fusion.fuse(same, c), X[..., 0, :, :], ctx.tol(1e-5), what="identical candidates")
    p = np.array(data.draw(st.permutations(range(T)), label="frame permutation"))
    Xp = X[..., p, :, :][..., :, p, :]
    close(be.fusion.fuse(Xp, c[..., p]), f[..., p, :], ctx.tol(1e-5), what="permuted frames")
