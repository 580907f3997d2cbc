"""ROIAlign with the sampling grid fixed at 2 x 2 per bin (a common export default) instead of the
adaptive ceil(roi_size / output_size) that sampling_ratio=-1 asks for."""

from deformer_ref import roi

from ._base import mutate


def roi_align(features, boxes, output_size, spatial_scale=1.0, sampling_ratio=-1, aligned=False):
    return roi.roi_align(features, boxes, output_size, spatial_scale, 2, aligned)


BACKEND = mutate(**{"roi.roi_align": roi_align})
