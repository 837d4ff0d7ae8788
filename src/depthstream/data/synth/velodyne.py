"""A simulated 64-beam spinning LiDAR (Velodyne HDL-64E as on the KITTI car).

The beams' elevations are spread evenly from +2° to -24.8° (the HDL-64E's vertical field of
view); azimuths step by ``azimuth_step_deg``. KITTI's scanner resolves about 0.09°, which is
needlessly dense for our small renders, so the default step is 0.3° and, by default, only
the forward half (|azimuth| <= 90°) is cast: every consumer of the scans (monodepth2's
``generate_depth_map``, :func:`~depthstream.data.formats.kitti_raw.velodyne_to_depth`) drops
points with ``x < 0`` anyway. Pass ``azimuth_range_deg=(-180, 180)`` for full 360° scans.

Rays are cast into the rendered scene through ``seq.scene_model.intersect`` from the
scanner's pose at the frame, ``T_world_velo = T_world_cam · T_cam_velo``; hits beyond
``max_range`` (120 m, the HDL-64E's range) or misses give no point.

Velodyne frame: x forward, y left, z up. :data:`KITTI_T_CAM_VELO` mounts it like KITTI's:
0.27 m behind and 0.08 m above the left camera, axes aligned (KITTI's ``calib_velo_to_cam``
is within a degree of this; ``T = (-0.004, -0.076, -0.272)``).

Consumers project the scans as KITTI's are projected: the writer's ``P_rect`` is in the
devkit's 1-based pixel convention, so monodepth2's ``generate_depth_map`` (``round(u) - 1``)
and :func:`~depthstream.data.formats.kitti_raw.velodyne_to_depth` put a point on the pixel whose
ray the renderer cast through it; with ``vel_depth=True`` (monodepth2's Eigen ground truth) the
depth of a point is its velodyne ``x``, which with this mount is the camera's z + 0.27 m.
"""

from __future__ import annotations

import numpy as np
import torch

#: ``T_cam_velo``: velodyne -> camera (x right, y down, z forward) of a KITTI-like mount.
KITTI_T_CAM_VELO = np.array(
    [
        [0.0, -1.0, 0.0, 0.0],
        [0.0, 0.0, -1.0, -0.08],
        [1.0, 0.0, 0.0, -0.27],
        [0.0, 0.0, 0.0, 1.0],
    ]
)


def beam_directions(
    num_beams: int = 64,
    elevation_deg: tuple[float, float] = (2.0, -24.8),
    azimuth_step_deg: float = 0.3,
    azimuth_range_deg: tuple[float, float] = (-90.0, 90.0),
) -> np.ndarray:
    """Unit ray directions of one sweep in the velodyne frame.

    ``d = (cos e · cos a, cos e · sin a, sin e)`` for ``num_beams`` elevations ``e`` evenly
    from ``elevation_deg[0]`` to ``elevation_deg[1]`` and azimuths ``a`` from
    ``azimuth_range_deg[0]`` (inclusive) to ``[1]`` (exclusive) by ``azimuth_step_deg``
    (``a = 0`` forward, positive to the left).

    Returns:
        ``(num_beams · num_azimuths, 3)`` float64, beam-major.
    """
    if num_beams < 1 or azimuth_step_deg <= 0:
        raise ValueError("num_beams must be >= 1 and azimuth_step_deg > 0.")
    elevation = np.deg2rad(np.linspace(elevation_deg[0], elevation_deg[1], num_beams))
    azimuth = np.deg2rad(np.arange(azimuth_range_deg[0], azimuth_range_deg[1], azimuth_step_deg))
    e, a = np.meshgrid(elevation, azimuth, indexing="ij")
    return np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], axis=-1).reshape(
        -1, 3
    )


def simulate_velodyne(
    seq,
    frame: int,
    T_cam_velo: np.ndarray = KITTI_T_CAM_VELO,
    num_beams: int = 64,
    elevation_deg: tuple[float, float] = (2.0, -24.8),
    azimuth_step_deg: float = 0.3,
    azimuth_range_deg: tuple[float, float] = (-90.0, 90.0),
    max_range: float = 120.0,
    device: str | torch.device = "cpu",
) -> np.ndarray:
    """One velodyne scan of a rendered sequence at ``frame``, in the KITTI ``.bin`` layout.

    Args:
        seq: a ``RenderedSequence`` (``poses`` = T_world_cam of the left camera, and a
            ``scene_model`` with ``intersect(origins (N, 3), directions (N, 3), frame) -> t``).
        frame: frame index.
        T_cam_velo: ``(4, 4)`` velodyne -> left camera.
        max_range: farthest return, in the scene's unit (metres for driving).

    Returns:
        ``(N, 4)`` float32 ``(x, y, z, reflectance)`` in the velodyne frame. The reflectance is
        a stand-in, ``1 - range / max_range`` (monodepth2 and our reader ignore it).
    """
    directions = beam_directions(num_beams, elevation_deg, azimuth_step_deg, azimuth_range_deg)
    T_world_velo = np.asarray(seq.poses[frame], dtype=np.float64) @ np.asarray(
        T_cam_velo, dtype=np.float64
    )
    world_dirs = directions @ T_world_velo[:3, :3].T
    origins = np.broadcast_to(T_world_velo[:3, 3], world_dirs.shape)
    with torch.no_grad():
        t = seq.scene_model.intersect(
            torch.as_tensor(np.ascontiguousarray(origins), dtype=torch.float32, device=device),
            torch.as_tensor(world_dirs, dtype=torch.float32, device=device),
            frame,
        )
    t = t.detach().to("cpu", torch.float64).numpy().reshape(-1)
    hit = np.isfinite(t) & (t > 0) & (t <= max_range)
    points = directions[hit] * t[hit, None]
    reflectance = 1.0 - t[hit] / max_range
    return np.concatenate([points, reflectance[:, None]], axis=1).astype(np.float32)
