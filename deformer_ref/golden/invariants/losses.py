"""INV-27..35: fusion, losses, discriminator (spec/invariants.md)."""

from __future__ import annotations

import numpy as np
from hypothesis import assume
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from ..builders import gru_params
from ._core import invariant
from ._draw import a64, arrays, close, dyadic, floats, seeds

_lead = st.sampled_from([(), (2,)])


def _softmax(x):  # float64 reference softmax over the last axis
    e = np.exp(x - x.max(-1, keepdims=True))
    return e / e.sum(-1, keepdims=True)


# -------------------------------------------------------------------------------------- fusion
@invariant(
    "INV-27",
    "warp_telescopes_and_center_is_fuse",
    "fusion",
    ["fusion.warp_poses", "fusion.fuse_center"],
    data=st.data(),
)
def _(be, ctx, data):
    """FUSION-1/2/5: with exact motions d_fw[t] = theta[t+1] - theta[t], d_bw[t] = theta[t-1] - theta[t]
    every candidate theta_{i->j} is theta_j; d_fw[T-1], d_bw[0] are unused; fuse_center = fuse(warp)[T//2]."""
    lead = data.draw(_lead, label="batch")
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
    fused = np.einsum("...i,...ijd->...jd", _softmax(c), w2)[..., T // 2, :]
    close(be.fusion.fuse_center(theta, fw2, bw2, c), fused, ctx.tol(2e-5), what="fuse_center vs fuse(warp)[T//2]")


@invariant(
    "INV-28",
    "fusion_weights_softmax_over_frames",
    "fusion",
    ["fusion.fusion_weights"],
    data=st.data(),
    m=st.integers(-256, 256),
)
def _(be, ctx, data, m):
    """FUSION-3: weights are a distribution over T with log w_i - log w_j = c_i - c_j, unchanged by an
    offset of the confidences (including 6.5e4, where an unshifted exp overflows)."""
    lead = data.draw(_lead, label="batch")
    c = data.draw(dyadic(lead + (data.draw(st.integers(1, 7), label="T"),)), label="confidences")
    w = a64(be.fusion.fusion_weights(c))
    assert np.all(w >= 0), "negative weight"
    close(w.sum(-1), np.ones(lead), ctx.tol(1e-5), what="sum over T")
    with np.errstate(divide="ignore", invalid="ignore"):
        spread = np.ptp(np.log(w) - c, axis=-1)
    close(spread, np.zeros(lead), ctx.tol(1e-4), what="spread of log w - c")
    close(be.fusion.fusion_weights(c + 256.0 * m), w, ctx.tol(2e-6), what=f"weights of c + {256 * m}")


@invariant("INV-29", "fuse_is_softmax_weighted_and_linear", "fusion", ["fusion.fuse"], data=st.data())
def _(be, ctx, data):
    """FUSION-4: fuse(X, c)[j] = sum_i softmax(c)_i X[i, j]: linear in the candidates with weights that do
    not depend on them, the identity on identical candidates, equivariant under a permutation of the frames."""
    lead = data.draw(_lead, label="batch")
    T, D = data.draw(st.integers(1, 6), label="T"), data.draw(st.integers(1, 4), label="D")
    X = data.draw(arrays(lead + (T, T, D), -2, 2), label="warped")
    Y = data.draw(arrays(lead + (T, T, D), -2, 2), label="warped 2")
    c = data.draw(arrays(lead + (T,), -4, 4), label="confidences")
    f = a64(be.fusion.fuse(X, c))
    close(f, np.einsum("...i,...ijd->...jd", _softmax(c), X), ctx.tol(1e-5), what="fuse vs softmax(c)-weighted sum")
    close(be.fusion.fuse(X + 2 * Y, c), f + 2 * a64(be.fusion.fuse(Y, c)), ctx.tol(3e-5), what="linearity")
    same = np.broadcast_to(X[..., :1, :, :], X.shape)
    close(be.fusion.fuse(same, c), X[..., 0, :, :], ctx.tol(1e-5), what="identical candidates")
    p = np.array(data.draw(st.permutations(range(T)), label="frame permutation"))
    Xp = X[..., p, :, :][..., :, p, :]
    close(be.fusion.fuse(Xp, c[..., p]), f[..., p, :], ctx.tol(1e-5), what="permuted frames")


# -------------------------------------------------------------------------------------- losses
def _pairs(data, n_min=1):
    lead = data.draw(_lead, label="batch")
    n = data.draw(st.integers(n_min, 12), label="N")
    return (
        data.draw(arrays(lead + (n, 3), -1, 1), label="pred"),
        data.draw(arrays(lead + (n, 3), -1, 1), label="target"),
    )


@invariant("INV-30", "max_mse_between_mean_and_max", "losses", ["losses.max_mse"], data=st.data(), k=floats(0.1, 10))
def _(be, ctx, data, k):
    """LOSS-1: maxMSE sum_i e_i = sum_i e_i^2 per sample, hence mean e <= maxMSE <= max e with equality
    iff all e_i are equal; maxMSE(kP, kP') = k^2 maxMSE; "mean" is the mean of "none"; 0 where every e_i = 0."""
    p, t = _pairs(data)
    e = np.sum((p - t) ** 2, -1)
    assume(np.all(e.max(-1) >= 1e-3))
    m = a64(be.losses.max_mse(p, t, reduction="none"))
    close(m * e.sum(-1), (e**2).sum(-1), 0, rtol=ctx.tol(2e-5), what="maxMSE sum e vs sum e^2")
    assert np.all(m >= e.mean(-1) * (1 - ctx.tol(1e-5))) and np.all(m <= e.max(-1) * (1 + ctx.tol(1e-5))), (
        f"maxMSE {m} outside [mean {e.mean(-1)}, max {e.max(-1)}]"
    )
    close(be.losses.max_mse(p, t), m.mean(), 0, rtol=ctx.tol(1e-5), what='reduction "mean"')
    close(be.losses.max_mse(k * p, k * t, reduction="none"), k * k * m, 0, rtol=ctx.tol(3e-5), what="k^2 scaling")
    r = data.draw(floats(0.01, 2.0), label="radius")
    axes = np.eye(3)[np.arange(p.shape[-2]) % 3] * np.where(np.arange(p.shape[-2]) % 2, -r, r)[:, None]
    close(
        be.losses.max_mse(t + axes, t, reduction="none"),
        np.full(m.shape, r * r),
        0,
        rtol=ctx.tol(2e-5),
        what="all errors equal r^2",
    )
    close(be.losses.max_mse(t, t, reduction="none"), np.zeros(m.shape), ctx.tol(1e-12), what="all errors zero")


@invariant(
    "INV-31",
    "max_mse_weights_proportional_to_errors",
    "losses",
    ["losses.max_mse_weights", "losses.max_mse"],
    data=st.data(),
)
def _(be, ctx, data):
    """LOSS-2: w_i = e_i / sum_j e_j, a distribution over the N points with sum_i w_i e_i = maxMSE;
    uniform 1/N where every e_i = 0."""
    p, t = _pairs(data)
    e = np.sum((p - t) ** 2, -1)
    assume(np.all(e.max(-1) >= 1e-3))
    w = a64(be.losses.max_mse_weights(p, t))
    close(w, e / e.sum(-1, keepdims=True), ctx.tol(1e-6), what="weights vs e / sum e")
    close(np.sum(w * e, -1), be.losses.max_mse(p, t, reduction="none"), 0, rtol=ctx.tol(2e-5), what="sum w e = maxMSE")
    close(
        be.losses.max_mse_weights(t, t),
        np.full(w.shape, 1.0 / w.shape[-1]),
        ctx.tol(1e-7),
        what="uniform weights at zero error",
    )


@invariant(
    "INV-32",
    "losses_masks_and_minima",
    "losses",
    [
        "losses.mse",
        "losses.joint2d_loss",
        "losses.lsgan_generator_loss",
        "losses.lsgan_discriminator_loss",
        "losses.smooth_loss",
    ],
    data=st.data(),
    weight=floats(0.5, 100),
)
def _(be, ctx, data, weight):
    """LOSS-3..7: mse is the mean square; joint2d_loss ignores entries with gt <= 0 and is weight * the mean
    square over the others; LSGAN losses vanish at their targets (1 for real, 0 for fake) and the
    discriminator total is real + fake; smooth_loss is 0 on constant and its acc term on linear motion."""
    shape = data.draw(hnp.array_shapes(min_dims=1, max_dims=3, max_side=5), label="shape")
    a, b = data.draw(arrays(shape, -2, 2), label="a"), data.draw(arrays(shape, -2, 2), label="b")
    close(be.losses.mse(a, b), np.mean((a - b) ** 2), ctx.tol(1e-6), rtol=ctx.tol(1e-5), what="mse")
    gt = np.where(data.draw(hnp.arrays(bool, shape), label="valid"), np.abs(b) + 0.1, -np.abs(b))
    mask = gt > 0
    want = weight * np.mean((a - gt)[mask] ** 2) if mask.any() else 0.0
    close(be.losses.joint2d_loss(a, gt, weight), want, ctx.tol(1e-5), rtol=ctx.tol(1e-5), what="joint2d_loss")
    close(
        be.losses.joint2d_loss(np.where(mask, a, a + 9.0), gt, weight),
        want,
        ctx.tol(1e-5),
        rtol=ctx.tol(1e-5),
        what="joint2d_loss after changing masked predictions",
    )
    B = data.draw(st.integers(1, 4), label="B")
    d_fake, d_real = data.draw(arrays((B, 1), -2, 2), label="d_fake"), data.draw(arrays((B, 1), -2, 2), label="d_real")
    close(be.losses.lsgan_generator_loss(np.ones((B, 1))), 0.0, ctx.tol(1e-7), what="generator loss at d = 1")
    close(
        be.losses.lsgan_generator_loss(d_fake),
        np.sum((d_fake - 1) ** 2) / B,
        ctx.tol(1e-6),
        rtol=ctx.tol(1e-5),
        what="generator loss",
    )
    r, f, tot = map(float, be.losses.lsgan_discriminator_loss(d_real, d_fake))
    close(
        [r, f],
        [np.sum((d_real - 1) ** 2) / B, np.sum(d_fake**2) / B],
        ctx.tol(1e-6),
        rtol=ctx.tol(1e-5),
        what="discriminator real, fake",
    )
    close(tot, r + f, ctx.tol(1e-6), rtol=ctx.tol(1e-6), what="discriminator total")
    T, D = data.draw(st.integers(1, 6), label="T"), data.draw(st.integers(1, 4), label="D")
    x0, v = data.draw(arrays((D,), -1, 1), label="theta_0"), data.draw(arrays((D,), -1, 1), label="velocity")
    lin = x0 + np.arange(T)[:, None] * v
    close(be.losses.smooth_loss(np.broadcast_to(x0, (T, D))), 0.0, ctx.tol(1e-7), what="smooth_loss of constant")
    close(be.losses.smooth_loss(lin, 0.0, 1.0), 0.0, ctx.tol(1e-6), what="acc term of linear motion")
    vel = float(np.sum(v**2)) if T > 1 else 0.0
    close(
        be.losses.smooth_loss(lin, 1.0, 0.0), vel, ctx.tol(1e-6), rtol=ctx.tol(1e-5), what="vel term of linear motion"
    )


# ------------------------------------------------------------------------------- discriminator
def _gru_setup(data, layers=(1, 2)):
    B, T = data.draw(st.integers(1, 2), label="B"), data.draw(st.integers(1, 5), label="T")
    I, H = data.draw(st.integers(1, 4), label="input size"), data.draw(st.integers(1, 4), label="hidden size")
    L = data.draw(st.integers(*layers), label="num_layers")
    p = gru_params(np.random.default_rng(data.draw(seeds, label="params seed")), I, H, L, False)
    return B, T, I, H, L, p


@invariant("INV-33", "gru_causal_and_h_n_is_last_output", "discriminator", ["discriminator.gru"], data=st.data())
def _(be, ctx, data):
    """DISC-1: a unidirectional GRU's output at t depends on x_0..x_t only (and h0); h_n of the last layer is
    the output at the last step; bidirectional = [forward, the *_reverse weights run on reversed time]."""
    B, T, I, H, L, p = _gru_setup(data)
    x = data.draw(arrays((B, T, I), -2, 2), label="x")
    h0 = data.draw(arrays((L, B, H), -1, 1), label="h0")
    s = data.draw(st.integers(0, T - 1), label="cut")
    x2 = x.copy()
    x2[:, s + 1 :] = data.draw(arrays((B, T - s - 1, I), -2, 2), label="future")
    out, hn = map(a64, be.discriminator.gru(x, p, L, h0=h0))
    out2, _ = map(a64, be.discriminator.gru(x2, p, L, h0=h0))
    close(out2[:, : s + 1], out[:, : s + 1], ctx.tol(1e-6), what=f"outputs up to t = {s} after changing later inputs")
    close(hn[-1], out[:, -1], ctx.tol(1e-7), what="h_n[-1] vs outputs[:, -1]")
    pb = gru_params(np.random.default_rng(data.draw(seeds, label="bidirectional seed")), I, H, 1, True)
    hb = data.draw(arrays((2, B, H), -1, 1), label="h0 (bidirectional)")
    ob, hnb = map(a64, be.discriminator.gru(x, pb, 1, bidirectional=True, h0=hb))
    of, hf = map(a64, be.discriminator.gru(x, {k: v for k, v in pb.items() if "reverse" not in k}, 1, h0=hb[:1]))
    rev = {k.replace("_reverse", ""): v for k, v in pb.items() if "reverse" in k}
    orv, hr = map(a64, be.discriminator.gru(x[:, ::-1], rev, 1, h0=hb[1:]))
    close(
        ob,
        np.concatenate([of, orv[:, ::-1]], -1),
        ctx.tol(1e-6),
        what="bidirectional outputs vs [forward GRU, reverse-param GRU on reversed time]",
    )
    close(hnb, np.concatenate([hf, hr]), ctx.tol(1e-6), what="bidirectional h_n vs [forward, backward] final states")


@invariant("INV-34", "gru_gates_reset_and_update", "discriminator", ["discriminator.gru"], data=st.data())
def _(be, ctx, data):
    """DISC-1 (torch gates r | z | n, n = tanh(W_in x + b_in + r (W_hn h + b_hn))): a closed reset gate
    (b_ir = -60) makes the output independent of W_hn and b_hn; an open update gate (b_iz = +60) keeps h0."""
    B, T, I, H, _, p = _gru_setup(data, layers=(1, 1))
    x = data.draw(arrays((B, T, I), -1, 1), label="x")
    h0 = data.draw(arrays((1, B, H), -1, 1), label="h0")
    closed = dict(p)
    closed["bias_ih_l0"] = p["bias_ih_l0"].copy()
    closed["bias_ih_l0"][:H] = -60.0
    other = dict(closed)
    other["weight_hh_l0"] = p["weight_hh_l0"].copy()
    other["weight_hh_l0"][2 * H :] = data.draw(arrays((H, H), -1, 1), label="other W_hn")
    other["bias_hh_l0"] = p["bias_hh_l0"].copy()
    other["bias_hh_l0"][2 * H :] = data.draw(arrays((H,), -1, 1), label="other b_hn")
    gru = be.discriminator.gru
    close(
        gru(x, other, 1, h0=h0)[0],
        gru(x, closed, 1, h0=h0)[0],
        ctx.tol(1e-6),
        what="reset gate closed: outputs after changing W_hn, b_hn",
    )
    hold = dict(p)
    hold["bias_ih_l0"] = p["bias_ih_l0"].copy()
    hold["bias_ih_l0"][H : 2 * H] = 60.0
    close(
        gru(x, hold, 1, h0=h0)[0],
        np.broadcast_to(h0[0][:, None, :], (B, T, H)),
        ctx.tol(1e-6),
        what="update gate open: outputs vs h0",
    )


def _tanh_chain(h, p, n):  # DISC-2 scores, float64 reference
    s = h
    for i in range(n):
        s = np.tanh(s @ p[f"attention.{3 * i}.weight"].T + p[f"attention.{3 * i}.bias"])
    return s[..., 0]


@invariant(
    "INV-35",
    "attention_pool_softmax_of_scores",
    "discriminator",
    ["discriminator.attention_pool", "discriminator.motion_discriminator"],
    examples=0.7,
    data=st.data(),
)
def _(be, ctx, data):
    """DISC-2/3: pool weights are softmax over T of s = tanh(...tanh(h W0^T + b0)...), pooled = sum_t w_t h_t
    (so a permutation of T permutes w and keeps pooled); the discriminator scores each sequence alone."""
    B, T, F = (
        data.draw(st.integers(1, 3), label="B"),
        data.draw(st.integers(1, 6), label="T"),
        data.draw(st.integers(1, 6), label="F"),
    )
    n = data.draw(st.integers(1, 3), label="num_layers")
    rng = np.random.default_rng(data.draw(seeds, label="params seed"))
    p = {}
    for i in range(n):
        o = 1 if i == n - 1 else F
        p[f"attention.{3 * i}.weight"], p[f"attention.{3 * i}.bias"] = rng.normal(0, 1, (o, F)), rng.normal(0, 0.3, o)
    h = data.draw(arrays((B, T, F), -2, 2), label="h")
    pooled, w = map(a64, be.discriminator.attention_pool(h, p, n))
    close(w, _softmax(_tanh_chain(h, p, n)), ctx.tol(2e-6), what="weights vs softmax of the tanh scores")
    close(pooled, np.einsum("bt,btf->bf", w, h), ctx.tol(1e-5), what="pooled = sum w h")
    perm = np.array(data.draw(st.permutations(range(T)), label="time permutation"))
    p2, w2 = map(a64, be.discriminator.attention_pool(h[:, perm], p, n))
    close(p2, pooled, ctx.tol(1e-5), what="pooled after permuting T")
    close(w2, w[:, perm], ctx.tol(1e-6), what="weights after permuting T")
    from ..builders import discriminator_params

    dp = discriminator_params(rng, H=4)
    motion = data.draw(arrays((B, T, 46), -1, 1), label="motion")
    sc = a64(be.discriminator.motion_discriminator(motion, dp))
    for b in range(B):
        close(
            be.discriminator.motion_discriminator(motion[b : b + 1], dp),
            sc[b : b + 1],
            ctx.tol(1e-5),
            what=f"sequence {b} scored alone",
        )
