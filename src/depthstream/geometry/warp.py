"""View warping: the one place where depthstream resamples one image into another view.

Every paradigm uses these functions: monocular self-supervision (depth + pose), stereo
self-supervision (disparity), the data tests (ground truth depth + pose) and the
endoscopic correspondence module (optical flow). They all reduce to
:func:`sample_at_pixels`, a ``grid_sample`` on pixel coordinates.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from depthstream.geometry.camera import backproject, pixel_grid, project, transform_points
from depthstream.geometry.precision import float32_geometry


@float32_geometry
def sample_at_pixels(
    image: Tensor, pixels: Tensor, padding_mode: str = "border", mode: str = "bilinear"
) -> tuple[Tensor, Tensor]:
    """Bilinearly sample ``image`` at (fractional) pixel coordinates.

    Args:
        image: ``(B, C, H, W)`` source image.
        pixels: ``(B, 2, H_out, W_out)`` coordinates ``(u, v)`` into ``image``.
        padding_mode: ``grid_sample`` padding for samples outside the image.
        mode: ``"bilinear"`` or ``"nearest"``.

    Returns:
        ``(sampled, inside)``: ``(B, C, H_out, W_out)`` values and a ``(B, 1, H_out, W_out)``
        float mask, 1 where the coordinate falls inside the source image.
    """
    _, _, h, w = image.shape
    u = pixels[:, 0]
    v = pixels[:, 1]
    # align_corners=False: pixel centre u maps to (2u + 1) / W - 1.
    grid = torch.stack([(2.0 * u + 1.0) / w - 1.0, (2.0 * v + 1.0) / h - 1.0], dim=-1)
    sampled = F.grid_sample(image, grid, mode=mode, padding_mode=padding_mode, align_corners=False)
    inside = ((u >= -0.5) & (u <= w - 0.5) & (v >= -0.5) & (v <= h - 0.5)).unsqueeze(1)
    return sampled, inside.to(image.dtype)


@float32_geometry
def reproject_pixels(depth: Tensor, T_source_target: Tensor, K: Tensor, K_source: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """Where each target pixel lands in the source camera.

    Args:
        depth: ``(B, 1, H, W)`` depth of the target view.
        T_source_target: ``(B, 4, 4)`` maps target-camera points into the source camera.
        K: ``(B, 3, 3)`` target intrinsics.
        K_source: ``(B, 3, 3)`` source intrinsics (default: ``K``).

    Returns:
        ``(pixels, z)``: ``(B, 2, H, W)`` source pixel coordinates and ``(B, 1, H, W)`` depth
        of the point in the source camera.
    """
    b, _, h, w = depth.shape
    points = transform_points(T_source_target, backproject(depth, K))
    pixels, z = project(points, K if K_source is None else K_source)
    return pixels.reshape(b, 2, h, w), z.reshape(b, 1, h, w)


@float32_geometry
def warp_by_depth_pose(
    source: Tensor,
    depth: Tensor,
    T_source_target: Tensor,
    K: Tensor,
    K_source: Tensor | None = None,
    padding_mode: str = "border",
) -> tuple[Tensor, Tensor]:
    """Synthesise the target view from ``source`` using target depth and relative pose.

    ``I_{s→t}(p) = I_s(π(K_s · T_source_target · D_t(p) K⁻¹ p))`` — the view synthesis of
    SfMLearner / monodepth2.

    Args:
        source: ``(B, C, H_s, W_s)`` source image.
        depth: ``(B, 1, H, W)`` target depth.
        T_source_target: ``(B, 4, 4)`` target → source camera motion.
        K: ``(B, 3, 3)`` target intrinsics (at the resolution of ``depth``).
        K_source: ``(B, 3, 3)`` source intrinsics at the resolution of ``source``.

    Returns:
        ``(warped, valid)``: ``(B, C, H, W)`` synthesised target and ``(B, 1, H, W)`` mask of
        pixels that project inside the source image in front of its camera.
    """
    pixels, z = reproject_pixels(depth, T_source_target, K, K_source)
    warped, inside = sample_at_pixels(source, pixels, padding_mode=padding_mode)
    return warped, inside * (z > 1e-3).to(inside.dtype)


@float32_geometry
def warp_by_disparity(source: Tensor, disparity: Tensor, padding_mode: str = "border") -> tuple[Tensor, Tensor]:
    """Resample ``source`` horizontally by a disparity map (rectified stereo).

    The target pixel ``(u, v)`` reads the source at ``(u - d(u, v), v)``: with the left
    image as target, the right image as source and the left disparity ``d`` (in pixels,
    positive), this reconstructs the left view (Godard et al. 2017, eq. 1's sampler). Pass
    ``-d`` to go the other way (reconstruct the right view from the left).

    Args:
        source: ``(B, C, H, W)``.
        disparity: ``(B, 1, H, W)`` disparity in pixels of the target view.

    Returns:
        ``(warped, inside)`` as :func:`sample_at_pixels`.
    """
    b, _, h, w = disparity.shape
    grid = pixel_grid(h, w, device=disparity.device, dtype=disparity.dtype)[:2].reshape(1, 2, h, w)
    shift = torch.cat([disparity, torch.zeros_like(disparity)], dim=1)
    return sample_at_pixels(source, grid - shift, padding_mode=padding_mode)


@float32_geometry
def warp_by_flow(source: Tensor, flow: Tensor, padding_mode: str = "border") -> tuple[Tensor, Tensor]:
    """Resample ``source`` at ``p + flow(p)``: registration by an optical flow field.

    Args:
        source: ``(B, C, H, W)``.
        flow: ``(B, 2, H, W)`` flow in pixels ``(du, dv)`` from the target to the source.
    """
    b, _, h, w = flow.shape
    grid = pixel_grid(h, w, device=flow.device, dtype=flow.dtype)[:2].reshape(1, 2, h, w)
    return sample_at_pixels(source, grid + flow, padding_mode=padding_mode)
