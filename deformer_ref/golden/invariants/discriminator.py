"""Invariants of discriminator (spec/discriminator.md), INV-33..35 in spec/invariants.md."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

from ..cases.builders import gru_params
from ._core import invariant
from ._draw import a64, arrays, close, seeds
from ._ref import softmax


def _gru_setup(data, layers=(1, 2)):
    B, T = data.draw(st.integers(1, 2), label="B"), data.draw(st.integers(1, 5), label="T")
    I, H = data.draw(st.integers(1, 4), label="input size"), data.draw(st.integers(1, 4), label="hidden size")
    L = data.draw(st.integers(*layers), label="num_layers")
    p = gru_params(np.random.default_rng(data.draw(seeds, label="params seed")), I, H, L, False)
    return B, T, I, H, L, p


@invariant("DISC-1", "INV-33", "gru_causal_and_h_n_is_last_output", ["discriminator.gru"], data=st.data())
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


@invariant("DISC-1", "INV-34", "gru_gates_reset_and_update", ["discriminator.gru"], data=st.data())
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
    "DISC-2",
    "INV-35",
    "attention_pool_softmax_of_scores",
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
    close(w, softmax(_tanh_chain(h, p, n)), ctx.tol(2e-6), what="weights vs softmax of the tanh scores")
    close(pooled, np.einsum("bt,btf->bf", w, h), ctx.tol(1e-5), what="pooled = sum w h")
    perm = np.array(data.draw(st.permutations(range(T)), label="time permutation"))
    p2, w2 = map(a64, be.discriminator.attention_pool(h[:, perm], p, n))
    close(p2, pooled, ctx.tol(1e-5), what="pooled after permuting T")
    close(w2, w[:, perm], ctx.tol(1e-6), what="weights after permuting T")
    from ..cases.builders import discriminator_params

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
