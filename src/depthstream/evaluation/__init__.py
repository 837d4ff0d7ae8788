"""depthstream.evaluation: depth metrics (Eigen protocol), NCC, trajectory errors, and the runners."""

from depthstream.evaluation.metrics import (
    METRIC_NAMES,
    DisparityAccumulator,
    MetricsAccumulator,
    NoValidDepthError,
    compute_depth_metrics,
    compute_errors,
    disparity_error_counts,
    eigen_crop_mask,
    garg_crop_mask,
    resize_prediction,
)
from depthstream.evaluation.ncc import ncc
from depthstream.evaluation.trajectory import (
    accumulate_poses,
    compute_ate,
    read_tum,
    relative_poses,
    rotation_angle,
    rotation_error,
    snippet_ate,
    snippet_errors,
    write_tum,
)

__all__ = [
    "METRIC_NAMES",
    "DisparityAccumulator",
    "MetricsAccumulator",
    "NoValidDepthError",
    "accumulate_poses",
    "compute_ate",
    "compute_depth_metrics",
    "compute_errors",
    "disparity_error_counts",
    "eigen_crop_mask",
    "garg_crop_mask",
    "ncc",
    "resize_prediction",
    "read_tum",
    "relative_poses",
    "rotation_angle",
    "rotation_error",
    "snippet_ate",
    "snippet_errors",
    "write_tum",
]
