"""deformer_ref.adapters.onnx on the component cases (spec/deploy.md DEPLOY-1, DEPLOY-9): each case's
module exported in memory and run in onnxruntime must pass the float32 tolerances of the store, and
the RoiAlign node passes only with torchvision's arguments mapped as DEPLOY-9 says."""

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")

from deformer_ref import golden
from deformer_ref import roi as R
from deformer_ref.adapters import onnx as O
from deformer_ref.golden.runner.commands import stored_inputs

TS = O.export_backend(None, exporter="torchscript")

CASES = [
    "nn/layer_norm_small_variance",
    "nn/softmax_large_logits",
    "nn/mlp_detr_3_layers",
    "attention/mha_bool_and_float_masks",
    "attention/mha_fully_masked_row_nan",
    "transformer/encoder_layer_pre_norm_padding",
    "transformer/decoder_return_intermediate",
    "discriminator/gru_bidirectional_h0",
]


@pytest.mark.parametrize("case", CASES)
def test_component_case_passes_through_the_torchscript_export(case):
    (r,) = golden.check(TS, profile="float32", only=case).results
    assert r.status == "pass", r.message
    assert r.worst.headroom < 0.5  # float32 rounding only; the store's tolerance is not nearly used


def test_a_component_passes_through_the_dynamo_export_too():
    be = O.export_backend(None, exporter="dynamo", optimization="disable")
    (r,) = golden.check(be, profile="float32", only="nn/mlp_detr_3_layers").results
    assert r.status == "pass", r.message


def test_every_roi_case_passes_as_the_roialign_node():
    rep = golden.check(TS, profile="float32", only="roi/*")
    assert len(rep.results) >= 9 and all(r.status == "pass" for r in rep.results), rep.to_markdown()


def test_the_roialign_mapping_matters():
    """aligned True <-> half_pixel, False <-> output_half_pixel: swapped, the aligned case fails."""
    args, kw = stored_inputs("roi/aligned_half_pixel")
    kw = dict(kw)
    assert kw.get("aligned") is True
    want = R.roi_align(*args, **kw)
    got = TS.roi.roi_align(*args, **kw)
    np.testing.assert_allclose(got, want, atol=1e-5)
    swapped = TS.roi.roi_align(*args, **dict(kw, aligned=False))
    assert np.abs(swapped - want).max() > 1e-2


def test_aligned_needs_opset_16():
    be = O.export_backend(None, exporter="torchscript", opset=13)
    rep = golden.check(be, profile="float32", only="roi/*")
    res = {r.id: r for r in rep.results}
    assert res["roi/aligned_half_pixel"].status == "skip" and "RoiAlign-16" in res["roi/aligned_half_pixel"].message
    assert res["roi/adaptive_grid_model_settings"].status == "pass"  # aligned=False is RoiAlign-10's rule
