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
