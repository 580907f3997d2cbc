"""deformer_ref.adapters.onnx.check_artifact (spec/deploy.md DEPLOY-11): a shipped .onnx file with its
own weights against the oracle run live on the same state_dict and inputs, as a golden Report."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")

from deformer_ref import mano as M
from deformer_ref.adapters import onnx as O
from deformer_ref.adapters import torch as A
from deformer_ref.golden.report.html import render
from deformer_ref.golden.runner.commands import stored_inputs
from tests.crosscheck.test_adapter_torch import build

CASE = "model/tiny_eval_T1_left"  # one left hand, T = 1: the smallest model case


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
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
    return net, (path, state, cfg, mano, inputs)


@pytest.fixture(scope="module")
def shipped(exported):
    return exported[1]


def test_export_leaves_no_hook_on_the_callers_net(exported):
    net, _ = exported
    hooked = [n for n, m in net.named_modules() if m._forward_hooks or m._forward_pre_hooks]
    assert hooked == []


def test_an_absent_side_is_the_only_models_hand(shipped):
    """As model.forward: a single left model, no side -> left hands (not right, which has no model)."""
    path, state, cfg, mano, inputs = shipped
    assert set(mano) == {"left"}
    no_side = {k: v for k, v in inputs.items() if k != "side"}
    for m in (mano, mano["left"]):
        (r,) = O.check_artifact(path, state, cfg, m, no_side).results
        assert r.status == "partial" and all(o.passed for o in r.outputs), r.message


def test_a_dropped_side_fails_when_both_hands_are_possible(shipped):
    """DEPLOY-3: the TorchScript file traced on left hands has no side input; with both MANO models
    it would answer right hands as left ones, so it fails naming the input."""
    path, state, cfg, mano, inputs = shipped
    both = {"right": M.synthetic("right"), "left": mano["left"]}
    (r,) = O.check_artifact(path, state, cfg, both, inputs).results
    assert r.status == "error" and "['side']" in r.message and "DEPLOY-3" in r.message, r.message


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


def test_a_graph_that_ignores_its_inputs_is_refused(shipped, tmp_path):
    """DEPLOY-3 for files: a graph of constants (the oracle's answers for one input baked in, no
    graph input at all) must not pass: rois and roots3d are declared inputs of every artifact."""
    import onnx
    from onnx import helper, numpy_helper

    path, state, cfg, mano, inputs = shipped
    import onnxruntime as ort

    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    feeds = {"rois": inputs["features"].astype(np.float32), "roots3d": inputs["roots3d"].astype(np.float32)}
    names = [o.name for o in sess.get_outputs()]
    got = sess.run(None, {k: v for k, v in feeds.items() if k in {i.name for i in sess.get_inputs()}})
    nodes = [
        helper.make_node("Constant", [], [n], value=numpy_helper.from_array(np.asarray(v), name=f"c{i}"))
        for i, (n, v) in enumerate(zip(names, got))
    ]
    outs = [helper.make_tensor_value_info(n, onnx.TensorProto.FLOAT, list(np.shape(v))) for n, v in zip(names, got)]
    forged = tmp_path / "constant.onnx"
    onnx.save(
        helper.make_model(helper.make_graph(nodes, "constant", [], outs), opset_imports=[helper.make_opsetid("", 18)]),
        forged,
    )
    (r,) = O.check_artifact(forged, state, cfg, mano, inputs).results
    assert r.status == "error" and "['rois', 'roots3d']" in r.message, r.message
