"""F-score counting d <= th instead of the strict d < th."""

import numpy as np
from scipy.spatial import cKDTree

from ._base import mutate


def f_score(pred_verts, gt_verts, threshold):
    p, g = np.asarray(pred_verts), np.asarray(gt_verts)
    pr = float(np.mean(cKDTree(g).query(p)[0] <= threshold))
    rc = float(np.mean(cKDTree(p).query(g)[0] <= threshold))
    return (0.0 if pr + rc == 0 else 2 * pr * rc / (pr + rc)), pr, rc


BACKEND = mutate(**{"metrics.f_score": f_score})
