"""The mutants of roi (spec/roi.md): each a one-bug backend, the float32 self-backend with the
function named in @mutant replaced (the docstring says the bug)."""

from deformer_ref import roi

from ._base import mutant


@mutant("roi.roi_align")
def roi_aligned_flipped(features, boxes, output_size, spatial_scale=1.0, sampling_ratio=-1, aligned=False):
    """ROIAlign with the half-pixel flag inverted (aligned=True where torchvision's default False is asked, and back)."""
    return roi.roi_align(features, boxes, output_size, spatial_scale, sampling_ratio, not aligned)


@mutant("roi.roi_align")
def roi_sampling_ratio_2(features, boxes, output_size, spatial_scale=1.0, sampling_ratio=-1, aligned=False):
    """ROIAlign with the sampling grid fixed at 2 x 2 per bin (a common export default) instead of the
    adaptive ceil(roi_size / output_size) that sampling_ratio=-1 asks for."""
    return roi.roi_align(features, boxes, output_size, spatial_scale, 2, aligned)
