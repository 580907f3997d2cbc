"""Accuracy audit: the oracle on golden inputs against mpmath at 50 digits (relative error <= 1e-12,
normwise: max |oracle - exact| / max |exact|, and elementwise where the values are O(1))."""

import mpmath as mp
import numpy as np
import pytest

from deformer_ref import attention, fusion, losses, nn, rotation
from deformer_ref.discriminator import gru
from deformer_ref.golden.runner.commands import stored_inputs

mp.mp.dps = 50


def _inputs(case_id):
    return stored_inputs(case_id)


def _rel(ours, exact):
    exact = np.array([[float(v) for v in row] for row in np.atleast_2d(exact)], dtype=np.float64).reshape(
        np.shape(ours)
    )
    return np.max(np.abs(ours - exact)) / np.max(np.abs(exact))


def _mpsoftmax(row):
    m = max(row)
    e = [mp.e ** (mp.mpf(x) - m) for x in row]
    s = mp.fsum(e)
    return [x / s for x in e]


def test_softmax():
    (x,), kw = _inputs("nn/softmax_large_logits")
    ours = nn.softmax(x, **kw).reshape(-1, x.shape[-1])
    exact = [_mpsoftmax([mp.mpf(v) for v in row]) for row in x.reshape(-1, x.shape[-1])]
    assert _rel(ours, exact) <= 1e-12


def test_layer_norm():
    (x, w, b), _ = _inputs("nn/layer_norm")
    ours = nn.layer_norm(x, w, b).reshape(-1, x.shape[-1])
    exact = []
    for row in x.reshape(-1, x.shape[-1]):
        r = [mp.mpf(v) for v in row]
        mu = mp.fsum(r) / len(r)
        var = mp.fsum((v - mu) ** 2 for v in r) / len(r)
        exact.append([(v - mu) / mp.sqrt(var + mp.mpf(1e-5)) * mp.mpf(wi) + mp.mpf(bi) for v, wi, bi in zip(r, w, b)])
    assert _rel(ours, exact) <= 1e-12


def test_attention():
    (q, k, v), _ = _inputs("attention/sdpa_no_mask")
    ours, _ = attention.scaled_dot_product_attention(q, k, v)
    q, k, v, ours = q[0, 0], k[0, 0], v[0, 0], ours[0, 0]
    d = q.shape[-1]
    exact = []
    for qi in q:
        s = [mp.fsum(mp.mpf(a) * mp.mpf(b) for a, b in zip(qi, kj)) / mp.sqrt(d) for kj in k]
        w = _mpsoftmax(s)
        exact.append([mp.fsum(wj * mp.mpf(vj[c]) for wj, vj in zip(w, v)) for c in range(v.shape[1])])
    assert _rel(ours, exact) <= 1e-12


def _mp_rodrigues(r):
    r = [mp.mpf(x) for x in r]
    t = mp.sqrt(mp.fsum(x * x for x in r))
    if t == 0:
        return mp.eye(3)
    k = [x / t for x in r]
    K = mp.matrix([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return mp.eye(3) + mp.sin(t) * K + (1 - mp.cos(t)) * K * K


@pytest.mark.parametrize(
    "case",
    [
        "rotation/axis_angle_to_matrix_random",
        "rotation/axis_angle_to_matrix_near_zero",
        "rotation/axis_angle_to_matrix_near_pi",
    ],
)
def test_rodrigues(case):
    (aa,), _ = _inputs(case)
    aa = aa.reshape(-1, 3)
    ours = rotation.axis_angle_to_matrix(aa)
    for r, R in zip(aa, ours):
        E = _mp_rodrigues(r)
        err = max(abs(mp.mpf(R[i, j]) - E[i, j]) for i in range(3) for j in range(3))
        assert err <= 1e-12 * 1  # |R| = 1
        # off-diagonal entries of tiny rotations are relatively accurate too
        if 0 < np.linalg.norm(r) < 1e-3:
            assert abs(mp.mpf(R[1, 0]) - E[1, 0]) <= 1e-12 * abs(E[1, 0])


def test_rot6d():
    (x,), _ = _inputs("rotation/rot6d_to_matrix_random")
    x = x.reshape(-1, 6)[:8]
    ours = rotation.rot6d_to_matrix(x)
    for xi, R in zip(x, ours):
        a1, a2 = [mp.mpf(v) for v in xi[:3]], [mp.mpf(v) for v in xi[3:]]
        n1 = mp.sqrt(mp.fsum(v * v for v in a1))
        b1 = [v / n1 for v in a1]
        dot = mp.fsum(p * q for p, q in zip(b1, a2))
        u = [q - dot * p for p, q in zip(b1, a2)]
        n2 = mp.sqrt(mp.fsum(v * v for v in u))
        b2 = [v / n2 for v in u]
        b3 = [b1[1] * b2[2] - b1[2] * b2[1], b1[2] * b2[0] - b1[0] * b2[2], b1[0] * b2[1] - b1[1] * b2[0]]
        for c, b in enumerate((b1, b2, b3)):
            for i in range(3):
                assert abs(mp.mpf(R[i, c]) - b[i]) <= 1e-12


def test_max_mse():
    (p, t), kw = _inputs("losses/max_mse_none_with_zero_error")
    ours = losses.max_mse(p, t, **kw)
    for s in range(p.shape[0]):
        e = [mp.fsum((mp.mpf(a) - mp.mpf(b)) ** 2 for a, b in zip(pi, ti)) for pi, ti in zip(p[s], t[s])]
        tot = mp.fsum(e)
        exact = mp.fsum(x * x for x in e) / tot if tot else mp.mpf(0)
        assert abs(mp.mpf(ours[s]) - exact) <= 1e-12 * abs(exact)


def test_fusion_center():
    (theta, d_fw, d_bw, conf), _ = _inputs("fusion/fuse_center_T7")
    ours = fusion.fuse_center(theta, d_fw, d_bw, conf)
    T, c = theta.shape[1], theta.shape[1] // 2
    for b in range(theta.shape[0]):
        w = _mpsoftmax([mp.mpf(x) for x in conf[b]])
        for dim in range(0, theta.shape[2], 7):
            cands = []
            for i in range(T):
                if i < c:
                    m = mp.fsum(mp.mpf(d_fw[b, k, dim]) for k in range(i, c))
                elif i > c:
                    m = mp.fsum(mp.mpf(d_bw[b, k, dim]) for k in range(c + 1, i + 1))
                else:
                    m = 0
                cands.append(mp.mpf(theta[b, i, dim]) + m)
            exact = mp.fsum(wi * ci for wi, ci in zip(w, cands))
            assert abs(mp.mpf(ours[b, dim]) - exact) <= 1e-12 * max(1, abs(exact))


def test_one_gru_step():
    (x, p, L), kw = _inputs("discriminator/gru_2_layers")
    x1 = x[:, :1]
    ours, _ = gru(x1, p, 1)
    H = p["weight_hh_l0"].shape[1]
    W, b, c = p["weight_ih_l0"], p["bias_ih_l0"], p["bias_hh_l0"]
    sig = lambda z: 1 / (1 + mp.e ** (-z))
    for n in range(x.shape[0]):
        gi = [
            mp.fsum(mp.mpf(W[r, j]) * mp.mpf(x1[n, 0, j]) for j in range(W.shape[1])) + mp.mpf(b[r])
            for r in range(3 * H)
        ]
        for h in range(H):  # h0 = 0, so W_hh h = 0 and only the biases remain
            r = sig(gi[h] + mp.mpf(c[h]))
            z = sig(gi[H + h] + mp.mpf(c[H + h]))
            nn_ = mp.tanh(gi[2 * H + h] + r * mp.mpf(c[2 * H + h]))
            exact = (1 - z) * nn_
            assert abs(mp.mpf(ours[n, 0, h]) - exact) <= 1e-12 * max(abs(exact), mp.mpf("1e-3"))
