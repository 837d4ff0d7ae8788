"""depthstream.viz: colour maps, error maps, panels, videos and 16-bit depth PNGs."""

from depthstream.viz.colormap import (
    abs_rel_error,
    colorize_depth,
    disparity_range,
    error_map,
    read_depth_png16,
    side_by_side,
    tensorboard_panel,
    write_depth_png16,
    write_video,
)

__all__ = [
    "abs_rel_error",
    "colorize_depth",
    "disparity_range",
    "error_map",
    "read_depth_png16",
    "side_by_side",
    "tensorboard_panel",
    "write_depth_png16",
    "write_video",
]
