"""Pinhole camera geometry: intrinsics, back-projection and projection.

Conventions (used everywhere in depthstream):

* camera frame: x right, y down, z forward (OpenCV / KITTI);
* pixel coordinates: ``u`` along the width, ``v`` along the height, the centre of the
  top-left pixel at ``(0, 0)``;
* poses are 4×4 homogeneous matrices; ``T_a_b`` maps points expressed in frame ``b`` to
  frame ``a`` (so a camera-to-world pose is ``T_world_cam``).
"""

from __future__ import annotations

import torch
from torch import Tensor

from depthstream.geometry.precision import float32_geometry


def scale_intrinsics(K: Tensor, scale_x: float, scale_y: float) -> Tensor:
    """Intrinsics of the same camera after resizing its image by ``(scale_x, scale_y)``.

    Pixel centres are kept consistent with the ``align_corners=False`` convention of
    resizing: ``u' = (u + 0.5) * s - 0.5``.

    Args:
        K: ``(..., 3, 3)`` intrinsic matrices.
        scale_x: new width / old width.
        scale_y: new height / old height.

    Returns:
        ``(..., 3, 3)`` scaled intrinsics.
    """
    K = K.clone()
    K[..., 0, 0] = K[..., 0, 0] * scale_x
    K[..., 1, 1] = K[..., 1, 1] * scale_y
    K[..., 0, 2] = (K[..., 0, 2] + 0.5) * scale_x - 0.5
    K[..., 1, 2] = (K[..., 1, 2] + 0.5) * scale_y - 0.5
    return K


def pixel_grid(height: int, width: int, device=None, dtype=torch.float32) -> Tensor:
    """Homogeneous pixel coordinates ``(u, v, 1)`` of every pixel.

    Returns:
        ``(3, H*W)`` tensor, row-major over the image.
    """
    v, u = torch.meshgrid(
        torch.arange(height, device=device, dtype=dtype),
        torch.arange(width, device=device, dtype=dtype),
        indexing="ij",
    )
    ones = torch.ones_like(u)
    return torch.stack([u, v, ones], dim=0).reshape(3, -1)


@float32_geometry
def backproject(depth: Tensor, K: Tensor) -> Tensor:
    """Lift every pixel to a 3D point in the camera frame: ``X = depth · K⁻¹ (u, v, 1)ᵀ``.

    Args:
        depth: ``(B, 1, H, W)`` metric depth (z, not range).
        K: ``(B, 3, 3)`` intrinsics.

    Returns:
        ``(B, 3, H*W)`` points.
    """
    b, _, h, w = depth.shape
    pix = pixel_grid(h, w, device=depth.device, dtype=depth.dtype)  # (3, HW)
    rays = torch.linalg.inv(K) @ pix.unsqueeze(0)  # (B, 3, HW)
    return rays * depth.reshape(b, 1, -1)


@float32_geometry
def transform_points(T: Tensor, points: Tensor) -> Tensor:
    """Apply homogeneous transforms to point sets.

    Args:
        T: ``(B, 4, 4)``.
        points: ``(B, 3, N)``.

    Returns:
        ``(B, 3, N)`` transformed points.
    """
    return T[:, :3, :3] @ points + T[:, :3, 3:4]


@float32_geometry
def project(points: Tensor, K: Tensor, eps: float = 1e-7) -> tuple[Tensor, Tensor]:
    """Project camera-frame points to pixels.

    Args:
        points: ``(B, 3, N)`` points in the camera frame.
        K: ``(B, 3, 3)`` intrinsics.
        eps: lower bound on z to avoid division by zero.

    Returns:
        ``(pixels, z)``: ``(B, 2, N)`` pixel coordinates ``(u, v)`` and ``(B, 1, N)`` depth.
    """
    cam = K @ points
    z = cam[:, 2:3]
    pixels = cam[:, :2] / z.clamp(min=eps)
    return pixels, z
