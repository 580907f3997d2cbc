"""Hypothesis invariants any backend must satisfy (run by the pytest plugin with --deformer-invariants).

Each takes the backend (the oracle's layout) and runs a hypothesis search; float32-friendly bounds.
"""
from __future__ import annotations

import numpy as np
from hypothesis import given, settings, strategies as st

_SET = settings(max_examples=25, deadline=None, derandomize=True)
seeds = st.integers(0, 2 ** 31 - 1)


def _a(x):
    return np.asarray(x, dtype=np.float64)


def max_mse_bounds(be):
    """LOSS-1: mean_i e_i <= maxMSE <= max_i e_i (so maxMSE >= SSE/N)."""
    @_SET
    @given(seeds, st.integers(1, 40))
    def run(seed, n):
        rng = np.random.default_rng(seed)
        p, t = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
        e = np.sum((p - t) ** 2, -1)
        m = float(be.losses.max_mse(p, t))
        assert e.mean() * (1 - 1e-5) <= m <= e.max() * (1 + 1e-5), (m, e.mean(), e.max())
    run()


def fusion_convex(be):
    """FUSION-4: each fused coordinate lies between the min and max of its candidates."""
    @_SET
    @given(seeds, st.integers(1, 8))
    def run(seed, T):
        rng = np.random.default_rng(seed)
        warped, c = rng.normal(size=(2, T, T, 5)), rng.normal(scale=3, size=(2, T))
        f = _a(be.fusion.fuse(warped, c))
        tol = 1e-5 * (1 + np.abs(warped).max())
        assert np.all(f >= warped.min(axis=-3) - tol) and np.all(f <= warped.max(axis=-3) + tol)
    run()


def rotation_orthonormal(be):
    """ROT-1/7: rotation matrices are orthonormal with det +1."""
    @_SET
    @given(seeds)
    def run(seed):
        rng = np.random.default_rng(seed)
        for R in (_a(be.rotation.axis_angle_to_matrix(rng.normal(size=(8, 3)))),
                  _a(be.rotation.rot6d_to_matrix(rng.normal(size=(8, 6))))):
            np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-5)
            np.testing.assert_allclose(np.linalg.det(R), 1, atol=1e-5)
    run()


def attention_row_stochastic(be):
    """ATTN-3: attention weights are non-negative and sum to 1 over the keys."""
    @_SET
    @given(seeds, st.integers(1, 6), st.integers(1, 9))
    def run(seed, lq, lk):
        rng = np.random.default_rng(seed)
        e = 8
        p = {"in_proj_weight": rng.normal(scale=0.3, size=(3 * e, e)), "in_proj_bias": rng.normal(scale=0.1, size=3 * e),
             "out_proj.weight": rng.normal(scale=0.3, size=(e, e)), "out_proj.bias": rng.normal(scale=0.1, size=e)}
        _, w = be.attention.multi_head_attention(rng.normal(size=(2, lq, e)), rng.normal(size=(2, lk, e)),
                                                 rng.normal(size=(2, lk, e)), p, 2)
        w = _a(w)
        assert np.all(w >= 0)
        np.testing.assert_allclose(w.sum(-1), 1, atol=1e-5)
    run()


def mano_rigid_motion(be):
    """MANO-8: a global rotation and translation move every vertex and joint rigidly."""
    from ..mano import MANOConfig
    from ..rotation import axis_angle_to_matrix
    from .builders import synthetic_model as synth

    @settings(max_examples=10, deadline=None, derandomize=True)
    @given(seeds)
    def run(seed):
        rng = np.random.default_rng(seed)
        model, cfg = synth("right"), MANOConfig()
        fingers, betas, trans = rng.normal(scale=0.5, size=45), rng.normal(size=10), rng.normal(scale=0.1, size=3)
        g = rng.normal(size=3)
        base = be.mano.forward(model, np.concatenate([np.zeros(3), fingers]), betas, None, cfg)
        moved = be.mano.forward(model, np.concatenate([g, fingers]), betas, trans, cfg)
        R = axis_angle_to_matrix(g)
        j0 = _a(base.joints16)[0]
        for a, b in ((base.vertices, moved.vertices), (base.joints, moved.joints)):
            np.testing.assert_allclose(_a(b), (_a(a) - j0) @ R.T + j0 + trans, atol=1e-5)
    run()


INVARIANTS = {f.__name__: f for f in (max_mse_bounds, fusion_convex, rotation_orthonormal, attention_row_stochastic,
                                      mano_rigid_motion)}
