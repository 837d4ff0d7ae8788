"""Stream predictions into a Rerun recording (``depthstream predict ... --rerun``).

Per frame, on the ``frame`` timeline (Rerun's entity paths; ``world`` is the first camera):

* ``world/camera``: the camera pose ``T_world_cam`` (``Transform3D``), chained from a pose
  network's ``T_prev_cur`` as :func:`~depthstream.evaluation.trajectory.accumulate_poses`
  chains them (``T_world_i = T_world_(i-1) · T_(i-1)_i``; identity without a pose network);
* ``world/camera/image``: the ``Pinhole`` (the intrinsics ``K``) and the input RGB;
  ``world/camera/image/depth``: the metric depth (``DepthImage``, ``meter=1``: one depth unit
  per metre, or per millimetre for SCARED); ``world/camera/image/depth_colour``: the
  colour-mapped depth (:func:`~depthstream.viz.colorize_depth`);
* ``world/camera/points``: the back-projected point cloud ``X = z · K⁻¹ (u, v, 1)ᵀ``
  (:func:`~depthstream.geometry.backproject`, every ``stride``-th pixel, coloured by the
  input) in the camera frame, which the camera transform places in the world.

``rerun-sdk`` is the optional ``[rerun]`` extra.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from depthstream.geometry.camera import backproject
from depthstream.viz import colorize_depth

PoseFn = Callable[[np.ndarray, np.ndarray], np.ndarray]


def _rerun():
    try:
        import rerun as rr
    except ImportError as exc:
        raise ValueError("--rerun needs the Rerun SDK: pip install 'depthstream[rerun]'.") from exc
    return rr


def default_intrinsics(height: int, width: int) -> np.ndarray:
    """monodepth2's KITTI intrinsics at ``(height, width)``: ``fx = 0.58 W``, ``fy = 1.92 H``,
    principal point at the centre (``(3, 3)`` float64); used when none are given."""
    return np.array([[0.58 * width, 0, 0.5 * width], [0, 1.92 * height, 0.5 * height], [0, 0, 1]], np.float64)


def parse_intrinsics(text: str) -> tuple[float, float, float, float]:
    """``"fx,fy,cx,cy"`` as four positive-focal floats, or a ValueError saying what was wrong."""
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 4 or not all(np.isfinite(values)) or values[0] <= 0 or values[1] <= 0:
        raise ValueError(f"--intrinsics must be four numbers fx,fy,cx,cy with positive focals, got {text!r}.")
    return values  # type: ignore[return-value]


def camera_points(depth: np.ndarray, K: np.ndarray, rgb: np.ndarray, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """Back-projected camera-frame points of every ``stride``-th valid pixel and their colours.

    Args:
        depth: ``(H, W)`` z-depth (``<= 0`` or non-finite = invalid).
        K: ``(3, 3)`` intrinsics of that depth map.
        rgb: ``(H, W, 3)`` uint8 colours.

    Returns:
        ``(N, 3)`` float32 points and ``(N, 3)`` uint8 colours.
    """
    h, w = depth.shape
    d = torch.from_numpy(np.ascontiguousarray(depth, dtype=np.float32)).reshape(1, 1, h, w)
    pts = backproject(d, torch.as_tensor(K, dtype=torch.float32).reshape(1, 3, 3))[0]  # (3, HW)
    pts = pts.reshape(3, h, w)[:, ::stride, ::stride].reshape(3, -1).T.numpy()
    z = depth[::stride, ::stride].reshape(-1)
    valid = np.isfinite(z) & (z > 0)
    return pts[valid], rgb[::stride, ::stride].reshape(-1, 3)[valid]


class RerunLogger:
    """Logs ``(rgb, depth)`` frames into a Rerun recording (an ``on_frame`` callback of ``predict_path``).

    Args:
        target: a ``.rrd`` file to write, or ``"spawn"`` to stream into a Rerun viewer it starts.
        intrinsics: ``(fx, fy, cx, cy)`` at the input resolution (default :func:`default_intrinsics`).
        pose_fn: ``(prev_rgb, rgb) -> T_prev_cur`` ``(4, 4)`` (a pose network), or None.
        stride: keep one pixel in ``stride`` per axis for the point cloud.
    """

    def __init__(self, target: str | Path, intrinsics=None, pose_fn: PoseFn | None = None, stride: int = 2):
        rr = _rerun()
        self.rr = rr
        self.stream = rr.RecordingStream("depthstream")
        if str(target) == "spawn":
            self.stream.spawn()
        else:
            path = Path(target)
            if path.suffix != ".rrd":
                raise ValueError(f"--rerun writes a Rerun recording: give a .rrd file, got '{path}'.")
            path.parent.mkdir(parents=True, exist_ok=True)
            self.stream.save(str(path))
        self.stream.log("world", rr.ViewCoordinates.RDF, static=True)  # cameras: x right, y down, z forward
        self.intrinsics = intrinsics
        self.pose_fn = pose_fn
        self.stride = int(stride)
        self.T_world_cam = np.eye(4)
        self._previous: np.ndarray | None = None
        self.frames = 0

    def __call__(self, name: str, rgb: np.ndarray, depth: np.ndarray) -> None:
        """Log one frame (``name`` is kept as a text label; the timeline is the frame index)."""
        rr = self.rr
        h, w = depth.shape
        if self.intrinsics is None:
            K = default_intrinsics(h, w)
        else:
            fx, fy, cx, cy = self.intrinsics
            K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], np.float64)
        if self.pose_fn is not None and self._previous is not None:
            self.T_world_cam = self.T_world_cam @ np.asarray(self.pose_fn(self._previous, rgb), np.float64)
        self._previous = rgb
        s = self.stream
        s.set_time("frame", sequence=self.frames)
        s.log("world/camera", rr.Transform3D(translation=self.T_world_cam[:3, 3], mat3x3=self.T_world_cam[:3, :3]))
        s.log("world/camera/image", rr.Pinhole(image_from_camera=K, resolution=[w, h]))
        s.log("world/camera/image", rr.Image(rgb))
        s.log("world/camera/image/depth", rr.DepthImage(depth.astype(np.float32), meter=1.0))
        s.log("world/camera/image/depth_colour", rr.Image(colorize_depth(depth)))
        points, colours = camera_points(depth, K, rgb, self.stride)
        s.log("world/camera/points", rr.Points3D(points, colors=colours))
        s.log("world/camera/name", rr.TextLog(name))
        self.frames += 1

    def close(self) -> None:
        """Flush and close the recording (the ``.rrd`` file is complete afterwards)."""
        self.stream.flush()
        self.stream.disconnect()
