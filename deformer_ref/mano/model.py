"""MANOModel: the validated, immutable container of a MANO hand model (spec/mano.md MANO-1)."""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from .. import _checks as check

NUM_VERTS, NUM_FACES, NUM_JOINTS, NUM_BETAS = 778, 1538, 16, 10
NUM_POSE_FEATURES = 9 * (NUM_JOINTS - 1)  # 135: vec(R_k - I) of the 15 non-root joints (MANO-7)
# MANO kinematic tree: 0 wrist, 1-3 index, 4-6 middle, 7-9 pinky, 10-12 ring, 13-15 thumb
MANO_PARENTS = np.array([-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14], dtype=np.int64)

_FLOAT_SHAPES = {
    "v_template": (NUM_VERTS, 3),
    "shapedirs": (NUM_VERTS, 3, NUM_BETAS),
    "posedirs": (NUM_VERTS, 3, NUM_POSE_FEATURES),
    "J_regressor": (NUM_JOINTS, NUM_VERTS),
    "weights": (NUM_VERTS, NUM_JOINTS),
    "hands_components": (45, 45),
    "hands_mean": (45,),
}


def _frozen(a):
    a = np.array(a, copy=True)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class MANOModel:
    """MANO-1. A MANO model: arrays float64 (faces, parents int64), read-only, validated.

    v_template (778, 3) m; shapedirs (778, 3, 10); posedirs (778, 3, 135); J_regressor dense
    (16, 778); weights (778, 16) rows sum to 1; parents (16,) with -1 for the root and
    parent < child (4294967295 accepted for the root); faces (1538, 3) int64 in [0, 778);
    hands_components (45, 45) rows = PCA components; hands_mean (45,); side "right" | "left".
    """

    v_template: np.ndarray
    shapedirs: np.ndarray
    posedirs: np.ndarray
    J_regressor: np.ndarray
    weights: np.ndarray
    parents: np.ndarray
    faces: np.ndarray
    hands_components: np.ndarray
    hands_mean: np.ndarray
    side: str = "right"

    def __post_init__(self):
        for name, shape in _FLOAT_SHAPES.items():
            arr = check.finite_matrix(getattr(self, name), f"MANOModel.{name}", shape)  # INPUT-1, INPUT-6
            object.__setattr__(self, name, _frozen(arr))
        rows = self.weights.sum(axis=1)
        if np.max(np.abs(rows - 1.0)) > 1e-6:
            i = int(np.argmax(np.abs(rows - 1.0)))
            raise ValueError(f"MANOModel.weights: rows must sum to 1, row {i} sums to {rows[i]!r}")
        parents = check.as_array(self.parents, "MANOModel.parents")
        if (
            parents.shape != (NUM_JOINTS,)
            or not np.issubdtype(parents.dtype, np.integer)
            and not (np.issubdtype(parents.dtype, np.floating) and np.all(parents == np.round(parents)))
        ):
            raise ValueError(
                f"MANOModel.parents: expected shape ({NUM_JOINTS},) integers, got "
                f"{tuple(parents.shape)} {parents.dtype}"
            )
        parents = parents.astype(np.int64)
        parents[parents == 4294967295] = -1
        if parents[0] != -1 or np.any(parents[1:] < 0) or np.any(parents[1:] >= np.arange(1, NUM_JOINTS)):
            raise ValueError(f"MANOModel.parents: expected root -1 and parent < child, got {parents.tolist()}")
        object.__setattr__(self, "parents", _frozen(parents))
        faces = check.as_array(self.faces, "MANOModel.faces")
        if (
            faces.shape != (NUM_FACES, 3)
            or not np.issubdtype(faces.dtype, np.integer)
            and not (np.issubdtype(faces.dtype, np.floating) and np.all(faces == np.round(faces)))
        ):
            raise ValueError(
                f"MANOModel.faces: expected shape ({NUM_FACES}, 3) integers, got {tuple(faces.shape)} {faces.dtype}"
            )
        faces = faces.astype(np.int64)
        if faces.min() < 0 or faces.max() >= NUM_VERTS:
            raise ValueError(
                f"MANOModel.faces: indices must lie in [0, {NUM_VERTS}), got [{faces.min()}, {faces.max()}]"
            )
        object.__setattr__(self, "faces", _frozen(faces))
        check.choice(self.side, "MANOModel.side", {"right", "left"})
        object.__setattr__(self, "side", str(self.side))

    def arrays(self) -> dict:
        """The model's arrays by field name (side excluded)."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name != "side"}
