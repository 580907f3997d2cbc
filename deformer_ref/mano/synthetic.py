"""A deterministic synthetic MANO model with MANO's real structure (MANO-4). Not the real hand."""

from __future__ import annotations

import numpy as np

from .model import MANO_PARENTS, NUM_FACES, NUM_JOINTS, NUM_VERTS, MANOModel

# template joints of a right hand, metres (wrist at the origin, fingers along +x, thumb towards -z)
_JOINTS_RIGHT = np.array(
    [
        [0.000, 0.000, 0.000],  # wrist
        [0.088, 0.008, 0.022],
        [0.122, 0.006, 0.026],
        [0.146, 0.004, 0.028],  # index
        [0.092, 0.008, 0.002],
        [0.130, 0.006, 0.002],
        [0.156, 0.004, 0.002],  # middle
        [0.074, 0.004, -0.036],
        [0.098, 0.002, -0.040],
        [0.116, 0.000, -0.042],  # pinky
        [0.084, 0.006, -0.018],
        [0.118, 0.004, -0.020],
        [0.142, 0.002, -0.021],  # ring
        [0.024, -0.004, 0.030],
        [0.046, -0.010, 0.048],
        [0.066, -0.014, 0.060],  # thumb
    ]
)
_CHILD = {0: 4, 1: 2, 2: 3, 4: 5, 5: 6, 7: 8, 8: 9, 10: 11, 11: 12, 13: 14, 14: 15}


def synthetic(side="right", seed=0) -> MANOModel:
    """MANO-4. A hand-shaped MANOModel: 778 vertices on capsules around the 16 bones, 1538 faces,
    the real kintree, smooth skinning weights (rows sum to 1), a sparse J_regressor (10 vertices
    per joint, rows sum to 1), 10 shape / 135 pose blend directions, a 45x45 PCA basis whose
    rows are scaled orthonormal vectors (invertible, not orthonormal) and a hands_mean.
    The left model mirrors the right one in x. Deterministic in (side, seed).
    """
    if not isinstance(side, str) or side not in ("right", "left"):
        raise ValueError(f"side: expected 'right' or 'left', got {side!r:.40}")
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed: expected an int >= 0, got {seed!r:.40}")
    rng = np.random.default_rng(seed)
    J = _JOINTS_RIGHT.copy()
    ends = np.array(
        [J[_CHILD[k]] if k in _CHILD else J[k] + 0.6 * (J[k] - J[MANO_PARENTS[k]]) for k in range(NUM_JOINTS)]
    )
    part = np.arange(NUM_VERTS) % NUM_JOINTS
    t = rng.uniform(0.0, 1.0, NUM_VERTS)
    axis = ends[part] - J[part]
    centre = J[part] + t[:, None] * axis
    radius = np.where(part == 0, 0.025, 0.009)
    d = rng.normal(size=(NUM_VERTS, 3))
    d -= np.sum(d * axis, -1, keepdims=True) / np.sum(axis * axis, -1, keepdims=True) * axis
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    v = centre + radius[:, None] * d

    dist2 = np.sum((v[:, None, :] - 0.5 * (J + ends)[None]) ** 2, -1)
    logits = -dist2 / (2 * 0.012**2)
    logits[np.arange(NUM_VERTS), part] += 2.0
    w = np.exp(logits - logits.max(1, keepdims=True))
    w[w < 1e-4 * w.max(1, keepdims=True)] = 0.0
    w /= w.sum(1, keepdims=True)

    jreg = np.zeros((NUM_JOINTS, NUM_VERTS))
    for k in range(NUM_JOINTS):
        near = np.argsort(np.sum((v - J[k]) ** 2, -1))[:10]
        c = rng.uniform(0.5, 1.5, 10)
        jreg[k, near] = c / c.sum()

    shapedirs = rng.normal(scale=2e-3, size=(NUM_VERTS, 3, 10)) * (1.0 / (1 + np.arange(10)))
    shapedirs += 4e-3 * (v - v.mean(0))[:, :, None] * rng.normal(size=10) / 0.05
    posedirs = rng.normal(scale=1e-3, size=(NUM_VERTS, 3, 135))
    q, _ = np.linalg.qr(rng.normal(size=(45, 45)))
    comps = q.T * rng.uniform(0.3, 1.5, size=(45, 1))
    hands_mean = rng.normal(scale=0.15, size=45)

    i = np.arange(NUM_FACES)
    faces = np.stack([i, i + 1 + (i % 2), i + 2 - (i % 2)], -1) % NUM_VERTS
    if side == "left":
        flip = np.array([-1.0, 1.0, 1.0])
        v = v * flip
        shapedirs = shapedirs * flip[None, :, None]
        faces = faces[:, [0, 2, 1]]
        hands_mean = hands_mean * np.tile([1.0, -1.0, -1.0], 15)
    return MANOModel(
        v_template=v,
        shapedirs=shapedirs,
        posedirs=posedirs,
        J_regressor=jreg,
        weights=w,
        parents=MANO_PARENTS,
        faces=faces.astype(np.int64),
        hands_components=comps,
        hands_mean=hands_mean,
        side=side,
    )
