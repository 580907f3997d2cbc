"""Invariants of attention (spec/attention.md), INV-5..8 in spec/invariants.md."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from ._core import invariant
from ._draw import a64, arrays, batch, close, heads_e


def _qkv(data, lq_max=5, lk_max=6):
    lead = data.draw(batch, label="batch")
    d = data.draw(st.integers(1, 8), label="d")
    lq, lk = data.draw(st.integers(1, lq_max), label="Lq"), data.draw(st.integers(1, lk_max), label="Lk")
    q = data.draw(arrays(lead + (lq, d), -2, 2), label="q")
    k = data.draw(arrays(lead + (lk, d), -2, 2), label="k")
    v = data.draw(arrays(lead + (lk, data.draw(st.integers(1, 4), label="dv")), -3, 3), label="v")
    return q, k, v


@invariant(
    "ATTN-1",
    "INV-5",
    "sdpa_rows_softmax_of_scaled_scores",
    ["attention.scaled_dot_product_attention"],
    data=st.data(),
)
def _(be, ctx, data):
    """ATTN-1: weights = softmax_j(q_i . k_j / sqrt(d)) (rows sum to 1, log-ratios = score differences); out = w v."""
    q, k, v = _qkv(data)
    out, w = map(a64, be.attention.scaled_dot_product_attention(q, k, v))
    assert np.all(w >= 0), "negative attention weight"
    close(w.sum(-1), np.ones(w.shape[:-1]), ctx.tol(1e-5), what="row sums of the weights")
    s = q @ np.swapaxes(k, -1, -2) / np.sqrt(q.shape[-1])
    with np.errstate(divide="ignore", invalid="ignore"):  # a zero weight fails below, not with a warning
        spread = np.ptp(np.log(w) - s, axis=-1)
    assert np.all(spread <= ctx.tol(1e-3)), f"log w - q.k/sqrt(d) not constant over keys: spread {spread.max():.3g}"
    close(out, w @ v, ctx.tol(1e-5), what="out = w @ v")


@invariant(
    "ATTN-6",
    "INV-6",
    "sdpa_permutation_and_mask",
    ["attention.scaled_dot_product_attention", "attention.multi_head_attention"],
    data=st.data(),
)
def _(be, ctx, data):
    """ATTN-1/4/6: permuting keys+values permutes weight columns and keeps out; permuting queries permutes rows;
    masked keys (bool True) get weight 0 and their values do not matter; self-attention is
    permutation-equivariant: mha(Px, Px, Px) = P mha(x, x, x), W(Px) = P W P^T."""
    q, k, v = _qkv(data)
    lq, lk = q.shape[-2], k.shape[-2]
    pk = np.array(data.draw(st.permutations(range(lk)), label="key permutation"))
    pq = np.array(data.draw(st.permutations(range(lq)), label="query permutation"))
    mask = data.draw(hnp.arrays(bool, (lq, lk)), label="mask")
    mask[:, 0] = False  # every row keeps a key (a fully masked row is NaN by ATTN-4)
    sdpa = be.attention.scaled_dot_product_attention
    out, w = map(a64, sdpa(q, k, v, mask))
    out2, w2 = map(a64, sdpa(q[..., pq, :], k[..., pk, :], v[..., pk, :], mask[pq][:, pk]))
    close(out2, out[..., pq, :], ctx.tol(1e-5), what="out after permuting queries, keys and values")
    close(w2, w[..., pq, :][..., :, pk], ctx.tol(1e-6), what="weights after permutation")
    assert np.all(np.abs(w[..., mask]) <= ctx.tol(1e-7)), "a masked key got weight"
    v3 = np.where(mask.all(0)[:, None], 100.0 + v, v)  # change values no query may see
    close(sdpa(q, k, v3, mask)[0], out, ctx.tol(1e-5), what="out after changing masked-out values")
    h, e = heads_e(data)
    x = data.draw(arrays((1, lq, e), -2, 2), label="x (self-attention)")
    p = _mha_params(data, e)
    o, w = map(a64, be.attention.multi_head_attention(x, x, x, p, h))
    xp = x[:, pq]
    o2, w2 = map(a64, be.attention.multi_head_attention(xp, xp, xp, p, h))
    close(o2, o[:, pq], ctx.tol(2e-5), what="mha(Px, Px, Px) vs P mha(x, x, x)")
    close(w2, w[:, pq][:, :, pq], ctx.tol(1e-6), what="self-attention weights W(Px) vs P W P^T")


def _mha_params(data, e, scale=0.4):
    return {
        "in_proj_weight": data.draw(arrays((3 * e, e), -scale, scale), label="in_proj_weight"),
        "in_proj_bias": data.draw(arrays((3 * e,), -0.2, 0.2), label="in_proj_bias"),
        "out_proj.weight": data.draw(arrays((e, e), -scale, scale), label="out_proj.weight"),
        "out_proj.bias": data.draw(arrays((e,), -0.2, 0.2), label="out_proj.bias"),
    }


@invariant("ATTN-4", "INV-7", "mha_key_padding_mask", ["attention.multi_head_attention"], data=st.data())
def _(be, ctx, data):
    """ATTN-2/4: a padded key (key_padding_mask True) gets weight 0 and attention equals attention over the kept keys."""
    h, e = heads_e(data)
    B, lq, lk = (
        data.draw(st.integers(1, 2), label="B"),
        data.draw(st.integers(1, 4), label="Lq"),
        data.draw(st.integers(2, 6), label="Lk"),
    )
    q, kv = data.draw(arrays((B, lq, e), -2, 2), label="query"), data.draw(arrays((B, lk, e), -2, 2), label="key")
    val = data.draw(arrays((B, lk, e), -2, 2), label="value")
    pad = data.draw(hnp.arrays(bool, (B, lk)), label="key_padding_mask")
    pad[:, 0] = False
    p = _mha_params(data, e)
    out, w = map(a64, be.attention.multi_head_attention(q, kv, val, p, h, key_padding_mask=pad))
    assert np.all(np.abs(w[np.broadcast_to(pad[:, None, :], w.shape)]) <= ctx.tol(1e-7)), "a padded key got weight"
    for b in range(B):
        keep = ~pad[b]
        o1, w1 = map(
            a64, be.attention.multi_head_attention(q[b : b + 1], kv[b : b + 1, keep], val[b : b + 1, keep], p, h)
        )
        close(out[b : b + 1], o1, ctx.tol(2e-5), what=f"sequence {b}: out vs attention over the kept keys")
        close(w[b : b + 1][..., keep], w1, ctx.tol(1e-6), what=f"sequence {b}: weights of the kept keys")


def _ref_mha(q, k, v, p, h, mask):  # float64 reference of ATTN-2 for INV-8: (Lq, E) -> out, mean weights
    e = q.shape[-1]
    W, b = p["in_proj_weight"], p["in_proj_bias"]
    Q, K, V = (x @ W[i * e : (i + 1) * e].T + b[i * e : (i + 1) * e] for i, x in enumerate((q, k, v)))
    d = e // h
    outs, ws = [], []
    for i in range(h):
        sl = slice(i * d, (i + 1) * d)
        s = Q[:, sl] @ K[:, sl].T / np.sqrt(d) + mask
        w = np.exp(s - s.max(-1, keepdims=True))
        w /= w.sum(-1, keepdims=True)
        outs.append(w @ V[:, sl])
        ws.append(w)
    return np.concatenate(outs, -1) @ p["out_proj.weight"].T + p["out_proj.bias"], np.mean(ws, 0)


@invariant("ATTN-2", "INV-8", "mha_factorises_into_per_head_sdpa", ["attention.multi_head_attention"], data=st.data())
def _(be, ctx, data):
    """ATTN-2/3: MHA = out_proj(concat over heads of softmax(Q_h K_h^T / sqrt(E/h) + attn_mask) V_h) with
    [Q; K; V] = in_proj rows [W_q; W_k; W_v] and their biases; the weights returned are the mean over heads."""
    h, e = heads_e(data)
    lq, lk = data.draw(st.integers(1, 4), label="Lq"), data.draw(st.integers(1, 5), label="Lk")
    q, k = data.draw(arrays((lq, e), -2, 2), label="query"), data.draw(arrays((lk, e), -2, 2), label="key")
    v = data.draw(arrays((lk, e), -2, 2), label="value")
    p = _mha_params(data, e, scale=0.6)
    mask = data.draw(st.one_of(st.none(), arrays((lq, lk), -3, 3)), label="attn_mask (float, added)")
    kw = {} if mask is None else {"attn_mask": mask}
    out, w = map(a64, be.attention.multi_head_attention(q[None], k[None], v[None], p, h, **kw))
    ro, rw = _ref_mha(q, k, v, p, h, 0.0 if mask is None else mask)
    close(out[0], ro, ctx.tol(2e-5), what="out vs out_proj(concat of per-head SDPA)")
    close(w[0], rw, ctx.tol(2e-6), what="weights vs the mean of per-head weights")
