"""deformer-ref: the independent float64 NumPy answer key for Deformer (ICCV 2023).

Modules: nn, attention, transformer, posenc, heatmap, rotation, mano, fusion, losses,
discriminator, metrics, params, model, roi, backbone, golden. The written spec (spec/) wins over this code.
"""

__version__ = "0.2.0"

from . import (  # noqa: F401  # noqa: E402,F401  # noqa: E402,F401
    attention,
    backbone,
    discriminator,
    fusion,
    heatmap,
    losses,
    mano,
    metrics,
    model,
    nn,
    params,
    posenc,
    roi,
    rotation,
    transformer,
)

COMPONENTS = [
    "nn",
    "attention",
    "transformer",
    "posenc",
    "heatmap",
    "rotation",
    "mano",
    "fusion",
    "losses",
    "discriminator",
    "metrics",
    "params",
    "model",
    "roi",
    "backbone",
]
