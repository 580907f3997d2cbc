"""Invariants of metrics (spec/metrics.md), INV-36..40 in spec/invariants.md."""

from __future__ import annotations

import numpy as np
from hypothesis import assume
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from ._core import invariant
from ._draw import a64, arrays, close, dyadic, floats
from ._ref import rodrigues


def _points(data, n_max=21):
    gt = data.draw(arrays((data.draw(st.integers(4, n_max), label="N"), 3), -1, 1), label="gt")
    sv = np.linalg.svd(gt - gt.mean(0), compute_uv=False)
    assume(sv[2] >= 0.1 * np.sqrt(len(gt)) * 0.3)  # not (nearly) planar: the fit is unique, reflections too
    return gt


def _similarity(data):
    aa = data.draw(arrays((3,), -3, 3), label="rotation aa")
    R = rodrigues(aa)
    if data.draw(st.booleans(), label="reflect"):
        R = R * np.array([-1.0, 1.0, 1.0])  # det -1
    return data.draw(floats(0.3, 3.0), label="scale"), R, data.draw(arrays((3,), -2, 2), label="translation")


@invariant(
    "MET-1",
    "INV-36",
    "procrustes_undoes_similarity_transforms",
    ["metrics.procrustes_align", "metrics.pa_mpjpe"],
    data=st.data(),
)
def _(be, ctx, data):
    """MET-1/2: for pred = s gt R^T + t (R orthogonal, reflections included) procrustes_align(pred, gt) = gt;
    pa_mpjpe(s p R^T + t, gt) = pa_mpjpe(p, gt) for any p (HO3D/DexYCB default); the alignment is a least-
    squares fit, so its squared error never exceeds the unaligned one (with and without reflections)."""
    gt = _points(data)
    s, R, t = _similarity(data)
    close(
        be.metrics.procrustes_align(s * gt @ R.T + t, gt), gt, ctx.tol(2e-5) + 1e-7, what="aligned similarity image"
    )  # + 1e-7: the official +1e-8 on the norms
    p = gt + data.draw(arrays(gt.shape, -0.2, 0.2), label="noise")
    close(
        be.metrics.pa_mpjpe(s * p @ R.T + t, gt),
        be.metrics.pa_mpjpe(p, gt),
        ctx.tol(2e-5) + 1e-7,
        what="pa_mpjpe after a similarity transform of pred",
    )
    sse = float(np.sum((p - gt) ** 2))
    for refl in (True, False):  # least squares over similarities: never worse than the identity
        got = float(np.sum((a64(be.metrics.procrustes_align(p, gt, allow_reflection=refl)) - gt) ** 2))
        assert got <= sse * (1 + ctx.tol(1e-5)) + ctx.tol(1e-7), (
            f"aligned squared error {got} above the unaligned {sse} (allow_reflection={refl})"
        )
    if np.linalg.det(R) > 0:
        close(
            be.metrics.procrustes_align(s * gt @ R.T + t, gt, allow_reflection=False),
            gt,
            ctx.tol(2e-5),
            what="proper similarity with allow_reflection=False",
        )
        close(
            be.metrics.procrustes_align(gt @ R.T + t, gt, scale=False),
            gt,
            ctx.tol(2e-5),
            what="rigid motion with scale=False",
        )


@invariant(
    "MET-2",
    "INV-37",
    "mpjpe_mean_distance_and_invariances",
    ["metrics.mpjpe", "metrics.root_aligned_mpjpe"],
    data=st.data(),
    k=floats(0.1, 10),
)
def _(be, ctx, data, k):
    """MET-2: mpjpe = mean_i |p_i - g_i| per sample, invariant to a common translation, |k|-homogeneous;
    root_aligned_mpjpe ignores separate translations of pred and gt and is the mpjpe of root-relative points."""
    lead = data.draw(st.sampled_from([(), (2,)]), label="batch")
    n = data.draw(st.integers(1, 21), label="N")
    p, g = data.draw(arrays(lead + (n, 3), -1, 1), label="pred"), data.draw(arrays(lead + (n, 3), -1, 1), label="gt")
    t1, t2 = data.draw(arrays((3,), -2, 2), label="t1"), data.draw(arrays((3,), -2, 2), label="t2")
    m = a64(be.metrics.mpjpe(p, g))
    close(m, np.linalg.norm(p - g, axis=-1).mean(-1), ctx.tol(1e-6), rtol=ctx.tol(1e-5), what="mpjpe")
    close(be.metrics.mpjpe(p + t1, g + t1), m, ctx.tol(2e-6), rtol=ctx.tol(1e-5), what="common translation")
    close(be.metrics.mpjpe(k * p, k * g), k * m, ctx.tol(1e-6), rtol=ctx.tol(2e-5), what="scaling")
    root = data.draw(st.integers(0, n - 1), label="root")
    ra = a64(be.metrics.root_aligned_mpjpe(p, g, root=root))
    close(
        be.metrics.root_aligned_mpjpe(p + t1, g + t2, root=root),
        ra,
        ctx.tol(2e-6),
        rtol=ctx.tol(1e-5),
        what="root-aligned after separate translations",
    )
    close(
        ra,
        np.linalg.norm((p - p[..., root : root + 1, :]) - (g - g[..., root : root + 1, :]), axis=-1).mean(-1),
        ctx.tol(2e-6),
        rtol=ctx.tol(1e-5),
        what="root_aligned_mpjpe",
    )


@invariant("MET-3", "INV-38", "pck_curve_and_auc", ["metrics.pck_auc"], data=st.data())
def _(be, ctx, data):
    """MET-3: on exactly representable distances the curve is mean_j mean_s [d <= th] (non-strict; with
    visible: over each keypoint's visible samples, keypoints without any left out), monotone, in [0, 1];
    auc = trapezoid(curve, th) / (th_max - th_min) in [0, 1]; the default thresholds are
    linspace(0, 0.05, 100); a perfect prediction gives 1s."""
    S, J = data.draw(st.integers(1, 4), label="S"), data.draw(st.integers(1, 5), label="J")
    gt = data.draw(dyadic((S, J, 3), k=64, denom=16), label="gt")
    off = data.draw(hnp.arrays(np.int64, (S, J), elements=st.integers(0, 12)), label="offset / 64")
    pred = gt.copy()
    pred[..., 0] += off / 64.0  # distance exactly off / 64
    nth = data.draw(st.integers(2, 12), label="n thresholds")
    th = np.arange(nth) / 64.0  # thresholds on the same grid, distances equal to some of them
    auc, curve = be.metrics.pck_auc(pred, gt, thresholds=th)
    curve = a64(curve)
    d = off / 64.0
    want = np.mean(d[:, :, None] <= th, axis=0).mean(0)
    close(curve, want, ctx.tol(1e-7), what="PCK curve (d <= th)")
    assert np.all(np.diff(curve) >= -ctx.tol(1e-7)), "PCK curve not monotone"
    close(float(auc), np.trapezoid(want, th) / (th[-1] - th[0]), ctx.tol(1e-6), what="AUC")
    vis = data.draw(hnp.arrays(bool, (S, J)), label="visible")
    vis[0, 0] = True
    per_joint = [np.mean(d[vis[:, j], j][:, None] <= th, axis=0) for j in range(J) if vis[:, j].any()]
    auc_v, curve_v = be.metrics.pck_auc(pred, gt, thresholds=th, visible=vis)
    close(curve_v, np.mean(per_joint, 0), ctx.tol(1e-7), what="curve with visible (per-keypoint mean)")
    close(
        float(auc_v), np.trapezoid(np.mean(per_joint, 0), th) / (th[-1] - th[0]), ctx.tol(1e-6), what="AUC with visible"
    )
    assert -ctx.tol(1e-7) <= float(auc) <= 1 + ctx.tol(1e-7), f"AUC {auc} outside [0, 1]"
    d_m = off / 64.0 * 0.0625  # the default thresholds linspace(0, 0.05, 100): distances of 0 .. 0.0117 m
    pm = gt.copy()
    pm[..., 0] += d_m
    auc_d, curve_d = be.metrics.pck_auc(pm, gt)
    th_d = np.linspace(0.0, 0.05, 100)
    want_d = np.mean(d_m[:, :, None] <= th_d, axis=0).mean(0)
    close(curve_d, want_d, ctx.tol(1e-7), what="curve with the default thresholds (distances >= 3e-5 off them)")
    close(float(auc_d), np.trapezoid(want_d, th_d) / 0.05, ctx.tol(1e-6), what="AUC with the default thresholds")
    auc1, curve1 = be.metrics.pck_auc(gt, gt, thresholds=th)
    close([float(auc1)], [1.0], ctx.tol(1e-7), what="AUC of a perfect prediction")
    close(curve1, np.ones(nth), ctx.tol(1e-7), what="curve of a perfect prediction (threshold 0 included)")


@invariant("MET-4", "INV-39", "f_score_strict_threshold", ["metrics.f_score"], data=st.data())
def _(be, ctx, data):
    """MET-4: precision/recall count d < th strictly; F = 2PR/(P+R) in [0, 1]; f(X, X, th > 0) = 1. On points
    of a unit grid shifted by exactly th (<= 1/4) for a subset, plus far extra predictions, precision =
    unshifted / predicted points and recall = unshifted / gt points."""
    n = data.draw(st.integers(1, 10), label="N")
    cells = data.draw(
        st.lists(st.tuples(*[st.integers(-4, 4)] * 3), min_size=n, max_size=n, unique=True), label="grid points"
    )
    gt = np.array(cells, dtype=np.float64)
    th = data.draw(st.sampled_from([0.0625, 0.125, 0.25]), label="threshold")
    shift = np.array(data.draw(st.lists(st.booleans(), min_size=n, max_size=n), label="shifted"))
    pred = gt.copy()
    pred[shift, 0] += th
    extra = data.draw(st.integers(0, 3), label="far predicted points")
    pred = np.concatenate([pred, np.full((extra, 3), 50.0) + np.arange(extra)[:, None]])
    f, pr, rc = map(float, be.metrics.f_score(pred, gt, th))
    hit = float(np.sum(~shift))
    P, R = hit / len(pred), hit / n
    close([pr, rc], [P, R], ctx.tol(1e-7), what="precision (of pred), recall (of gt); points at exactly th miss")
    close(f, 0.0 if P + R == 0 else 2 * P * R / (P + R), ctx.tol(1e-7), what="F")
    close(list(map(float, be.metrics.f_score(gt, gt, th))), [1.0, 1.0, 1.0], ctx.tol(1e-7), what="f(X, X)")


@invariant("MET-5", "INV-40", "accel_error_constant_velocity_and_visibility", ["metrics.accel_error"], data=st.data())
def _(be, ctx, data):
    """MET-5: acceleration error is 0 for pred = gt + a + b t (constant velocity offset), (d, 2d, d) / J
    around a one-frame impulse d on one of J joints (mean over joints of |a_pred - a_gt|); with visible, an
    index t is kept iff frames t, t+1, t+2 are all visible, and invisible frames do not matter."""
    T, J = data.draw(st.integers(3, 8), label="T"), data.draw(st.integers(1, 4), label="J")
    gt = data.draw(arrays((T, J, 3), -1, 1), label="gt")
    a, b = data.draw(arrays((J, 3), -1, 1), label="a"), data.draw(arrays((J, 3), -0.2, 0.2), label="b")
    err = a64(be.metrics.accel_error(gt + a + np.arange(T)[:, None, None] * b, gt))
    close(err, np.zeros(T - 2), ctx.tol(2e-6), what="accel error of a constant-velocity offset")
    t0, j0 = data.draw(st.integers(0, T - 1), label="impulse frame"), data.draw(st.integers(0, J - 1), label="joint")
    delta = data.draw(st.integers(1, 64), label="impulse * 64") / 64.0
    imp = gt.copy()
    imp[t0, j0, 0] += delta
    want = np.zeros(T - 2)
    for k, coef in ((t0 - 2, 1.0), (t0 - 1, 2.0), (t0, 1.0)):  # a_k = x_k - 2 x_{k+1} + x_{k+2}
        if 0 <= k < T - 2:
            want[k] = coef * delta / J
    close(be.metrics.accel_error(imp, gt), want, ctx.tol(2e-6), what="accel error of a one-frame impulse")
    pred = gt + data.draw(arrays((T, J, 3), -0.3, 0.3), label="noise")
    vis = np.array(data.draw(st.lists(st.booleans(), min_size=T, max_size=T), label="visible"))
    full = a64(be.metrics.accel_error(pred, gt))
    keep = vis[:-2] & vis[1:-1] & vis[2:]
    got = a64(be.metrics.accel_error(pred, gt, visible=vis))
    close(got, full[keep], ctx.tol(1e-6), what="accel error with visibility vs kept indices")
    moved = np.where(vis[:, None, None], pred, pred + 5.0)
    close(be.metrics.accel_error(moved, gt, visible=vis), got, ctx.tol(1e-6), what="after changing invisible frames")
