"""depthstream.evaluation: depth metrics (Eigen protocol), NCC, trajectory errors, and the runners."""

from depthstream.evaluation.metrics import (
    METRIC_NAMES,
    MetricsAccumulator,
    NoValidDepthError,
    compute_depth_metrics,
    compute_errors,
    eigen_crop_mask,
    garg_crop_mask,
)
from depthstream.evaluation.ncc import ncc
from depthstream.evaluation.trajectory import (
    POSE_PROTOCOLS,
    accumulate_poses,
    compute_ate,
    read_tum,
    relative_poses,
    rotation_angle,
    rotation_error,
    snippet_ate,
    snippet_errors,
    trajectory_ate,
    umeyama_alignment,
    write_tum,
)

__all__ = [
    "METRIC_NAMES",
    "POSE_PROTOCOLS",
    "MetricsAccumulator",
    "NoValidDepthError",
    "accumulate_poses",
    "compute_ate",
    "compute_depth_metrics",
    "compute_errors",
    "eigen_crop_mask",
    "garg_crop_mask",
    "ncc",
    "read_tum",
    "relative_poses",
    "rotation_angle",
    "rotation_error",
    "snippet_ate",
    "snippet_errors",
    "trajectory_ate",
    "umeyama_alignment",
    "write_tum",
]
