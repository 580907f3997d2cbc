"""Invariants of model (spec/model.md), INV-41..42 in spec/invariants.md."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

from ..cases.builders import synthetic_model
from ._core import invariant
from ._draw import a64, arrays, close, seeds

_DIAG = np.array([1.0, -1.0, -1.0])


def _model_setup(data):
    from ...model import DeformerConfig
    from ...params import init_params

    cfg = DeformerConfig.tiny()
    B, T = 2, data.draw(st.integers(1, 3), label="T")
    feats = data.draw(arrays((B, T, cfg.channels, cfg.roi_res, cfg.roi_res), -2, 2), label="features")
    params = init_params(cfg, seed=data.draw(seeds, label="params seed"))
    mano = {"right": synthetic_model("right"), "left": synthetic_model("left")}
    side = np.repeat(
        np.array(data.draw(st.lists(st.integers(0, 1), min_size=B, max_size=B), label="side"))[:, None], T, axis=1
    )
    roots = data.draw(arrays((B, T, 3), -0.5, 0.5), label="roots3d")
    return cfg, feats, params, mano, side, roots


_MODEL_KEYS = ("joints2d", "verts3d", "joints3d", "mano_shape", "mano_pose", "confidences")


@invariant(
    "MODEL-15", "INV-41", "model_batch_is_one_sequence_at_a_time", ["model.forward"], examples=0.4, data=st.data()
)
def _(be, ctx, data):
    """MODEL-15 (MODEL-2..12): sequences of a batch do not interact: forward on (B, T) equals forward on each sequence
    (its side and roots3d included) for every eval output."""
    cfg, f, p, mano, side, roots = _model_setup(data)
    out = {
        k: a64(v) for k, v in be.model.forward(f, p, cfg, mano, side=side, roots3d=roots).items() if k in _MODEL_KEYS
    }
    for b in range(f.shape[0]):
        one = be.model.forward(f[b : b + 1], p, cfg, mano, side=side[b : b + 1], roots3d=roots[b : b + 1])
        for k, v in out.items():
            # 2e-4: batched and single float32 matmuls sum in different orders and the 6D Gram-Schmidt
            # amplifies that for near-parallel columns; a side or batch-mixing bug moves things by > 1e-2
            close(one[k], v[b : b + 1], ctx.tol(2e-4), what=f"sequence {b}: {k}")


@invariant("MODEL-12", "INV-42", "model_roots3d_translate_the_mesh", ["model.forward"], examples=0.4, data=st.data())
def _(be, ctx, data):
    """MODEL-12 (eval path): verts3d and joints3d get roots3d[:, T//2] added before the coordinate change
    diag(1, -1, -1): shifting roots3d by r shifts them by r[:, T//2] * (1, -1, -1); nothing else moves."""
    cfg, f, p, mano, side, roots = _model_setup(data)
    r = data.draw(arrays(roots.shape, -0.5, 0.5), label="shift")
    a = be.model.forward(f, p, cfg, mano, side=side, roots3d=roots)
    b = be.model.forward(f, p, cfg, mano, side=side, roots3d=roots + r)
    c = f.shape[1] // 2
    for k in ("verts3d", "joints3d"):
        close(b[k], a64(a[k]) + (r[:, c] * _DIAG)[:, None, :], ctx.tol(2e-5), what=f"{k} after shifting roots3d")
    for k in ("joints2d", "mano_shape", "mano_pose", "confidences"):
        close(b[k], a[k], ctx.tol(1e-6), what=f"{k} after shifting roots3d")
