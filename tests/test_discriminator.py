"""discriminator: DISC-1..DISC-5 (loop re-derivations; torch cross-checks in tests/crosscheck)."""

import numpy as np
import pytest

from deformer_ref import discriminator as D
from deformer_ref.golden.cases.builders import discriminator_params as disc_params
from deformer_ref.golden.cases.builders import gru_params


def _sig(x):
    return 1 / (1 + np.exp(-x))


def test_gru_single_step_by_hand(rng):  # DISC-1 gate order r, z, n and b_hn inside r
    p = gru_params(rng, 3, 2, 1, False)
    x, h0 = rng.normal(size=(1, 1, 3)), rng.normal(size=(1, 1, 2))
    W, U, b, c = p["weight_ih_l0"], p["weight_hh_l0"], p["bias_ih_l0"], p["bias_hh_l0"]
    h = h0[0, 0]
    r = _sig(W[0:2] @ x[0, 0] + b[0:2] + U[0:2] @ h + c[0:2])
    z = _sig(W[2:4] @ x[0, 0] + b[2:4] + U[2:4] @ h + c[2:4])
    n = np.tanh(W[4:6] @ x[0, 0] + b[4:6] + r * (U[4:6] @ h + c[4:6]))
    out, hn = D.gru(x, p, 1, h0=h0)
    np.testing.assert_allclose(out[0, 0], (1 - z) * n + z * h, rtol=1e-14)
    np.testing.assert_array_equal(hn[0], out[:, -1])


def test_bidirectional_layout(rng):  # DISC-1: [fwd | bwd], h_n [l0 f, l0 b, l1 f, l1 b]
    p = gru_params(rng, 4, 3, 2, True)
    x = rng.normal(size=(2, 5, 4))
    out, hn = D.gru(x, p, 2, bidirectional=True)
    assert out.shape == (2, 5, 6) and hn.shape == (4, 2, 3)
    np.testing.assert_array_equal(hn[2], out[:, -1, :3])
    np.testing.assert_array_equal(hn[3], out[:, 0, 3:])
    # the backward direction of a reversed sequence is the forward one run on the reversal
    fwd_only = {k.replace("_reverse", ""): v for k, v in p.items() if k.endswith("_l0_reverse")}
    rev, _ = D.gru(x[:, ::-1], fwd_only, 1)
    l0, _ = D.gru(x, {k: v for k, v in p.items() if "_l0" in k}, 1, bidirectional=True)
    np.testing.assert_allclose(l0[:, ::-1, 3:], rev, rtol=1e-13)


def test_attention_pool_weights(oracle_holds):  # DISC-2: stated once, by INV-35
    assert oracle_holds("DISC-2") == ["INV-35"]


@pytest.mark.parametrize("pool", ["attention", "concat", "last"])
def test_motion_discriminator_pools(rng, pool):  # DISC-3/4
    p = disc_params(rng, pool=pool)
    m = rng.normal(size=(2, 7, 46))
    out = D.motion_discriminator(m, p, feature_pool=pool)
    assert out.shape == (2, 1)
    o, _ = D.gru(m, {k[4:]: v for k, v in p.items() if k.startswith("gru.")}, 2)
    feat = {"last": o[:, -1], "concat": np.concatenate([np.maximum(o, 0).mean(1), np.maximum(o, 0).max(1)], -1)}
    if pool != "attention":
        np.testing.assert_allclose(out, feat[pool] @ p["fc.weight"].T + p["fc.bias"], rtol=1e-13)


def test_bad_input(rng):  # DISC-5
    p = disc_params(rng)
    with pytest.raises(ValueError, match=r"weight_ih_l0'\]: expected shape \(48, 45\), got \(48, 46\)"):
        D.motion_discriminator(rng.normal(size=(2, 7, 45)), p)
    with pytest.raises(ValueError, match=r"h0: expected shape \(2, 2, 16\)"):
        D.gru(
            rng.normal(size=(2, 7, 46)),
            {k[4:]: v for k, v in p.items() if k.startswith("gru.")},
            2,
            h0=np.zeros((2, 3, 16)),
        )
    with pytest.raises(ValueError, match="missing parameter 'weight_ih_l2'"):
        D.gru(rng.normal(size=(2, 7, 46)), {k[4:]: v for k, v in p.items() if k.startswith("gru.")}, 3)
