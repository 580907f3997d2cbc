"""attention: ATTN-1..ATTN-7."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from deformer_ref import attention as A
from deformer_ref.golden.cases.builders import mha_params
from deformer_ref.nn import softmax


def test_mha_factorises_into_per_head_attention(oracle_holds):  # ATTN-2: stated once, by INV-8
    assert oracle_holds("ATTN-2") == ["INV-8"]


@given(st.integers(0, 10_000), st.integers(1, 6), st.integers(1, 6))
def test_weights_row_stochastic(seed, lq, lk):  # ATTN-3
    rng = np.random.default_rng(seed)
    out, w = A.multi_head_attention(
        rng.normal(size=(lq, 8)), rng.normal(size=(lk, 8)), rng.normal(size=(lk, 8)), mha_params(rng, 8), 2
    )
    assert out.shape == (lq, 8) and w.shape == (lq, lk)
    assert np.all(w >= 0)
    np.testing.assert_allclose(w.sum(-1), 1, rtol=1e-12)


def test_self_attention_permutation_equivariant(oracle_holds):  # ATTN-6: stated once, by INV-6
    assert oracle_holds("ATTN-6") == ["INV-6"]


@given(st.integers(0, 10_000), st.integers(0, 4))
def test_masking_a_key_equals_removing_it(seed, drop):  # ATTN-4
    rng = np.random.default_rng(seed)
    q, k, v, p = rng.normal(size=(3, 8)), rng.normal(size=(5, 8)), rng.normal(size=(5, 8)), mha_params(rng, 8)
    keep = np.arange(5) != drop
    ref, rw = A.multi_head_attention(q, k[keep], v[keep], p, 2)
    for kw in (
        {"key_padding_mask": ~keep},
        {"attn_mask": np.broadcast_to(~keep, (3, 5))},
        {"attn_mask": np.where(keep, 0.0, -np.inf)[None].repeat(3, 0)},
    ):
        out, w = A.multi_head_attention(q, k, v, p, 2, **kw)
        np.testing.assert_allclose(out, ref, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(w[:, keep], rw, rtol=1e-12, atol=1e-14)
        assert np.all(w[:, drop] == 0)


def test_float_mask_is_added(rng):  # ATTN-4
    q, k = rng.normal(size=(2, 4)), rng.normal(size=(3, 4))
    m = rng.normal(size=(2, 3))
    _, w = A.scaled_dot_product_attention(q, k, k, m)
    np.testing.assert_allclose(w, softmax(q @ k.T / 2.0 + m), rtol=1e-13)


def test_fully_masked_row_is_nan(rng):  # ATTN-5
    q = rng.normal(size=(2, 8))
    out, w = A.multi_head_attention(q, q, q, mha_params(rng, 8), 2, attn_mask=np.array([[True, True], [False, True]]))
    assert np.all(np.isnan(out[0])) and np.all(np.isnan(w[0]))
    assert np.all(np.isfinite(out[1]))


def test_bad_input(rng):  # ATTN-7
    p = mha_params(rng, 8)
    x = rng.normal(size=(2, 8))
    with pytest.raises(ValueError, match=r"E=8 .* not divisible by num_heads=3"):
        A.multi_head_attention(x, x, x, p, 3)
    with pytest.raises(ValueError, match=r"key and value: sequence lengths differ, got \(2, 8\) and \(3, 8\)"):
        A.multi_head_attention(x, x, rng.normal(size=(3, 8)), p, 2)
    with pytest.raises(ValueError, match=r"missing parameter 'out_proj.bias'"):
        A.multi_head_attention(x, x, x, {k: v for k, v in p.items() if k != "out_proj.bias"}, 2)
    with pytest.raises(ValueError, match=r"in_proj_weight'\]: expected shape \(24, 8\)"):
        A.multi_head_attention(x, x, x, dict(p, in_proj_weight=np.zeros((24, 4))), 2)
    with pytest.raises(ValueError, match="key_padding_mask"):
        A.multi_head_attention(x, x, x, p, 2, key_padding_mask=np.zeros(3, bool))
    with pytest.raises(ValueError, match="batch dims"):
        A.multi_head_attention(x[None], x, x, p, 2)


@given(st.integers(0, 10_000), st.integers(2, 5), st.booleans())
def test_mha_is_batch_invariant(seed, n, masked):  # ATTN-8: B=1 vs B=N, bit-identical
    rng = np.random.default_rng(seed)
    p = mha_params(rng, 8)
    q, kv = rng.normal(size=(n, 3, 8)), rng.normal(size=(n, 5, 8))
    kpm = rng.random((n, 5)) < 0.3 if masked else None
    if masked:
        kpm[:, 0] = False  # keep one key per row: no NaN rows
    out, w = A.multi_head_attention(q, kv, kv, p, 2, key_padding_mask=kpm)
    selfo, selfw = A.multi_head_attention(kv, kv, kv, p, 4)
    for i in range(n):
        one = None if kpm is None else kpm[i : i + 1]
        o1, w1 = A.multi_head_attention(q[i : i + 1], kv[i : i + 1], kv[i : i + 1], p, 2, key_padding_mask=one)
        assert np.array_equal(out[i], o1[0]) and np.array_equal(w[i], w1[0]), i
        s1, sw1 = A.multi_head_attention(kv[i], kv[i], kv[i], p, 4)  # and without a batch dim at all
        assert np.array_equal(selfo[i], s1) and np.array_equal(selfw[i], sw1), i


def test_sdpa_is_textbook_and_batch_invariant(rng):  # ATTN-1, ATTN-8
    q, k, v = rng.normal(size=(4, 3, 6, 8)), rng.normal(size=(4, 3, 9, 8)), rng.normal(size=(4, 3, 9, 5))
    m = rng.normal(size=(6, 9))
    out, w = A.scaled_dot_product_attention(q, k, v, m)
    for b in range(4):
        for h in range(3):
            s = q[b, h] @ k[b, h].T / np.sqrt(8) + m
            e = np.exp(s - s.max(-1, keepdims=True))
            ref = e / e.sum(-1, keepdims=True)
            np.testing.assert_allclose(w[b, h], ref, rtol=1e-13, atol=1e-15)
            np.testing.assert_allclose(out[b, h], ref @ v[b, h], rtol=1e-12, atol=1e-13)
            o1, w1 = A.scaled_dot_product_attention(q[b, h], k[b, h], v[b, h], m)
            assert np.array_equal(out[b, h], o1) and np.array_equal(w[b, h], w1)


def test_masks_must_be_bool_or_float(rng):  # ATTN-4: integer masks are refused, as torch refuses them
    p, x = mha_params(rng, 8), rng.normal(size=(2, 3, 8))
    with pytest.raises(TypeError, match=r"key_padding_mask: integer masks are not supported \(dtype int64\)"):
        A.multi_head_attention(x, x, x, p, 2, key_padding_mask=np.zeros((2, 3), np.int64))
    with pytest.raises(TypeError, match=r"attn_mask: integer masks are not supported \(dtype uint8\)"):
        A.multi_head_attention(x, x, x, p, 2, attn_mask=np.zeros((3, 3), np.uint8))
    with pytest.raises(TypeError, match=r"mask: integer masks are not supported"):
        A.scaled_dot_product_attention(x, x, x, np.zeros((3, 3), np.int32))
    # bool and float masks of the right shape are accepted; float32 is read as float64
    out, _ = A.multi_head_attention(x, x, x, p, 2, key_padding_mask=np.zeros((2, 3), np.float32))
    np.testing.assert_array_equal(out, A.multi_head_attention(x, x, x, p, 2)[0])


def test_mask_shapes_are_checked(rng):  # ATTN-7: the error names the mask argument
    p, x = mha_params(rng, 8), rng.normal(size=(2, 3, 8))
    with pytest.raises(ValueError, match=r"attn_mask: expected shape \(3, 3\), got \(3, 4\)"):
        A.multi_head_attention(x, x, x, p, 2, attn_mask=np.zeros((3, 4), bool))
    with pytest.raises(ValueError, match=r"attn_mask: expected shape \(Lq, Lk\) or \(2, 2, 3, 3\)"):
        A.multi_head_attention(x, x, x, p, 2, attn_mask=np.zeros((5, 2, 3, 3), bool))
    with pytest.raises(ValueError, match=r"key_padding_mask: expected shape \(2, 3\), got \(3,\)"):
        A.multi_head_attention(x, x, x, p, 2, key_padding_mask=np.zeros(3, bool))
    with pytest.raises(ValueError, match=r"mask: expected a shape broadcastable to \(\.\.\., 3, 3\), got \(2, 3, 4\)"):
        A.scaled_dot_product_attention(x, x, x, np.zeros((2, 3, 4)))


def test_fused_qk_projection_equals_separate(rng):  # ATTN-1b: query is key -> one GEMM for Q and K
    p, x = mha_params(rng, 16), rng.normal(size=(3, 9, 16))
    fused = A.multi_head_attention(x, x, x, p, 4)
    separate = A.multi_head_attention(x, x.copy(), x, p, 4)  # a copy is not `is`: two GEMMs
    for a, b in zip(fused, separate):
        np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-15)
