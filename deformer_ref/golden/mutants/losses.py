"""The mutants of losses (spec/losses.md): each a one-bug backend, the float32 self-backend with the
function named in @mutant replaced (the docstring says the bug)."""

import numpy as np

from ._base import mutant


@mutant("losses.joint2d_loss")
def joint2d_mask_on_pred(pred, gt, weight=1.0):
    """Joint2DLoss masking on pred > 0 instead of the official gt > 0."""
    p, g = np.asarray(pred), np.asarray(gt)
    m = p > 0
    return float(weight * np.mean((p[m] - g[m]) ** 2)) if m.any() else 0.0


@mutant("losses.max_mse_weights")
def maxmse_weights_by_max(pred, target):
    """maxMSE weights normalised by the largest error (e / max e) instead of the sum (e / sum e)."""
    e = np.sum((np.asarray(pred) - np.asarray(target)) ** 2, -1)
    m = e.max(-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(m > 0, e / np.where(m > 0, m, 1), 1.0 / e.shape[-1])


@mutant("losses.max_mse")
def maxmse_without_square(pred, target, reduction="mean"):
    """maxMSE without the square: sum_i e_i / N (plain MSE of squared distances)."""
    e = np.sum((np.asarray(pred) - np.asarray(target)) ** 2, -1)
    v = e.mean(-1)
    return float(v.mean()) if reduction == "mean" else v
