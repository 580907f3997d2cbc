"""The motion discriminator (VIBE's, as Deformer uses it): torch-layout GRU, attention pooling, fc.

Spec: spec/discriminator.md (DISC-1 .. DISC-5).
"""

from __future__ import annotations

import numpy as np

from . import _checks as C
from .nn import linear, relu, scope, softmax

__all__ = ["gru", "attention_pool", "motion_discriminator"]


def _sigmoid(x):  # 1 / (1 + exp(-x)), evaluated so that neither branch overflows
    e = np.exp(-np.abs(x))
    return np.where(x >= 0, 1.0 / (1.0 + e), e / (1.0 + e))


def _gru_direction(xw, w_hh, b_hh, h, reverse):
    """One GRU direction over time. xw (B, T, 3H) = x W_ih^T + b_ih, h (B, H) -> (B, T, H), h_T."""
    H = h.shape[-1]
    T = xw.shape[1]
    out = np.empty(xw.shape[:2] + (H,))
    for t in range(T - 1, -1, -1) if reverse else range(T):
        hw = h @ w_hh.T + b_hh
        r = _sigmoid(xw[:, t, :H] + hw[:, :H])
        z = _sigmoid(xw[:, t, H : 2 * H] + hw[:, H : 2 * H])
        n = np.tanh(xw[:, t, 2 * H :] + r * hw[:, 2 * H :])  # b_hn inside the r product
        h = (1.0 - z) * n + z * h
        out[:, t] = h
    return out, h


def gru(x, params, num_layers, *, bidirectional=False, h0=None):
    """DISC-1. torch.nn.GRU (batch-first view). x (B, T, I) -> (outputs (B, T, dirs*H), h_n (L*dirs, B, H)).

    params: weight_ih_l{k}[_reverse] (3H, I or dirs*H), weight_hh_l{k} (3H, H), bias_ih_l{k},
    bias_hh_l{k} (3H,), gate rows [r | z | n]. r = s(W_ir x + b_ir + W_hr h + b_hr),
    z likewise, n = tanh(W_in x + b_in + r (W_hn h + b_hn)), h' = (1 - z) n + z h.
    Layer k >= 1 reads [forward | backward] outputs of layer k - 1. h0 defaults to zeros.
    """
    x = C.as_float(x, "x")
    if x.ndim != 3:
        raise ValueError(f"x: expected shape (B, T, I), got {tuple(x.shape)}")
    C.nonempty(x, "x", (0, 1, 2))
    num_layers = C.positive_int(num_layers, "num_layers")
    dirs = 2 if C.real_bool(bidirectional, "bidirectional") else 1
    w_hh0 = C.param(params, "weight_hh_l0")
    if w_hh0.ndim != 2 or w_hh0.shape[0] != 3 * w_hh0.shape[1] or w_hh0.shape[1] == 0:
        raise ValueError(f"params['weight_hh_l0']: expected shape (3H, H), got {tuple(w_hh0.shape)}")
    H = w_hh0.shape[-1]
    B = x.shape[0]
    if h0 is None:
        h0 = np.zeros((num_layers * dirs, B, H))
    h0 = C.exact(C.as_float(h0, "h0"), "h0", (num_layers * dirs, B, H))
    inp, h_n = x, []
    for k in range(num_layers):
        outs = []
        for d in range(dirs):
            sfx = f"_l{k}" + ("_reverse" if d else "")
            w_ih = C.param(params, "weight_ih" + sfx, (3 * H, inp.shape[-1]))
            w_hh = C.param(params, "weight_hh" + sfx, (3 * H, H))
            b_ih = C.param(params, "bias_ih" + sfx, (3 * H,))
            b_hh = C.param(params, "bias_hh" + sfx, (3 * H,))
            o, h = _gru_direction(linear(inp, w_ih, b_ih), w_hh, b_hh, h0[k * dirs + d], reverse=bool(d))
            outs.append(o)
            h_n.append(h)
        inp = np.concatenate(outs, axis=-1)
    return inp, np.stack(h_n)


def attention_pool(h, params, num_layers):
    """DISC-2. VIBE SelfAttention. h (B, T, F) -> (pooled (B, F), weights (B, T)).

    s = tanh(linear_{L-1}(... tanh(linear_0(h)))) with params attention.{3i}.weight/bias (Linear,
    Tanh, Dropout per layer, tanh after the last one too), the last layer mapping to 1;
    weights = softmax over T; pooled = sum_t weights_t h_t.
    """
    h = C.as_float(h, "h")
    if h.ndim != 3:
        raise ValueError(f"h: expected shape (B, T, F), got {tuple(h.shape)}")
    C.nonempty(h, "h", (0, 1, 2))
    s = h
    for i in range(C.positive_int(num_layers, "num_layers")):
        s = np.tanh(linear(s, C.param(params, f"attention.{3 * i}.weight"), C.param(params, f"attention.{3 * i}.bias")))
    if s.shape[-1] != 1:
        raise ValueError(f"params: the last attention layer must map to 1 score, got {s.shape[-1]}")
    w = softmax(s[..., 0], axis=-1)
    return np.einsum("bt,btf->bf", w, h), w


def motion_discriminator(
    motion, params, *, num_layers=2, bidirectional=False, feature_pool="attention", attention_layers=3
):
    """DISC-3/4. motion (B, T, 46) = [mano_side, axis-angle of joints 1..15] -> scores (B, out), no sigmoid.

    GRU (gru.*), then feature_pool "attention" (attention.*, fc on the pooled feature), "concat"
    (fc on [mean_t relu(o), max_t relu(o)]) or "last" (fc on the last time step).
    """
    motion = C.as_float(motion, "motion")
    if motion.ndim != 3:
        raise ValueError(f"motion: expected shape (B, T, 46), got {tuple(motion.shape)}")
    C.nonempty(motion, "motion", (0, 1, 2))
    attention_layers = C.positive_int(attention_layers, "attention_layers")
    C.choice(feature_pool, "feature_pool", {"attention", "concat", "last"})
    out, _ = gru(motion, scope(params, "gru"), num_layers, bidirectional=bidirectional)
    if feature_pool == "attention":
        feat, _ = attention_pool(out, scope(params, "attention"), attention_layers)
    elif feature_pool == "concat":
        o = relu(out)
        feat = np.concatenate([o.mean(axis=1), o.max(axis=1)], axis=-1)
    else:
        feat = out[:, -1]
    return linear(feat, C.param(params, "fc.weight"), C.param(params, "fc.bias"))
