"""ROIAlign with the half-pixel flag inverted (aligned=True where torchvision's default False is asked, and back)."""

from deformer_ref import roi

from ._base import mutate


def roi_align(features, boxes, output_size, spatial_scale=1.0, sampling_ratio=-1, aligned=False):
    return roi.roi_align(features, boxes, output_size, spatial_scale, sampling_ratio, not aligned)


BACKEND = mutate(**{"roi.roi_align": roi_align})
