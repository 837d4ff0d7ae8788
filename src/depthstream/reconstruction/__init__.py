"""3D reconstruction: point clouds from depth, TSDF fusion, mesh files and previews."""

from depthstream.reconstruction.mesh import rasterize, render_preview, write_mesh_ply
from depthstream.reconstruction.pointcloud import colors_to_uint8, depth_to_points, write_ply_points
from depthstream.reconstruction.tsdf import SparseTSDFVolume, TSDFVolume, bounds_from_frames

__all__ = [
    "SparseTSDFVolume",
    "TSDFVolume",
    "bounds_from_frames",
    "colors_to_uint8",
    "depth_to_points",
    "rasterize",
    "render_preview",
    "write_mesh_ply",
    "write_ply_points",
]
