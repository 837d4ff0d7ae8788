"""Point clouds from depth maps, and PLY point-cloud files.

Back-projection is :func:`depthstream.geometry.backproject` (``X = z · K⁻¹ (u, v, 1)ᵀ``);
the camera-to-world move is :func:`depthstream.geometry.transform_points`. Files are
written with trimesh (the optional ``mesh`` extra).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from depthstream.geometry.camera import backproject, transform_points


def _require_trimesh():
    """Import trimesh or explain how to get it."""
    try:
        import trimesh
    except ImportError as exc:  # pragma: no cover - trimesh is installed in dev setups
        raise ImportError(
            "writing PLY files needs trimesh: pip install 'depthstream[mesh]'"
        ) from exc
    return trimesh


def _to_numpy(x) -> np.ndarray:
    """A numpy view of a tensor (any device) or array."""
    if isinstance(x, Tensor):
        return x.detach().cpu().numpy()
    return np.asarray(x)


def colors_to_uint8(color: Tensor) -> Tensor:
    """``(..., 3)`` colours as uint8: uint8 is kept, floats ``<= 1`` are read as ``[0, 1]``,
    other floats as ``[0, 255]``."""
    if color.dtype == torch.uint8:
        return color
    c = color.float()
    if c.numel() and float(c.max()) <= 1.0:
        c = c * 255.0
    return c.round().clamp(0, 255).to(torch.uint8)


def depth_to_points(
    depth: Tensor,
    K: Tensor,
    T_world_cam: Tensor | None = None,
    color: Tensor | None = None,
    stride: int = 1,
) -> tuple[Tensor, Tensor | None]:
    """World points of the valid pixels of a depth map.

    Every ``stride``-th pixel (rows and columns) with a finite depth ``> 0`` is lifted
    with :func:`~depthstream.geometry.backproject` and moved by ``T_world_cam``.

    Args:
        depth: ``(H, W)`` (or ``(1, H, W)``) z-depth.
        K: ``(3, 3)`` intrinsics of that depth map.
        T_world_cam: ``(4, 4)`` camera-to-world pose (default identity: camera frame).
        color: optional ``(H, W, 3)`` image (uint8, or float in ``[0, 1]`` / ``[0, 255]``).
        stride: keep one pixel in ``stride`` along each axis.

    Returns:
        ``(points, colors)``: ``(N, 3)`` points in the dtype of ``depth`` and ``(N, 3)``
        uint8 colours (``None`` without ``color``), row-major pixel order.
    """
    depth = torch.as_tensor(depth)
    if depth.dim() == 3 and depth.shape[0] == 1:
        depth = depth[0]
    if depth.dim() != 2:
        raise ValueError(f"depth_to_points: depth must be (H, W), got {tuple(depth.shape)}")
    if stride < 1:
        raise ValueError(f"depth_to_points: stride must be >= 1, got {stride}")
    h, w = depth.shape
    depth = depth.float() if not depth.is_floating_point() else depth
    K = torch.as_tensor(K, dtype=depth.dtype, device=depth.device)
    pts = backproject(depth.reshape(1, 1, h, w), K.reshape(1, 3, 3))  # (1, 3, HW)
    if T_world_cam is not None:
        T = torch.as_tensor(T_world_cam, dtype=depth.dtype, device=depth.device).reshape(1, 4, 4)
        pts = transform_points(T, pts)
    pts = pts[0].reshape(3, h, w)[:, ::stride, ::stride].reshape(3, -1).T
    d = depth[::stride, ::stride].reshape(-1)
    valid = torch.isfinite(d) & (d > 0)
    colors = None
    if color is not None:
        color = torch.as_tensor(color, device=depth.device)
        if color.shape[:2] != (h, w) or color.dim() != 3 or color.shape[2] != 3:
            raise ValueError(
                f"depth_to_points: color must be (H, W, 3) = ({h}, {w}, 3), got {tuple(color.shape)}"
            )
        colors = colors_to_uint8(color[::stride, ::stride].reshape(-1, 3))[valid]
    return pts[valid], colors


def write_ply_points(path: str | Path, points, colors=None, binary: bool = True) -> Path:
    """Write a (coloured) point cloud as PLY with trimesh.

    Args:
        path: output ``.ply`` (parent folders are created).
        points: ``(N, 3)`` points (tensor or array).
        colors: optional ``(N, 3)`` uint8 (or float ``[0, 1]``) colours.
        binary: binary little-endian PLY (default) or ASCII.

    Returns:
        The path written.
    """
    trimesh = _require_trimesh()
    pts = _to_numpy(points).astype(np.float64).reshape(-1, 3)
    cols = None
    if colors is not None:
        cols = _to_numpy(colors_to_uint8(torch.as_tensor(_to_numpy(colors)))).reshape(-1, 3)
        if cols.shape[0] != pts.shape[0]:
            raise ValueError(f"write_ply_points: {cols.shape[0]} colours for {pts.shape[0]} points")
        cols = np.concatenate([cols, np.full((cols.shape[0], 1), 255, np.uint8)], axis=1)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cloud = trimesh.PointCloud(pts, colors=cols)
    cloud.export(str(path), file_type="ply", encoding="binary" if binary else "ascii")
    return path
