"""MANO hand model: container, safe loader, synthetic model, forward pass and conventions.

Spec: spec/mano.md (MANO-1 .. MANO-23).
"""

from .io import MANOLoadError, load, save_npz
from .lbs import MANOPTH21_FROM_MANO, PRESETS, TIPS, MANOConfig, MANOOutput, forward, mirror_pose, pca_coefficients
from .model import MANO_PARENTS, MANOModel
from .synthetic import synthetic

__all__ = [
    "MANOModel",
    "load",
    "save_npz",
    "synthetic",
    "forward",
    "MANOConfig",
    "MANOOutput",
    "PRESETS",
    "TIPS",
    "MANOPTH21_FROM_MANO",
    "pca_coefficients",
    "mirror_pose",
    "MANOLoadError",
    "MANO_PARENTS",
]
