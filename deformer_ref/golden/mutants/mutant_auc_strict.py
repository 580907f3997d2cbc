"""PCK counting d < th instead of EvalUtil's d <= th."""

import numpy as np

from ._base import mutate


def pck_auc(pred, gt, thresholds=None, visible=None):
    th = np.linspace(0, 0.05, 100) if thresholds is None else np.asarray(thresholds)
    d = np.linalg.norm(np.asarray(pred) - np.asarray(gt), axis=-1)
    pck = np.mean(d[:, :, None] < th, axis=0)  # (J, n)
    auc = np.trapezoid(pck, th, axis=-1) / np.trapezoid(np.ones_like(th), th)
    return float(auc.mean()), pck.mean(0)


BACKEND = mutate(**{"metrics.pck_auc": pck_auc})
