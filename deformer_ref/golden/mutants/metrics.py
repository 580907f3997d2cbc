"""PCK pooled over all visible (sample, keypoint) pairs instead of EvalUtil's per-keypoint mean."""

import numpy as np

from ._base import mutate


def pck_auc(pred, gt, thresholds=None, visible=None):
    th = np.linspace(0, 0.05, 100) if thresholds is None else np.asarray(thresholds)
    d = np.linalg.norm(np.asarray(pred) - np.asarray(gt), axis=-1)
    vis = np.ones(d.shape, bool) if visible is None else np.asarray(visible, bool)
    curve = np.mean(d[vis][:, None] <= th, axis=0)
    return float(np.trapezoid(curve, th) / (th[-1] - th[0])), curve


BACKEND = mutate(**{"metrics.pck_auc": pck_auc})
