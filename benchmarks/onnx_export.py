"""Time the ONNX deploy check per golden case (spec/deploy.md DEPLOY-12): export (in memory), session
creation, one onnxruntime run, and the whole backend call (export, two runs, the two torch runs of
DEPLOY-4), for both exporters, against the oracle's own time on the case. The model cases use the
cross-checks' official-layout torch net (tests/crosscheck/official_layout.py) with the
branch-free mano_transform (PORT-25).
Run: python benchmarks/onnx_export.py [CASE_GLOB ...]   (default: a few of each component)
"""

import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _timing import best

from deformer_ref import golden
from deformer_ref.golden.cases import registry
from deformer_ref.golden.runner.commands import stored_inputs

DEFAULT = [
    "nn/layer_norm",
    "attention/mha_self",
    "transformer/encoder_layer_post_norm",
    "transformer/decoder_return_intermediate",
    "discriminator/gru_2_layers",
    "roi/adaptive_grid_model_settings",
    "model/tiny_eval_T1_left",
    "model/tiny_eval_intermediates",
]


def _timed(route, clock):
    for name in ("export", "session", "run"):
        fn = getattr(route, name)

        def wrapped(*a, _fn=fn, _name=name, **k):
            t = time.perf_counter()
            try:
                return _fn(*a, **k)
            finally:
                clock.setdefault(_name, []).append(time.perf_counter() - t)

        setattr(route, name, wrapped)


def main(patterns):
    from deformer_ref.adapters import onnx as O
    from tests.crosscheck import official_layout as T

    T.DynamicFusionModule.mano_transform = O.branch_free_mano_transform
    ids = [c.id for p in patterns for c in registry.select(p)]
    print(
        f"{'case':44s} {'exporter':11s} {'export s':>9s} {'session s':>9s} {'run ms':>8s} {'call s':>7s} "
        f"{'oracle ms':>9s} {'call/oracle':>11s} status"
    )
    for cid in ids:
        case = registry.get(cid)
        args, kw = stored_inputs(cid)
        fn = registry.oracle_function(case)
        oracle = best(lambda: fn(*args, **kw), 3)
        for exporter in ("torchscript", "dynamo"):
            be = O.export_backend(T.build, exporter=exporter)
            clock = {}
            _timed(be.route, clock)
            t = time.perf_counter()
            (r,) = golden.check(be, only=cid).results
            call = time.perf_counter() - t
            ex, se = sum(clock.get("export", [0])), sum(clock.get("session", [0]))
            run = min(clock.get("run", [float("nan")]))
            print(
                f"{cid:44s} {exporter:11s} {ex:9.2f} {se:9.2f} {run * 1e3:8.2f} {call:7.2f} {oracle * 1e3:9.2f} "
                f"{call / oracle:11.0f} {r.status}"
            )


if __name__ == "__main__":
    main(sys.argv[1:] or DEFAULT)
