"""GRU with b_hn added outside the r product: n = tanh(W_in x + b_in + r W_hn h + b_hn)."""

import numpy as np
from scipy.special import expit

from ._base import mutate


def gru(x, params, num_layers, *, bidirectional=False, h0=None):
    x = np.asarray(x)
    dirs = 2 if bidirectional else 1
    H = params["weight_hh_l0"].shape[1]
    h0 = np.zeros((num_layers * dirs, x.shape[0], H), x.dtype) if h0 is None else h0
    inp, hn = x, []
    for k in range(num_layers):
        outs = []
        for d in range(dirs):
            s = f"_l{k}" + ("_reverse" if d else "")
            wi, wh, bi, bh = (params[p + s] for p in ("weight_ih", "weight_hh", "bias_ih", "bias_hh"))
            h, o = h0[k * dirs + d], np.empty(inp.shape[:2] + (H,), x.dtype)
            for t in range(inp.shape[1] - 1, -1, -1) if d else range(inp.shape[1]):
                gi, gh = inp[:, t] @ wi.T + bi, h @ wh.T
                r = expit(gi[:, :H] + gh[:, :H] + bh[:H])
                z = expit(gi[:, H : 2 * H] + gh[:, H : 2 * H] + bh[H : 2 * H])
                n = np.tanh(gi[:, 2 * H :] + r * gh[:, 2 * H :] + bh[2 * H :])
                h = (1 - z) * n + z * h
                o[:, t] = h
            outs.append(o)
            hn.append(h)
        inp = np.concatenate(outs, -1)
    return inp, np.stack(hn)


BACKEND = mutate(**{"discriminator.gru": gru})
