"""roi_align against a second, independent route through torch: F.grid_sample (bilinear,
align_corners=True) on the same sample points, the out-of-range rule applied as a mask
(tests/crosscheck/torch_fpn.py). torchvision itself is not importable next to the CPU torch
here (its wheel's compiled ops need the CUDA build), so its own roi_align is not called."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from deformer_ref.roi import roi_align
from tests.crosscheck.torch_fpn import roi_align_grid_sample

RNG = np.random.default_rng(41)


def _boxes(n, H, W, scale):
    """Random boxes in input coordinates: inside, partly / fully outside, degenerate."""
    lo = np.array([-0.5 * W, -0.5 * H]) / scale
    hi = np.array([1.5 * W, 1.5 * H]) / scale
    a = RNG.uniform(lo, hi, size=(n, 2))
    b = a + RNG.uniform(-0.2, 1.0, size=(n, 1)) * RNG.uniform(0, 1.2 * max(H, W) / scale, size=(n, 2))
    out = np.c_[RNG.integers(0, 2, n), a, b]
    out[:3, 3:] = out[:3, 1:3]  # zero size
    out[3, 1:] = [W / scale + 5, 0, W / scale + 9, 4]  # fully outside on the right
    return out


@pytest.mark.parametrize("aligned", [False, True])
@pytest.mark.parametrize("sampling_ratio", [-1, 1, 2, 3])
@pytest.mark.parametrize("output_size, scale", [((4, 4), 0.25), ((3, 5), 1.0), ((1, 1), 0.5)])
def test_roi_align_vs_grid_sample(aligned, sampling_ratio, output_size, scale):  # ROI-2..6
    feats = RNG.normal(size=(2, 5, 11, 13))
    boxes = _boxes(24, 11, 13, scale)
    got = roi_align(feats, boxes, output_size, scale, sampling_ratio, aligned)
    ref = roi_align_grid_sample(
        torch.tensor(feats), torch.tensor(boxes), output_size, scale, sampling_ratio, aligned
    ).numpy()
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)


def test_paper_scale_crop_vs_grid_sample():  # ROI at the model's settings: P2 of a 512 image, 32x32 out
    feats = RNG.normal(size=(1, 8, 128, 128))
    boxes = np.array([[0, 100.0, 80.0, 356.0, 300.0], [0, -40.0, 400.0, 120.0, 560.0], [0, 500, 500, 530, 530]])
    got = roi_align(feats, boxes, (32, 32), 0.25)
    ref = roi_align_grid_sample(torch.tensor(feats), torch.tensor(boxes), (32, 32), 0.25).numpy()
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)


# ------------------------------------------- the adapter's torch roi_align (PORT-17) against the oracle
from deformer_ref.adapters import torch as A  # noqa: E402
from deformer_ref.golden.cases import (
    registry,  # noqa: E402
    tolerances,  # noqa: E402
)


@pytest.mark.parametrize("compat", [None, "pure_torch"])
@pytest.mark.parametrize("aligned", [False, True])
@pytest.mark.parametrize("sampling_ratio", [-1, 0, 2])
def test_adapter_roi_align_float64_is_the_oracle(compat, aligned, sampling_ratio):  # ROI-2..6, ROI-10
    feats = RNG.normal(size=(2, 4, 11, 13))
    boxes = _boxes(30, 11, 13, 0.5)
    boxes[4, 1:] = [-30.0, -20.0, 60.0, 50.0]  # reaching far outside: the kernels' zero rule vs pure_torch
    ref = roi_align(feats, boxes, (3, 4), 0.5, sampling_ratio, aligned, compat=compat)
    got = A.roi_align(torch.tensor(feats), torch.tensor(boxes), (3, 4), 0.5, sampling_ratio, aligned, compat=compat)
    assert got.dtype == torch.float64
    np.testing.assert_allclose(got.numpy(), ref, rtol=0, atol=1e-13)


def test_adapter_roi_align_list_boxes_nan_and_errors():
    feats = torch.tensor(RNG.normal(size=(2, 3, 8, 9)))
    rows = torch.tensor([[0, 1.0, 1.0, 6.0, 5.0], [1, 2.0, 0.5, 7.5, 7.0], [1, -30.0, -30.0, -20.0, -25.0]])
    as_list = [rows[:1, 1:], rows[1:, 1:]]
    assert torch.equal(A.roi_align(feats, as_list, 2), A.roi_align(feats, rows, 2))
    nan = feats.clone()
    nan[1, :, 0, 0] = float("nan")  # ROI-8: an out-of-range sample reads cell (0, 0) with weight 0
    assert torch.isnan(A.roi_align(nan, rows[2:], 2)).all()
    ref = roi_align(nan.numpy(), rows[2:].numpy(), 2)
    assert np.isnan(ref).all()  # the oracle agrees
    for bad, match in (
        (dict(boxes=rows[:, :4]), "boxes"),
        (dict(boxes=torch.tensor([[0.5, 1, 1, 2, 2.0]])), r"boxes\[:, 0\]"),
        (dict(boxes=torch.tensor([[2.0, 1, 1, 2, 2]])), r"boxes\[:, 0\]"),
        (dict(output_size=(2, 0)), "output_size"),
        (dict(compat="nope"), "compat"),
    ):
        kw = dict(boxes=rows, output_size=2, **{k: v for k, v in bad.items() if k == "compat"})
        kw.update({k: v for k, v in bad.items() if k != "compat"})
        with pytest.raises(ValueError, match=match):
            A.roi_align(feats, kw.pop("boxes"), kw.pop("output_size"), **kw)
    with pytest.raises(TypeError, match="sampling_ratio"):
        A.roi_align(feats, rows, 2, sampling_ratio=1.5)
    with pytest.raises(TypeError, match="features"):
        A.roi_align(feats.numpy(), rows, 2)


def _f32(features, boxes, **kw):
    return A.roi_align(torch.tensor(features, dtype=torch.float32), torch.tensor(boxes, dtype=torch.float32), **kw)


def test_adapter_roi_align_float32_at_paper_scale_within_tolerance():  # SUM-4: a 512-pixel image, P2 128x128
    atol, rtol, _ = tolerances.tolerance("roi/x", "roi", "float32")
    feats = RNG.normal(size=(1, 2, 128, 128))
    x1y1 = RNG.uniform(-40, 420, size=(40, 2))
    boxes = np.c_[np.zeros(40), x1y1, x1y1 + RNG.uniform(60, 300, size=(40, 2))]
    q = (boxes[:, 3:] - boxes[:, 1:3]) * 0.25 / 32
    boxes = boxes[np.all(np.abs(q - np.round(q)) > 1e-3, axis=1)]  # off grid-count boundaries (ROI-11)
    ref = roi_align(feats, boxes, (32, 32), 0.25)
    got = _f32(feats, boxes, output_size=(32, 32), spatial_scale=0.25).double().numpy()
    err = np.abs(got - ref)
    headroom = (err / (atol + rtol * np.abs(ref))).max()
    # float32 coordinates really move the samples (the old 2e-6 atol was too tight), within SUM-4's bound
    assert 2e-6 < err.max() and headroom <= 0.5, (err.max(), headroom)


def test_grid_count_is_the_float32_ceiling_and_the_golden_case_tells():  # ROI-11
    c = registry.get("roi/grid_count_float32_boundary")
    (feats, boxes, size), kw = c.build(np.random.default_rng(c.seed))
    atol, rtol, _ = tolerances.tolerance(c.id, "roi", "float32")
    ref = roi_align(feats, boxes, size, **kw)
    kernel = _f32(feats, boxes, output_size=tuple(size), **kw).double().numpy()
    assert np.all(np.abs(kernel - ref) <= atol + rtol * np.abs(ref))  # torchvision's float32 rule passes
    b32 = boxes.astype(np.float32).astype(np.float64)  # the float32 coordinates, their size taken in float64
    wide = roi_align(feats.astype(np.float32).astype(np.float64), b32, size, **kw)
    assert np.abs(wide[0] - ref[0]).max() > 20 * atol  # grid 3 instead of 2: headroom ~40, refused
    assert np.abs(wide[1] - ref[1]).max() <= atol  # the control row off the boundary agrees


def test_bfloat16_runs_in_float32_and_rounds_back():
    feats = RNG.normal(size=(1, 2, 16, 16))
    boxes = np.array([[0, 3.3, 2.1, 50.7, 60.2]])
    got = A.roi_align(torch.tensor(feats, dtype=torch.bfloat16), torch.tensor(boxes, dtype=torch.float32), 4, 0.25)
    ref = _f32(torch.tensor(feats, dtype=torch.bfloat16).float().numpy(), boxes, output_size=4, spatial_scale=0.25)
    assert got.dtype == torch.bfloat16 and torch.equal(got, ref.to(torch.bfloat16))
