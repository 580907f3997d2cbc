"""Worst-case summation model for the float32 tolerances (spec/tolerances.md, "Running sums").

NumPy sums pairwise (error ~ log2(N) u), BLAS and most accelerator compilers (XLA, many CUDA
reductions) accumulate in running order (error ~ sqrt(N) u typically, N u at worst), so a
tolerance calibrated on NumPy and torch CPU alone can be unfair to a correct running-sum port.
This script:

1. measures the float32 running-sum error as a function of the reduction length N, for terms of
   one sign (sums of squares, softmax denominators, losses) and of mixed signs (dot products),
   against the worst-case bound (N - 1) u sum|x| and the probabilistic one c sqrt(N) u sum|x|
   (u = 2^-24);
2. runs the oracle's own code as a "running-sum float32 backend" on every golden case: every
   array the oracle makes from its inputs is a float32 `Seq32` array whose additive reductions
   (np.sum / .sum / np.mean / .mean, i.e. np.add.reduce) and matrix products (@, np.matmul,
   np.dot) accumulate sequentially in float32 (np.cumsum), every other ufunc computing in
   float32 (float64 constants are demoted); einsum and LAPACK (SVD, det) run as float32 NumPy.
   It prints the headroom per component under the current float32 tolerances, next to the
   pairwise float32 self-backend;
3. prints each component's predicted error at its golden and paper-scale reduction lengths.

Run: `PYTHONPATH=$PWD python benchmarks/summation_model.py [--trials 200]` (about a minute).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import types

import numpy as np

import deformer_ref
from deformer_ref import _checks
from deformer_ref.golden import check
from deformer_ref.golden.cases.tolerances import TOLERANCES

U = 2.0**-24  # float32 unit roundoff


# ---------------------------------------------------------------------------- running sums
def running_sum(x, axis=-1, keepdims=False):
    """float32 sum in running (sequential) order along `axis` (int, tuple or None)."""
    x = np.asarray(x)
    axes = tuple(range(x.ndim)) if axis is None else tuple(a % x.ndim for a in np.atleast_1d(axis))
    moved = np.moveaxis(x, axes, tuple(range(x.ndim - len(axes), x.ndim)))
    flat = moved.reshape(moved.shape[: x.ndim - len(axes)] + (-1,)).astype(np.float32)
    out = (
        np.cumsum(flat, axis=-1, dtype=np.float32)[..., -1] if flat.shape[-1] else np.zeros(flat.shape[:-1], np.float32)
    )
    return np.expand_dims(out, tuple(sorted(axes))) if keepdims else out


def running_matmul(a, b):
    """a (..., M, K) @ b (..., K, N) with float32 products summed over K in running order."""
    a, b = np.asarray(a, np.float32), np.asarray(b, np.float32)
    a2, b2 = (a[None] if a.ndim == 1 else a), (b[:, None] if b.ndim == 1 else b)
    out = running_sum(a2[..., :, :, None] * b2[..., None, :, :], axis=-2)
    if a.ndim == 1:
        out = out[..., 0, :]
    if b.ndim == 1:
        out = out[..., 0]
    return out


def _f32(x):
    x = x.view(np.ndarray) if isinstance(x, Seq32) else x
    if isinstance(x, np.ndarray) and x.dtype == np.float64:
        return x.astype(np.float32)
    if isinstance(x, np.float64):
        return np.float32(x)
    return x


def _wrap(x):
    if isinstance(x, np.ndarray) and x.dtype.kind == "f" and not isinstance(x, Seq32):
        return x.astype(np.float32, copy=False).view(Seq32)
    if isinstance(x, tuple):
        return tuple(_wrap(v) for v in x)
    return x


class Seq32(np.ndarray):
    """float32 array whose sums and matrix products accumulate in running order (see module doc)."""

    def __array_ufunc__(self, ufunc, method, *inputs, **kw):
        args = [_f32(x) for x in inputs]
        out = kw.pop("out", None)
        if ufunc is np.add and method == "reduce" and kw.get("where", True) is True and args[0].dtype.kind == "f":
            res = running_sum(args[0], axis=kw.get("axis", 0), keepdims=kw.get("keepdims", False))
            if kw.get("initial") is not None:
                res = res + np.float32(kw["initial"])
            if kw.get("dtype") is not None and np.dtype(kw["dtype"]).kind == "f":
                res = res.astype(np.float32)
        elif ufunc is np.matmul and method == "__call__" and all(np.asarray(a).dtype.kind == "f" for a in args):
            res = running_matmul(*args)
        else:
            if out is not None:
                kw["out"] = tuple(o.view(np.ndarray) if isinstance(o, Seq32) else o for o in out)
            res = getattr(ufunc, method)(*args, **kw)
            return _wrap(res)
        if out is not None:
            out[0][...] = res
            return out[0]
        return _wrap(np.asarray(res))

    def __array_function__(self, func, types_, args, kwargs):
        if func is np.dot:
            return _wrap(np.asarray(running_matmul(*[_f32(a) for a in args[:2]])))
        # keep (or make) Seq32 operands so the function's inner ufunc calls come back here
        conv = lambda v: (
            [conv(x) for x in v]
            if isinstance(v, list)
            else (tuple(conv(x) for x in v) if isinstance(v, tuple) else _wrap(_f32(v)))
        )
        args, kwargs = conv(args), {k: conv(v) for k, v in kwargs.items()}
        return _wrap(super().__array_function__(func, (Seq32,), args, kwargs))


def _to_plain(v):
    if isinstance(v, np.ndarray):
        return np.array(v.view(np.ndarray) if isinstance(v, Seq32) else v)
    if isinstance(v, (float, np.floating)):
        return float(v)
    if isinstance(v, dict):
        return {k: _to_plain(x) for k, x in v.items()}
    if isinstance(v, tuple) and hasattr(v, "_fields"):
        return type(v)(*[_to_plain(x) for x in v])
    if isinstance(v, (tuple, list)):
        return type(v)(_to_plain(x) for x in v)
    return v


@contextlib.contextmanager
def _seq32_inputs():
    orig = _checks.as_float
    _checks.as_float = lambda x, name: orig(x, name).astype(np.float32).view(Seq32)
    try:
        yield
    finally:
        _checks.as_float = orig


def _call(fn):
    def call(*args, **kwargs):
        with _seq32_inputs(), np.errstate(all="ignore"):
            return _to_plain(fn(*args, **kwargs))

    return call


def running_sum_backend():
    """The oracle's code with Seq32 arrays: a checker backend (namespaces like deformer_ref)."""
    be = types.SimpleNamespace(__name__="running-sum float32 emulation")
    for comp in deformer_ref.COMPONENTS:
        mod, ns = getattr(deformer_ref, comp), types.SimpleNamespace()
        for name in getattr(mod, "__all__", []):
            obj = getattr(mod, name)
            setattr(ns, name, _call(obj) if callable(obj) and not isinstance(obj, type) else obj)
        setattr(be, comp, ns)
    return be


# ------------------------------------------------------------------------------- experiments
def error_vs_length(trials, lengths=(8, 64, 512, 4096, 32768, 262144), seed=0):
    """{(kind, N): (max err / (u scale) in running order, the same for numpy's pairwise float32 sum)};
    scale = the sum (positive terms) or sqrt(sum x^2), the rms size of a mixed-sign sum."""
    rng = np.random.default_rng(seed)
    rows = {}
    for kind in ("positive", "mixed"):
        for n in lengths:
            worst_run = worst_pair = 0.0
            for _ in range(max(3, trials * 512 // n)):
                x = rng.uniform(0, 1, n) if kind == "positive" else rng.normal(size=n)
                x32 = x.astype(np.float32)
                exact = math.fsum(x32.astype(np.float64))
                # output scale: the sum itself (one sign) or its rms size sqrt(sum x^2) (mixed signs)
                scale = U * (exact if kind == "positive" else math.sqrt(float(np.sum(x32.astype(np.float64) ** 2))))
                worst_run = max(worst_run, abs(float(running_sum(x32)) - exact) / scale)
                worst_pair = max(worst_pair, abs(float(np.sum(x32)) - exact) / scale)
            rows[(kind, n)] = (worst_run, worst_pair)
    return rows


# component -> (what reduces, golden length, paper-scale length, kind)
REDUCTIONS = {
    "nn": ("linear: K inputs; layer_norm: E; softmax: row", 16, 1024, "mixed"),
    "attention": ("q.k over d, then weights.v over Lk", 8, 1024, "mixed"),
    "transformer": ("FF width, E, attention over L tokens", 24, 1024, "mixed"),
    "posenc": ("none (elementwise)", 1, 1, "none"),
    "heatmap": ("softmax and expectation over H*W cells", 64, 1024, "positive"),
    "rotation": ("3-term dot products", 3, 3, "mixed"),
    "mano": ("J_regressor over 778 vertices, posedirs over 135, skinning over 16", 778, 778, "mixed"),
    "fusion": ("cumulative motions and softmax over T", 7, 32, "mixed"),
    "losses": ("sums over N points x 3 (x batch)", 540, 2334 * 8, "positive"),
    "discriminator": ("GRU matvec over hidden + input, attention pool over T", 64, 1070, "mixed"),
    "metrics": ("means over N points, Procrustes moments", 778, 778, "positive"),
    "model": ("the longest of the above, compounded (attention over HW = 1024, linear 1024)", 64, 1024, "mixed"),
}


def predicted(n, kind, c=1.0):
    """SUM-1: running-sum error relative to the output scale, c sqrt(N) u (scale = the sum for
    one-sign terms, sqrt(sum x^2) for mixed signs); the worst case is (N - 1) u sum|x|."""
    return 0.0 if kind == "none" else min(c * math.sqrt(n), n - 1.0) * U


# PROPOSED float32 (atol, rtol): c = 2 sqrt(N) u at the paper-scale N of REDUCTIONS, times >= 2.5 for
# the other error sources (spec/tolerances.md SUM-2); None = keep the current entry
PROPOSED = {
    "nn": (1e-5, 1e-5),
    "attention": (1e-5, 2e-5),
    "transformer": (2e-5, 1e-4),
    "heatmap": (2e-6, 1e-5),
    "losses": (1e-6, 4e-5),
    "discriminator": (1e-5, 2e-5),
    "metrics": (1e-6, 1e-5),
}


def paper_scale_cases(seed=0):
    """[(component, what, args, kwargs, function path)] at paper-scale reduction lengths."""
    from deformer_ref.golden.cases.builders import rotmats

    rng = np.random.default_rng(seed)
    fr = lambda: {
        "verts3d": rng.normal(scale=0.05, size=(8, 778, 3)),
        "joints3d": rng.normal(scale=0.05, size=(8, 21, 3)),
        "mano_pose": rotmats(rng, 8 * 16).reshape(8, 16, 3, 3),
        "mano_shape": rng.normal(size=(8, 10)),
    }
    lim = math.sqrt(6 / (1024 + 512))
    q, k, v = rng.normal(size=(8, 1, 32)), rng.normal(size=(8, 1024, 32)), rng.normal(size=(8, 1024, 32))
    return [
        ("losses", "mano_loss mse, B*T = 8, 778 vertices", [fr(), fr()], {"loss_base": "mse"}, "losses.mano_loss"),
        (
            "losses",
            "max_mse over 778 vertices x 8",
            [rng.normal(scale=0.05, size=(8, 778, 3)), rng.normal(scale=0.05, size=(8, 778, 3))],
            {},
            "losses.max_mse",
        ),
        (
            "nn",
            "linear 1024 -> 512",
            [rng.normal(size=(16, 1024)), rng.uniform(-lim, lim, (512, 1024)), rng.uniform(-0.03, 0.03, 512)],
            {},
            "nn.linear",
        ),
        ("attention", "sdpa, 1 query, 1024 keys, d 32", [q, k, v], {}, "attention.scaled_dot_product_attention"),
        (
            "heatmap",
            "soft-argmax over 32 x 32",
            [rng.normal(scale=2.0, size=(2, 21, 32, 32)), 1 + rng.normal(scale=0.3, size=(21, 1))],
            {},
            "heatmap.spatial_soft_argmax",
        ),
    ]


def paper_scale_headroom(be):
    """Headroom of `be` against the float64 oracle on paper_scale_cases, current vs proposed tolerances."""
    from deformer_ref.golden.cases.registry import oracle_function
    from deformer_ref.golden.report import compare
    from deformer_ref.golden.store import codec

    out = []
    for comp, what, args, kwargs, fn in paper_scale_cases():
        path = types.SimpleNamespace(function=fn)
        ref = codec.flatten(oracle_function(path)(*args, **kwargs))
        obj = be
        for part in fn.split("."):
            obj = getattr(obj, part)
        got = obj(*args, **kwargs)
        cur, new = TOLERANCES["float32"][comp][:2], PROPOSED.get(comp, TOLERANCES["float32"][comp][:2])
        hc = max(compare(n, codec.resolve(got, p), a, *cur).headroom for n, p, a in ref)
        hn = max(compare(n, codec.resolve(got, p), a, *new).headroom for n, p, a in ref)
        out.append((comp, what, hc, hn))
    return out


def headroom_by_component(be, only=None):
    rep = check(be, profile="float32", only=only)
    rows = {}
    for r in rep.results:
        if r.status == "skip":
            continue
        comp = r.id.split("/", 1)[0]
        cur = rows.setdefault(comp, [0.0, "", 0, 0])
        cur[2] += 1
        cur[3] += r.status != "pass"
        for o in r.outputs:
            if o.headroom > cur[0]:
                cur[0], cur[1] = o.headroom, f"{r.id}:{o.name}"
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=100)
    ap.add_argument("--only", default=None, help="golden case pattern for part 2")
    a = ap.parse_args(argv)
    print("## 1. float32 sum error / (u scale), worst over trials (running order vs numpy pairwise);")
    print("scale = the sum (positive terms) or sqrt(sum x^2) (mixed signs)\n")
    print("| terms | N | running | pairwise | sqrt(N) | N - 1 |\n|---|---|---|---|---|---|")
    for (kind, n), (run, pair) in error_vs_length(a.trials).items():
        print(f"| {kind} | {n} | {run:.3g} | {pair:.3g} | {math.sqrt(n):.3g} | {n - 1} |")
    print("\n## 2. golden cases, float32 profile: worst headroom per component\n")
    from deformer_ref.golden.runner import float32_backend

    seq, pair = headroom_by_component(running_sum_backend(), a.only), headroom_by_component(float32_backend, a.only)
    print("| component | atol | rtol | running-sum headroom | cases (failed) | at | pairwise self-backend headroom |")
    print("|---|---|---|---|---|---|---|")
    for comp in sorted(seq):
        atol, rtol, _ = TOLERANCES["float32"][comp]
        h, at, n, bad = seq[comp]
        print(f"| {comp} | {atol:g} | {rtol:g} | {h:.3g} | {n} ({bad}) | {at} | {pair.get(comp, [0])[0]:.3g} |")
    print("\n## 3. paper-scale reduction lengths: running-sum headroom, current vs proposed tolerance\n")
    print("| component | case | headroom (current) | headroom (proposed) |\n|---|---|---|---|")
    for comp, what, hc, hn in paper_scale_headroom(running_sum_backend()):
        print(f"| {comp} | {what} | {hc:.3g} | {hn:.3g} |")
    print("\n## 4. predicted running-sum error, c = 2 (the largest c measured in part 1, at N <= 64)\n")
    print("| component | reduction | N golden | N paper | rel. error golden | rel. error paper | worst case (N-1)u |")
    print("|---|---|---|---|---|---|---|")
    for comp, (what, ng, npaper, kind) in REDUCTIONS.items():
        pg, pp = predicted(ng, kind, 2), predicted(npaper, kind, 2)
        print(f"| {comp} | {what} | {ng} | {npaper} | {pg:.2g} | {pp:.2g} | {(npaper - 1) * U:.2g} |")


if __name__ == "__main__":
    main()
