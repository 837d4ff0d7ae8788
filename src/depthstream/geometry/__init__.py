"""Pure tensor geometry shared by every stage: cameras, poses and the one view warp."""

from depthstream.geometry.camera import (
    backproject,
    pixel_grid,
    project,
    scale_intrinsics,
    transform_points,
)
from depthstream.geometry.pose import (
    euler_to_matrix,
    invert_transform,
    make_transform,
    matrix_to_euler,
    pose_from_axis_angle,
    pose_from_euler,
    relative_pose,
)
from depthstream.geometry.warp import (
    reproject_pixels,
    sample_at_pixels,
    warp_by_depth_pose,
    warp_by_disparity,
    warp_by_flow,
)

__all__ = [
    "backproject",
    "euler_to_matrix",
    "invert_transform",
    "make_transform",
    "matrix_to_euler",
    "pixel_grid",
    "pose_from_axis_angle",
    "pose_from_euler",
    "project",
    "relative_pose",
    "reproject_pixels",
    "sample_at_pixels",
    "scale_intrinsics",
    "transform_points",
    "warp_by_depth_pose",
    "warp_by_disparity",
    "warp_by_flow",
]
