"""Invariants of transformer (spec/transformer.md), INV-9..12 and INV-45 in spec/invariants.md."""

from __future__ import annotations

import numpy as np
from hypothesis import assume
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from ..cases.builders import layer_params, stack_params
from ._core import invariant
from ._draw import a64, arrays, close, floats, heads_e, seeds


def _layer_setup(data, decoder):
    h, e = heads_e(data)
    ff = data.draw(st.integers(1, 12), label="dim_feedforward")
    p = layer_params(np.random.default_rng(data.draw(seeds, label="params seed")), e, ff, decoder)
    return h, e, p


@invariant(
    "TF-1",
    "INV-9",
    "layers_on_constant_sequences_ignore_pos",
    ["transformer.encoder_layer", "transformer.decoder_layer"],
    examples=0.7,
    data=st.data(),
)
def _(be, ctx, data):
    """TF-1: positions enter queries and keys only; on a constant sequence (identical value rows) every
    attention returns that value, so the layer output does not depend on pos / query_pos."""
    pre = data.draw(st.booleans(), label="normalize_before")
    h, e, p = _layer_setup(data, decoder=False)
    L = data.draw(st.integers(1, 5), label="L")
    row = data.draw(arrays((1, 1, e), -2, 2), label="row")
    src = np.repeat(row, L, axis=1)
    pos = data.draw(arrays((1, L, e), -3, 3), label="pos")
    base = a64(be.transformer.encoder_layer(src, p, h, normalize_before=pre))
    close(
        be.transformer.encoder_layer(src, p, h, pos=pos, normalize_before=pre),
        base,
        ctx.tol(5e-5),
        what="encoder_layer(constant src, pos) vs pos=None",
    )
    pd = layer_params(
        np.random.default_rng(data.draw(seeds, label="decoder seed")), e, p["linear1.weight"].shape[0], True
    )
    Lq = data.draw(st.integers(1, 4), label="Lq")
    tgt = np.repeat(data.draw(arrays((1, 1, e), -2, 2), label="tgt row"), Lq, axis=1)
    qpos = data.draw(arrays((1, Lq, e), -3, 3), label="query_pos")
    db = a64(be.transformer.decoder_layer(tgt, src, pd, h, normalize_before=pre))
    close(
        be.transformer.decoder_layer(tgt, src, pd, h, pos=pos, query_pos=qpos, normalize_before=pre),
        db,
        ctx.tol(5e-5),
        what="decoder_layer(constant tgt and memory, pos, query_pos) vs no positions",
    )


def _unit_norm_image(y, w, b, what, ctx):
    z = (a64(y) - b) / w
    close(z.mean(-1), np.zeros(z.shape[:-1]), ctx.tol(1e-4), what=f"{what}: row mean of (out - b) / w")
    ms = (z**2).mean(-1)  # = v / (v + eps) in (0, 1]: v, the variance before the norm, is not known
    assert np.all(ms <= 1 + ctx.tol(1e-4)), f"{what}: row mean square of (out - b) / w above 1: {ms}"


@invariant(
    "TF-3",
    "INV-10",
    "post_norm_output_normalised_pre_norm_shift_equivariant",
    ["transformer.encoder_layer", "transformer.decoder_layer"],
    examples=0.7,
    data=st.data(),
    c=floats(-5, 5),
)
def _(be, ctx, data, c):
    """TF-3/TF-4: post-norm (normalize_before=False) layers end in their last LayerNorm, so (out - b)/w has
    row mean 0 and mean square <= 1; pre-norm layers are x + f(LN(x)), so f(x + c) = f(x) + c."""
    h, e, p = _layer_setup(data, decoder=False)
    pd = layer_params(
        np.random.default_rng(data.draw(seeds, label="decoder seed")), e, p["linear1.weight"].shape[0], True
    )
    assume(e >= 2)
    L, Lq = data.draw(st.integers(1, 5), label="L"), data.draw(st.integers(1, 4), label="Lq")
    src = data.draw(arrays((1, L, e), -2, 2), label="src")
    tgt = data.draw(arrays((1, Lq, e), -2, 2), label="tgt")
    pos = data.draw(arrays((1, L, e), -1, 1), label="pos")
    enc, dec = be.transformer.encoder_layer, be.transformer.decoder_layer
    _unit_norm_image(enc(src, p, h, pos=pos), p["norm2.weight"], p["norm2.bias"], "post-norm encoder_layer", ctx)
    _unit_norm_image(
        dec(tgt, src, pd, h, pos=pos), pd["norm3.weight"], pd["norm3.bias"], "post-norm decoder_layer", ctx
    )
    # LN of a near-constant row is ill-conditioned (float32 rounding of x + c over sqrt(eps)): spread rows only
    assume(np.all(src.var(-1) >= 0.1) and np.all(tgt.var(-1) >= 0.1))
    tol = ctx.tol(1e-4) * (1 + abs(c))
    y = a64(enc(src, p, h, pos=pos, normalize_before=True))
    close(enc(src + c, p, h, pos=pos, normalize_before=True), y + c, tol, what="pre-norm encoder f(x + c)")
    y = a64(dec(tgt, src, pd, h, pos=pos, normalize_before=True))
    close(dec(tgt + c, src, pd, h, pos=pos, normalize_before=True), y + c, tol, what="pre-norm decoder f(tgt + c)")


@invariant(
    "TF-6",
    "INV-11",
    "decoder_intermediates_are_prefix_decoders",
    ["transformer.decoder"],
    examples=0.7,
    data=st.data(),
)
def _(be, ctx, data):
    """TF-6: return_intermediate stacks norm(output of layer i), which is the decoder cut after layer i."""
    h, e = heads_e(data)
    n = data.draw(st.integers(1, 3), label="num_layers")
    pre = data.draw(st.booleans(), label="normalize_before")
    p = stack_params(np.random.default_rng(data.draw(seeds, label="params seed")), e, 6, n, decoder=True)
    tgt = data.draw(arrays((1, data.draw(st.integers(1, 3), label="Lq"), e), -2, 2), label="tgt")
    mem = data.draw(arrays((1, data.draw(st.integers(1, 4), label="L"), e), -2, 2), label="memory")
    stack = a64(be.transformer.decoder(tgt, mem, p, n, h, normalize_before=pre, return_intermediate=True))
    if stack.shape[0] != n:
        raise AssertionError(f"return_intermediate: expected {n} stacked outputs, got shape {stack.shape}")
    for i in range(n):
        cut = {k: v for k, v in p.items() if not k.startswith("layers.") or int(k.split(".")[1]) <= i}
        ref = a64(be.transformer.decoder(tgt, mem, cut, i + 1, h, normalize_before=pre))
        close(stack[i], ref[-1], ctx.tol(5e-5), what=f"intermediate {i} vs the decoder cut after layer {i}")


@invariant("TF-5", "INV-12", "encoder_permutation_and_padding", ["transformer.encoder"], examples=0.7, data=st.data())
def _(be, ctx, data):
    """TF-5/ATTN-4: the encoder is permutation-equivariant over tokens (src, pos, mask permuted together),
    and padded tokens do not influence the others."""
    h, e = heads_e(data)
    n = data.draw(st.integers(1, 2), label="num_layers")
    p = stack_params(
        np.random.default_rng(data.draw(seeds, label="params seed")),
        e,
        6,
        n,
        norm=data.draw(st.booleans(), label="final norm"),
    )
    L = data.draw(st.integers(2, 6), label="L")
    src, pos = data.draw(arrays((1, L, e), -2, 2), label="src"), data.draw(arrays((1, L, e), -1, 1), label="pos")
    pad = data.draw(hnp.arrays(bool, (1, L)), label="key_padding_mask")
    pad[0, 0] = False
    perm = np.array(data.draw(st.permutations(range(L)), label="permutation"))
    enc = be.transformer.encoder
    out = a64(enc(src, p, n, h, pos=pos, key_padding_mask=pad))
    close(
        enc(src[:, perm], p, n, h, pos=pos[:, perm], key_padding_mask=pad[:, perm]),
        out[:, perm],
        ctx.tol(5e-5),
        what="encoder of permuted tokens",
    )
    other = np.where(pad[..., None], src + 3.0, src)
    keep = ~pad[0]
    close(
        a64(enc(other, p, n, h, pos=pos, key_padding_mask=pad))[:, keep],
        out[:, keep],
        ctx.tol(5e-5),
        what="unpadded outputs after changing padded tokens",
    )


def _sub(params, prefix):
    return {k[len(prefix) :]: v for k, v in params.items() if k.startswith(prefix)}


@invariant(
    "TF-4",
    "INV-45",
    "layers_are_their_tf3_tf4_compositions",
    [
        "transformer.encoder_layer",
        "transformer.decoder_layer",
        "attention.multi_head_attention",
        "nn.layer_norm",
        "nn.linear",
        "nn.relu",
    ],
    examples=0.7,
    data=st.data(),
)
def _(be, ctx, data):
    """TF-1..4: encoder_layer and decoder_layer equal the DETR compositions of the backend's own
    multi_head_attention, layer_norm, linear and relu (post-norm and pre-norm, positions on q and k only)."""
    pre = data.draw(st.booleans(), label="normalize_before")
    h, e, p = _layer_setup(data, decoder=False)
    pd = layer_params(
        np.random.default_rng(data.draw(seeds, label="decoder seed")), e, p["linear1.weight"].shape[0], True
    )
    L, Lq = data.draw(st.integers(1, 4), label="L"), data.draw(st.integers(1, 3), label="Lq")
    src, pos = data.draw(arrays((1, L, e), -2, 2), label="src"), data.draw(arrays((1, L, e), -1, 1), label="pos")
    tgt, qpos = data.draw(arrays((1, Lq, e), -2, 2), label="tgt"), data.draw(arrays((1, Lq, e), -1, 1), label="qpos")
    nn, mha = be.nn, be.attention.multi_head_attention

    def ln(x, prm, name):
        return a64(nn.layer_norm(x, prm[f"{name}.weight"], prm[f"{name}.bias"]))

    def ffn(x, prm):
        y = nn.relu(nn.linear(x, prm["linear1.weight"], prm["linear1.bias"]))
        return a64(nn.linear(y, prm["linear2.weight"], prm["linear2.bias"]))

    def att(q, k, v, prm, name):
        return a64(mha(q, k, v, _sub(prm, name + "."), h)[0])

    if pre:
        y = ln(src, p, "norm1")
        x = src + att(y + pos, y + pos, y, p, "self_attn")
        enc = x + ffn(ln(x, p, "norm2"), p)
        y = ln(tgt, pd, "norm1")
        x = tgt + att(y + qpos, y + qpos, y, pd, "self_attn")
        y = ln(x, pd, "norm2")
        x = x + att(y + qpos, src + pos, src, pd, "multihead_attn")
        dec = x + ffn(ln(x, pd, "norm3"), pd)
    else:
        x = ln(src + att(src + pos, src + pos, src, p, "self_attn"), p, "norm1")
        enc = ln(x + ffn(x, p), p, "norm2")
        x = ln(tgt + att(tgt + qpos, tgt + qpos, tgt, pd, "self_attn"), pd, "norm1")
        x = ln(x + att(x + qpos, src + pos, src, pd, "multihead_attn"), pd, "norm2")
        dec = ln(x + ffn(x, pd), pd, "norm3")
    close(
        be.transformer.encoder_layer(src, p, h, pos=pos, normalize_before=pre),
        enc,
        ctx.tol(5e-5),
        what="encoder_layer vs its TF-3 composition",
    )
    close(
        be.transformer.decoder_layer(tgt, src, pd, h, pos=pos, query_pos=qpos, normalize_before=pre),
        dec,
        ctx.tol(5e-5),
        what="decoder_layer vs its TF-4 composition",
    )
