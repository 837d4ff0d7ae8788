"""Rigid motions: SE(3) from axis-angle or Euler angles plus a translation, and back.

Axis-angle conversion uses kornia (Rodrigues). Euler angles follow AF-SfMLearner /
SfMLearner (``euler2mat``): ``R = R_x(rx) · R_y(ry) · R_z(rz)``, angles in radians.
"""

from __future__ import annotations

import torch
from kornia.geometry.conversions import axis_angle_to_rotation_matrix
from torch import Tensor

from depthstream.geometry.precision import float32_geometry


def make_transform(rotation: Tensor, translation: Tensor) -> Tensor:
    """Assemble ``(B, 4, 4)`` homogeneous transforms from ``(B, 3, 3)`` and ``(B, 3)``."""
    b = rotation.shape[0]
    T = torch.zeros(b, 4, 4, dtype=rotation.dtype, device=rotation.device)
    T[:, :3, :3] = rotation
    T[:, :3, 3] = translation
    T[:, 3, 3] = 1.0
    return T


def invert_transform(T: Tensor) -> Tensor:
    """Inverse of rigid transforms ``(B, 4, 4)`` using ``Rᵀ`` rather than a general inverse."""
    R = T[:, :3, :3]
    t = T[:, :3, 3:]
    Rt = R.transpose(1, 2)
    return make_transform(Rt, (-Rt @ t).squeeze(-1))


@float32_geometry
def pose_from_axis_angle(axis_angle: Tensor, translation: Tensor, invert: bool = False) -> Tensor:
    """SE(3) from a ``(B, 3)`` axis-angle rotation and a ``(B, 3)`` translation.

    With ``invert=True`` returns the inverse motion (monodepth2's ``transformation_from_parameters``
    convention for the frame *before* the target).
    """
    R = axis_angle_to_rotation_matrix(axis_angle)
    T = make_transform(R, translation)
    return invert_transform(T) if invert else T


@float32_geometry
def euler_to_matrix(angles: Tensor) -> Tensor:
    """Rotation matrices ``R = R_x · R_y · R_z`` from ``(B, 3)`` Euler angles ``(rx, ry, rz)``."""
    rx, ry, rz = angles.unbind(-1)
    zeros, ones = torch.zeros_like(rx), torch.ones_like(rx)
    cx, sx, cy, sy, cz, sz = rx.cos(), rx.sin(), ry.cos(), ry.sin(), rz.cos(), rz.sin()
    Rx = torch.stack([ones, zeros, zeros, zeros, cx, -sx, zeros, sx, cx], -1).view(-1, 3, 3)
    Ry = torch.stack([cy, zeros, sy, zeros, ones, zeros, -sy, zeros, cy], -1).view(-1, 3, 3)
    Rz = torch.stack([cz, -sz, zeros, sz, cz, zeros, zeros, zeros, ones], -1).view(-1, 3, 3)
    return Rx @ Ry @ Rz


def matrix_to_euler(R: Tensor) -> Tensor:
    """Euler angles ``(rx, ry, rz)`` with ``R = R_x · R_y · R_z``; inverse of :func:`euler_to_matrix`.

    Valid for ``|ry| < π/2`` (away from gimbal lock).

    Args:
        R: ``(B, 3, 3)`` rotation matrices.

    Returns:
        ``(B, 3)`` angles in radians.
    """
    # R = Rx Ry Rz  =>  R[0,2] = sin(ry), R[1,2] = -sin(rx)cos(ry), R[2,2] = cos(rx)cos(ry),
    # R[0,1] = -cos(ry) sin(rz), R[0,0] = cos(ry) cos(rz)
    ry = torch.asin(R[:, 0, 2].clamp(-1.0, 1.0))
    rx = torch.atan2(-R[:, 1, 2], R[:, 2, 2])
    rz = torch.atan2(-R[:, 0, 1], R[:, 0, 0])
    return torch.stack([rx, ry, rz], dim=-1)


@float32_geometry
def pose_from_euler(angles: Tensor, translation: Tensor, invert: bool = False) -> Tensor:
    """SE(3) from ``(B, 3)`` Euler angles (see :func:`euler_to_matrix`) and a ``(B, 3)`` translation."""
    T = make_transform(euler_to_matrix(angles), translation)
    return invert_transform(T) if invert else T


def relative_pose(T_world_a: Tensor, T_world_b: Tensor) -> Tensor:
    """``T_b_a``: the motion that maps points of camera ``a`` into camera ``b``,
    given both camera-to-world poses ``(B, 4, 4)``."""
    return invert_transform(T_world_b) @ T_world_a
