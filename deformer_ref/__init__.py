"""deformer-ref: the independent float64 NumPy answer key for Deformer (ICCV 2023).

Modules: nn, attention, transformer, posenc, heatmap, rotation, mano, fusion, losses,
discriminator, metrics, params, model, roi, backbone, golden. The written spec (spec/) wins over this code.
"""
__version__ = "0.2.0"

from . import nn, attention, transformer, posenc, heatmap, rotation, mano  # noqa: E402,F401
from . import fusion, losses, discriminator, metrics, params, model  # noqa: E402,F401
from . import roi, backbone  # noqa: E402,F401

COMPONENTS = ["nn", "attention", "transformer", "posenc", "heatmap", "rotation", "mano", "fusion", "losses",
              "discriminator", "metrics", "params", "model", "roi", "backbone"]
