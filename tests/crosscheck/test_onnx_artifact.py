"""deformer_ref.adapters.onnx.check_artifact (spec/deploy.md DEPLOY-11): a shipped .onnx file with its
own weights against the oracle run live on the same state_dict and inputs, as a golden Report."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")

from deformer_ref.adapters import onnx as O
from deformer_ref.adapters import torch as A
from deformer_ref.golden.report.html import render
from deformer_ref.golden.runner.commands import stored_inputs
from tests.crosscheck.test_adapter_torch import build

CASE = "model/tiny_eval_T1_left"  # one left hand, T = 1: the smallest model case


@pytest.fixture(scope="module")
def shipped(tmp_path_factory):
    (feats, params, cfg, mano), kw = stored_inputs(CASE)
    state = {f"honet.module.{k}": v for k, v in params.items()}  # a checkpoint's names
    rng = np.random.default_rng(5)
    inputs = {
        "features": feats,
        "side": np.asarray(kw["side"]),
        "roots3d": rng.normal(scale=0.1, size=feats.shape[:2] + (3,)),
    }
    with A.default_dtype(torch.float32):
        net = build(cfg, mano)
    A.load_state_dict(net, params, torch.float32, allow_missing=("base_net.",))
    path = tmp_path_factory.mktemp("onnx") / "deformer.onnx"
    O.export_artifact(net, path, cfg, inputs, exporter="torchscript")
    return path, state, cfg, mano, inputs


def test_a_shipped_file_passes_against_the_oracle_on_its_own_weights(shipped):
    path, state, cfg, mano, inputs = shipped
    rep = O.check_artifact(path, state, cfg, mano, inputs)
    (r,) = rep.results
    assert r.status == "partial" and r.id == "model/artifact", r.message  # fused_pose6d is never an output
    assert len([o for o in r.outputs if ".intermediates." in o.name]) >= 10 and all(o.passed for o in r.outputs)
    assert "model/artifact" in rep.to_markdown() and "<svg" in render(rep.to_dict())


def test_other_weights_fail_and_the_first_diverging_layer_is_named(shipped):
    path, state, cfg, mano, inputs = shipped
    bad = dict(state)
    k = "honet.module.hand_transformer.encoder.layers.1.linear2.bias"
    bad[k] = bad[k] + 0.05 * (np.arange(bad[k].size) == 0)  # one value (a uniform shift would be normalised away)
    (r,) = O.check_artifact(path, bad, cfg, mano, inputs).results
    assert r.status == "fail" and "spatial_encoder.1" in r.first_failure


def test_the_file_is_refused_before_reading_when_too_large_or_not_a_file(shipped, tmp_path):
    path, state, cfg, mano, inputs = shipped
    with pytest.raises(ValueError, match="exceeds the limit"):
        O.check_artifact(path, state, cfg, mano, inputs, max_bytes=1000)
    with pytest.raises(ValueError, match="not a regular file"):
        O.check_artifact(tmp_path, state, cfg, mano, inputs)
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not a model")
    (r,) = O.check_artifact(junk, state, cfg, mano, inputs).results
    assert r.status == "error" and "cannot load" in r.message
