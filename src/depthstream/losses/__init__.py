"""depthstream.losses: the training signals shared by every objective."""

from depthstream.losses.photometric import photometric_error, ssim_dissimilarity
from depthstream.losses.smoothness import edge_aware_smoothness, image_gradients
from depthstream.losses.supervised import (
    DEPTH_LOSSES,
    masked_berhu,
    masked_l1,
    masked_l2,
    supervised_depth_loss,
)

__all__ = [
    "DEPTH_LOSSES",
    "edge_aware_smoothness",
    "image_gradients",
    "masked_berhu",
    "masked_l1",
    "masked_l2",
    "photometric_error",
    "ssim_dissimilarity",
    "supervised_depth_loss",
]
