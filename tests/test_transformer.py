"""transformer: TF-1..TF-7 (explicit composition from the attention and nn primitives)."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from deformer_ref import transformer as T
from deformer_ref.attention import multi_head_attention
from deformer_ref.golden.cases.builders import layer_params, stack_params
from deformer_ref.nn import layer_norm, scope


def _ln(x, p, n):
    return layer_norm(x, p[f"{n}.weight"], p[f"{n}.bias"])


def _ffn(x, p):
    h = np.maximum(x @ p["linear1.weight"].T + p["linear1.bias"], 0)
    return h @ p["linear2.weight"].T + p["linear2.bias"]


def test_encoder_layer_post_and_pre(rng):  # TF-3
    p = layer_params(rng, 8, 16)
    x, pos = rng.normal(size=(2, 5, 8)), rng.normal(size=(2, 5, 8))
    a = multi_head_attention(x + pos, x + pos, x, scope(p, "self_attn"), 2)[0]
    y = _ln(x + a, p, "norm1")
    np.testing.assert_allclose(
        T.encoder_layer(x, p, 2, pos=pos), _ln(y + _ffn(y, p), p, "norm2"), rtol=1e-12, atol=1e-12
    )
    n = _ln(x, p, "norm1")
    y = x + multi_head_attention(n + pos, n + pos, n, scope(p, "self_attn"), 2)[0]
    np.testing.assert_allclose(
        T.encoder_layer(x, p, 2, pos=pos, normalize_before=True),
        y + _ffn(_ln(y, p, "norm2"), p),
        rtol=1e-12,
        atol=1e-12,
    )


def test_pos_is_not_added_to_values(oracle_holds):  # TF-1: stated once, by INV-9
    assert oracle_holds("TF-1") == ["INV-9"]


def test_decoder_layer_post(rng):  # TF-4
    p = layer_params(rng, 8, 16, decoder=True)
    t, m = rng.normal(size=(3, 2, 8)), rng.normal(size=(3, 7, 8))
    qp, pos = rng.normal(size=(3, 2, 8)), rng.normal(size=(3, 7, 8))
    y = _ln(t + multi_head_attention(t + qp, t + qp, t, scope(p, "self_attn"), 4)[0], p, "norm1")
    y = _ln(y + multi_head_attention(y + qp, m + pos, m, scope(p, "multihead_attn"), 4)[0], p, "norm2")
    y = _ln(y + _ffn(y, p), p, "norm3")
    np.testing.assert_allclose(T.decoder_layer(t, m, p, 4, pos=pos, query_pos=qp), y, rtol=1e-12, atol=1e-12)


def test_decoder_stacking(rng):  # TF-6
    p = stack_params(rng, 8, 16, 3, decoder=True)
    t, m = np.zeros((2, 1, 8)), rng.normal(size=(2, 6, 8))
    qp = rng.normal(size=(1, 8))
    inter = T.decoder(t, m, p, 3, 2, query_pos=qp, return_intermediate=True)
    assert inter.shape == (3, 2, 1, 8)
    out = t
    for i in range(3):
        out = T.decoder_layer(out, m, scope(p, f"layers.{i}"), 2, query_pos=qp)
        np.testing.assert_allclose(inter[i], _ln(out, p, "norm"), rtol=1e-12, atol=1e-12)
    last = T.decoder(t, m, p, 3, 2, query_pos=qp)
    assert last.shape == (1, 2, 1, 8)
    np.testing.assert_allclose(last[0], inter[-1], rtol=1e-13, atol=1e-13)
    no_norm = {k: v for k, v in p.items() if not k.startswith("norm.")}
    np.testing.assert_allclose(T.decoder(t, m, no_norm, 3, 2, query_pos=qp)[0], out, rtol=1e-13, atol=1e-13)
    with pytest.raises(ValueError, match="return_intermediate=True needs"):
        T.decoder(t, m, no_norm, 3, 2, return_intermediate=True)


def test_encoder_final_norm_only_if_present(rng):  # TF-5
    p = stack_params(rng, 8, 16, 2)
    x = rng.normal(size=(4, 8))
    raw = T.encoder(x, {k: v for k, v in p.items() if not k.startswith("norm.")}, 2, 2)
    np.testing.assert_allclose(T.encoder(x, p, 2, 2), _ln(raw, p, "norm"), rtol=1e-13, atol=1e-13)


@given(st.integers(0, 1000), st.integers(1, 3), st.integers(1, 9))
def test_encoder_layer_preserves_shape(seed, b, L):  # TF-7
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(b, L, 8))
    y = T.encoder_layer(x, layer_params(rng, 8, 4), 2)
    assert y.shape == x.shape and np.all(np.isfinite(y))


def test_bad_input(rng):
    p = layer_params(rng, 8, 16, decoder=True)
    with pytest.raises(ValueError, match=r"memory: expected shape \(\.\.\., Lk, 8\), got \(3, 6\)"):
        T.decoder_layer(np.zeros((1, 8)), np.zeros((3, 6)), p, 2)
    with pytest.raises(ValueError, match=r"pos: expected a shape broadcastable to src"):
        T.encoder_layer(np.zeros((4, 8)), p, 2, pos=np.zeros((3, 8)))
    with pytest.raises(ValueError, match="no parameter under prefix 'layers.1'"):
        T.encoder(np.zeros((4, 8)), {f"layers.0.{k}": v for k, v in p.items()}, 2, 2)


@given(st.integers(0, 1000), st.integers(2, 4))
def test_layers_are_batch_invariant(seed, n):  # TF-8: a sequence's output does not depend on the batch
    rng = np.random.default_rng(seed)
    enc, dec = stack_params(rng, 8, 16, 2), stack_params(rng, 8, 16, 2, decoder=True)
    x, pos = rng.normal(size=(n, 6, 8)), rng.normal(size=(6, 8))
    t, qp = np.zeros((n, 1, 8)), rng.normal(size=(1, 8))
    mem = T.encoder(x, enc, 2, 2, pos=pos)
    out = T.decoder(t, mem, dec, 2, 2, pos=pos, query_pos=qp, return_intermediate=True)
    for i in range(n):
        m1 = T.encoder(x[i : i + 1], enc, 2, 2, pos=pos)
        assert np.array_equal(mem[i], m1[0]), i
        o1 = T.decoder(t[i : i + 1], m1, dec, 2, 2, pos=pos, query_pos=qp, return_intermediate=True)
        assert np.array_equal(out[:, i], o1[:, 0]), i
