"""F-score returning (f, recall, precision): HO3D's eval script names the two fractions the other way round."""

from deformer_ref import metrics

from ._base import mutate


def f_score(pred_verts, gt_verts, threshold):
    f, p, r = metrics.f_score(pred_verts, gt_verts, threshold)
    return f, r, p


BACKEND = mutate(**{"metrics.f_score": f_score})
