"""INV-1..8: nn, attention (spec/invariants.md). The transformer and posenc invariants (INV-9..14,
INV-45) are in sequence.py, which uses `_heads_e` from here.
"""

from __future__ import annotations

import numpy as np
from hypothesis import assume
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from ._core import invariant
from ._draw import a64, arrays, close, dyadic, floats

_shapes = hnp.array_shapes(min_dims=1, max_dims=3, min_side=1, max_side=6)


# ------------------------------------------------------------------------------------------ nn
@invariant(
    "INV-1", "softmax_distribution_shift", "nn", ["nn.softmax"], data=st.data(), shape=_shapes, m=st.integers(-256, 256)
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
    "INV-2", "layer_norm_shift_scale", "nn", ["nn.layer_norm"], data=st.data(), a=floats(0.25, 8.0), c=floats(-100, 100)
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
    "INV-3",
    "layer_norm_moments",
    "nn",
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
    "INV-4",
    "relu_leaky_relu_parts",
    "nn",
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


# ----------------------------------------------------------------------------------- attention
def _qkv(data, lq_max=5, lk_max=6):
    lead = data.draw(st.sampled_from([(), (2,)]), label="batch")
    d = data.draw(st.integers(1, 8), label="d")
    lq, lk = data.draw(st.integers(1, lq_max), label="Lq"), data.draw(st.integers(1, lk_max), label="Lk")
    q = data.draw(arrays(lead + (lq, d), -2, 2), label="q")
    k = data.draw(arrays(lead + (lk, d), -2, 2), label="k")
    v = data.draw(arrays(lead + (lk, data.draw(st.integers(1, 4), label="dv")), -3, 3), label="v")
    return q, k, v


@invariant(
    "INV-5",
    "sdpa_rows_softmax_of_scaled_scores",
    "attention",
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
    "INV-6", "sdpa_permutation_and_mask", "attention", ["attention.scaled_dot_product_attention"], data=st.data()
)
def _(be, ctx, data):
    """ATTN-1/4: permuting keys+values permutes weight columns and keeps out; permuting queries permutes rows;
    masked keys (bool True) get weight 0 and their values do not matter."""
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


def _mha_params(data, e, scale=0.4):
    return {
        "in_proj_weight": data.draw(arrays((3 * e, e), -scale, scale), label="in_proj_weight"),
        "in_proj_bias": data.draw(arrays((3 * e,), -0.2, 0.2), label="in_proj_bias"),
        "out_proj.weight": data.draw(arrays((e, e), -scale, scale), label="out_proj.weight"),
        "out_proj.bias": data.draw(arrays((e,), -0.2, 0.2), label="out_proj.bias"),
    }


def _heads_e(data):
    h = data.draw(st.integers(1, 3), label="num_heads")
    return h, h * data.draw(st.integers(1, 3), label="head_dim")


@invariant("INV-7", "mha_key_padding_mask", "attention", ["attention.multi_head_attention"], data=st.data())
def _(be, ctx, data):
    """ATTN-2/4: a padded key (key_padding_mask True) gets weight 0 and attention equals attention over the kept keys."""
    h, e = _heads_e(data)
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


@invariant(
    "INV-8", "mha_factorises_into_per_head_sdpa", "attention", ["attention.multi_head_attention"], data=st.data()
)
def _(be, ctx, data):
    """ATTN-2/3: MHA = out_proj(concat over heads of softmax(Q_h K_h^T / sqrt(E/h) + attn_mask) V_h) with
    [Q; K; V] = in_proj rows [W_q; W_k; W_v] and their biases; the weights returned are the mean over heads."""
    h, e = _heads_e(data)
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
