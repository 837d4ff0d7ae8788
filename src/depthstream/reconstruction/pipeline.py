"""The ``reconstruct`` pipeline: frames → depth and poses → TSDF fusion → mesh, point cloud,
trajectory and preview files (the paper's "Point clouds for SCARED and clinical datasets"
step, which fuses the predicted depths and ego-motion with the TSDF of Recasens et al.,
ref. [18], Endo-Depth-and-Motion).

Steps of :func:`reconstruct_sequence` (its settings are a :class:`ReconstructionOptions`):

1. :func:`read_frames`: every ``stride``-th frame is kept; its depth is the depth network's
   (``depth_fn``) or the given map (e.g. ground truth), far depth beyond ``max_depth`` is
   dropped;
2. :func:`camera_poses`: the camera-to-world poses are the given ones, re-expressed in the
   first kept camera (``T_0⁻¹ · T_i``), or the chain of the pose network's relative poses
   ``T_world_(i+1) = T_world_i · T_i_(i+1)``
   (:func:`~depthstream.evaluation.trajectory.accumulate_poses`, SfMLearner's convention).
   Either way **the first kept camera is the world frame**, as in Endo-Depth-and-Motion,
   whose fusion starts at the first keyframe's pose; both routes give the same files for
   the same motion, and ``render_preview``'s default view looks along that camera's axis;
3. :func:`volume_box`: the voxel lattice starts at the box of the back-projected depths
   (:func:`~depthstream.reconstruction.tsdf.bounds_from_frames`) grown by the truncation
   distance plus one voxel; by default its longest side holds ``resolution = 192`` voxels;
4. every kept frame is fused, on CUDA when available, by default into a
   :class:`~depthstream.reconstruction.tsdf.SparseTSDFVolume` (voxel blocks allocated only
   near the observed surfaces; ``volume="dense"`` fills the whole box with a
   :class:`~depthstream.reconstruction.tsdf.TSDFVolume` instead, same voxels, same rule),
   the coloured mesh is extracted with marching cubes and :func:`write_outputs` writes the
   files.

Scale: a self-supervised monocular depth network and its pose network share one unknown
scale. ``depth_scale`` (e.g. the median-scaling ratio of the paper's Eq. 14) multiplies
both what ``depth_fn`` returns and the translations that ``pose_fn`` returns, so the fused
scene is scaled as a whole; given ``depths`` and ``poses`` (ground truth) are used as they
are, in their own unit.

Memory: the kept frames and their depth maps are held until fusion (the volume box needs
all of them first); use ``stride`` / a frame range on long videos.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from depthstream.evaluation.trajectory import accumulate_poses, write_tum
from depthstream.geometry.pose import invert_transform
from depthstream.reconstruction.mesh import render_preview, write_mesh_ply
from depthstream.reconstruction.pointcloud import depth_to_points, write_ply_points
from depthstream.reconstruction.tsdf import SparseTSDFVolume, TSDFVolume, bounds_from_frames

#: Default number of voxels along the longest side of the volume.
DEFAULT_RESOLUTION = 192
#: Largest volume :func:`reconstruct_sequence` allocates (≈ 2.7 GB of float32 grids): the
#: dense box, or the blocks a sparse volume allocates.
MAX_VOXELS = 1 << 27
#: Most voxels along the scene box's longest side for a sparse volume (far beyond any
#: camera's pixel footprint, and block coordinates stay far inside their key range).
MAX_SPARSE_SIDE = 1 << 14
#: Volumes :func:`reconstruct_sequence` can fuse into.
VOLUMES = ("sparse", "dense")
#: Default cap on the number of points written to ``points.ply``.
DEFAULT_MAX_POINTS = 1_000_000

MESH_FILE = "mesh.ply"
POINTS_FILE = "points.ply"
TRAJECTORY_FILE = "trajectory.txt"
PREVIEW_FILE = "preview.png"


@dataclass
class ReconstructionOutputs:
    """What :func:`reconstruct_sequence` wrote and used.

    Attributes:
        mesh: ``<out>/mesh.ply``, the fused mesh with vertex colours.
        point_cloud: ``<out>/points.ply``, the coloured back-projected frames (subsampled).
        trajectory: ``<out>/trajectory.txt``, the poses used, TUM format.
        preview: ``<out>/preview.png``, :func:`~depthstream.reconstruction.mesh.render_preview`.
        num_frames: number of frames fused.
        voxel_size: edge of a voxel (depth unit).
        num_vertices, num_faces: size of the mesh.
        num_points: points in ``points.ply``.
        point_stride: pixel subsampling of the point cloud.
        poses: ``(F, 4, 4)`` float64 ``T_world_cam`` used (world = first fused camera).
        timestamps: ``(F,)`` TUM timestamps (frame index, divided by ``fps`` when given).
        bounds: ``((3,), (3,))`` lower and upper corners of the volume box.
        allocated_voxels: voxels the volume held (the box for ``"dense"``, the allocated
            blocks for ``"sparse"``).
    """

    mesh: Path
    point_cloud: Path
    trajectory: Path
    preview: Path
    num_frames: int
    voxel_size: float
    num_vertices: int = 0
    num_faces: int = 0
    num_points: int = 0
    point_stride: int = 1
    poses: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 4)))
    timestamps: np.ndarray = field(default_factory=lambda: np.zeros(0))
    bounds: tuple[np.ndarray, np.ndarray] | None = None
    allocated_voxels: int = 0


def default_voxel_size(lower, upper, resolution: int = DEFAULT_RESOLUTION) -> float:
    """Voxel edge giving ``resolution`` voxels along the longest side of the box
    ``[lower, upper]`` (``(3,)`` each): ``max(upper - lower) / resolution``.

    Raises:
        ValueError: ``resolution < 1`` or an empty box.
    """
    if int(resolution) != resolution or resolution < 1:
        raise ValueError(f"resolution must be a positive integer, got {resolution!r}.")
    extent = float(
        np.max(_to_numpy(upper).astype(np.float64) - _to_numpy(lower).astype(np.float64))
    )
    if not extent > 0 or not math.isfinite(extent):
        raise ValueError(f"the scene has no extent (box {lower} .. {upper}); check the depth maps.")
    return extent / int(resolution)


def _to_numpy(x) -> np.ndarray:
    """A numpy array of a tensor (any device) or array-like."""
    if isinstance(x, Tensor):
        return x.detach().cpu().numpy()
    return np.asarray(x)


def _check_frame(rgb, index: int, size: tuple[int, int] | None) -> np.ndarray:
    """Frame ``index`` as ``(H, W, 3)`` uint8, the same size as the first frame."""
    rgb = _to_numpy(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"frame {index} must be an (H, W, 3) RGB image, got shape {rgb.shape}.")
    if rgb.dtype != np.uint8:
        raise ValueError(f"frame {index} must be uint8 RGB, got dtype {rgb.dtype}.")
    if size is not None and rgb.shape[:2] != size:
        raise ValueError(
            f"frame {index} is {rgb.shape[0]}x{rgb.shape[1]}, but the first frame is {size[0]}x{size[1]}."
        )
    return rgb


def _check_depth(depth, index: int, size: tuple[int, int], what: str) -> np.ndarray:
    """``(H, W)`` float32 depth of frame ``index`` (non-finite or negative → 0)."""
    d = _to_numpy(depth)
    if d.ndim == 3 and d.shape[0] == 1:
        d = d[0]
    if d.shape != size:
        raise ValueError(
            f"{what} of frame {index} has shape {d.shape}, but the frame is {size[0]}x{size[1]}."
        )
    d = d.astype(np.float32)
    return np.where(np.isfinite(d) & (d > 0), d, 0.0).astype(np.float32)


def _check_pose(T, what: str) -> np.ndarray:
    """A finite ``(4, 4)`` float64 pose."""
    T = _to_numpy(T).astype(np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise ValueError(f"{what} must be a finite (4, 4) pose, got shape {T.shape}.")
    return T


def _check_lengths(n_frames: int, depths, poses, timestamps) -> None:
    """One clear error when the given depths / poses / timestamps do not match the frames."""
    for given, what in ((depths, "depth maps"), (poses, "poses"), (timestamps, "timestamps")):
        if given is not None and len(given) != n_frames:
            raise ValueError(f"{len(given)} {what} were given for {n_frames} frames.")


def _resolve_device(device: str | torch.device) -> torch.device:
    """``"auto"`` → CUDA when available (the trainer's rule), else the named device."""
    from depthstream.core.device import select_device

    return select_device(device) if isinstance(device, str) else torch.device(device)


@dataclass
class ReconstructionOptions:
    """Settings of :func:`reconstruct_sequence` (every field has the CLI's default).

    Attributes:
        voxel_size: voxel edge; default ``longest side of the scene box / resolution``.
        max_depth: depths beyond it (after ``depth_scale``) are dropped before fusion.
        stride: keep every ``stride``-th frame (0, stride, 2·stride, ...).
        depth_scale: multiplies ``depth_fn``'s depths and ``pose_fn``'s translations.
        device: ``"auto"`` (CUDA when available), ``"cpu"``, ``"cuda"``, ... for the fusion.
        progress: show progress bars.
        fps: frame rate; TUM timestamps are frame index / ``fps`` (frame index without it).
        resolution: voxels along the longest side when ``voxel_size`` is None.
        trunc_voxels: truncation distance in voxels (Endo-Depth-and-Motion / Open3D use a
            few voxels; 4 is :class:`TSDFVolume`'s default).
        max_points: cap on ``points.ply``; the pixel stride is the smallest that fits it.
        preview_size: ``(width, height)`` of ``preview.png``.
        volume: ``"sparse"`` (voxel blocks near the surfaces; memory grows with the
            surface) or ``"dense"`` (every voxel of the box); the same fusion rule on the
            same voxel lattice.
    """

    voxel_size: float | None = None
    max_depth: float | None = None
    stride: int = 1
    depth_scale: float = 1.0
    device: str | torch.device = "auto"
    progress: bool = True
    fps: float | None = None
    resolution: int = DEFAULT_RESOLUTION
    trunc_voxels: float = 4.0
    max_points: int = DEFAULT_MAX_POINTS
    preview_size: tuple[int, int] = (640, 480)
    volume: str = "sparse"

    def check(self) -> None:
        """Raise ``ValueError`` with one sentence naming the first bad setting."""
        if int(self.stride) != self.stride or self.stride < 1:
            raise ValueError(f"stride must be a positive integer, got {self.stride!r}.")
        if not (math.isfinite(self.depth_scale) and self.depth_scale > 0):
            raise ValueError(f"depth_scale must be a positive number, got {self.depth_scale!r}.")
        if self.max_depth is not None and not self.max_depth > 0:
            raise ValueError(f"max_depth must be positive, got {self.max_depth!r}.")
        if self.voxel_size is not None and not (
            math.isfinite(self.voxel_size) and self.voxel_size > 0
        ):
            raise ValueError(f"voxel_size must be a positive number, got {self.voxel_size!r}.")
        if self.fps is not None and not self.fps > 0:
            raise ValueError(f"fps must be positive, got {self.fps!r}.")
        if self.volume not in VOLUMES:
            raise ValueError(f"volume must be one of {', '.join(VOLUMES)}, got {self.volume!r}.")


@dataclass
class KeptFrames:
    """The frames :func:`read_frames` kept, with their depth and relative motion.

    Attributes:
        rgb: ``(H, W, 3)`` uint8 frames.
        depth: ``(H, W)`` float32 depth maps (0 = invalid, far depth dropped).
        index: input index of each kept frame.
        relative: ``T_prev_cur`` ``(4, 4)`` of each kept frame after the first (from ``pose_fn``).
        num_input: number of input frames read.
    """

    rgb: list[np.ndarray] = field(default_factory=list)
    depth: list[np.ndarray] = field(default_factory=list)
    index: list[int] = field(default_factory=list)
    relative: list[np.ndarray] = field(default_factory=list)
    num_input: int = 0


def reconstruct_sequence(
    frames: Iterable[np.ndarray],
    K: np.ndarray,
    out_dir: str | Path,
    depth_fn: Callable[[np.ndarray], np.ndarray] | None = None,
    depths: Sequence[np.ndarray] | None = None,
    pose_fn: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
    poses: np.ndarray | None = None,
    timestamps: Sequence[float] | None = None,
    options: ReconstructionOptions | None = None,
    **settings,
) -> ReconstructionOutputs:
    """Fuse a monocular sequence into a mesh and write mesh, point cloud, trajectory, preview.

    See the module docstring for the steps: :func:`read_frames` (frames → depth and
    motion), :func:`camera_poses`, :func:`volume_box`, the fusion and :func:`write_outputs`.
    Depth is z-depth ``(H, W)`` in any unit (0 or non-finite = invalid); the files are in
    that unit. The pose route implements the chaining of the paper's Eq. (1) motions ``M``
    into a trajectory; the fusion is the Curless & Levoy TSDF of
    :class:`~depthstream.reconstruction.tsdf.TSDFVolume`.

    Args:
        frames: ``(H, W, 3)`` uint8 RGB frames in order (a list or any iterable, e.g. a
            video reader).
        K: ``(3, 3)`` intrinsics at the frames' resolution.
        out_dir: output folder (created).
        depth_fn: ``rgb -> (H, W)`` depth (e.g. ``DepthPredictor.predict``; wrap a recurrent
            model in a closure that carries its state); or
        depths: one given ``(H, W)`` depth map per input frame (e.g. ground truth).
        pose_fn: ``(prev_rgb, rgb) -> T_prev_cur`` ``(4, 4)``, the pose of the current camera
            in the previous *kept* camera (``stride`` frames back); or
        poses: ``(F, 4, 4)`` camera-to-world poses of the input frames (e.g. ground truth).
            Neither is needed for a single kept frame.
        timestamps: explicit per-input-frame TUM timestamps (override ``fps``).
        options: the settings (:class:`ReconstructionOptions`; its defaults when None).
        **settings: :class:`ReconstructionOptions` fields by name (``voxel_size=…``,
            ``device=…``), overriding ``options``.

    Returns:
        :class:`ReconstructionOutputs`.

    Raises:
        ValueError: one sentence on bad input: neither or both of ``depth_fn`` / ``depths``,
            both of ``pose_fn`` / ``poses`` or neither for several frames, lengths that do not
            match the frames, bad shapes, no frames, no valid depth or a volume too large.
    """
    opts = dataclasses.replace(options or ReconstructionOptions(), **settings)
    K, poses = _check_inputs(K, depth_fn, depths, pose_fn, poses, opts)
    if hasattr(frames, "__len__"):  # fail before running any network
        _check_lengths(len(frames), depths, poses, timestamps)
    kept = read_frames(frames, opts, depth_fn=depth_fn, depths=depths, pose_fn=pose_fn)
    _check_lengths(kept.num_input, depths, poses, timestamps)
    if poses is None and pose_fn is None and len(kept.rgb) > 1:
        raise ValueError(
            f"give pose_fn (a pose network) or poses (given poses) to fuse {len(kept.rgb)} frames."
        )
    T_world_cam, stamps = camera_poses(kept, poses, timestamps, opts.fps)
    K_t = torch.from_numpy(K)
    depth_t = [torch.from_numpy(d) for d in kept.depth]
    box = volume_box(depth_t, K_t, T_world_cam, opts)
    dev = _resolve_device(opts.device)
    fused = _fuse(opts.volume, box, dev, depth_t, K_t, T_world_cam, kept.rgb, opts.progress)
    return write_outputs(Path(out_dir), fused, box, kept, K_t, T_world_cam, stamps, opts)


def _check_inputs(
    K, depth_fn, depths, pose_fn, poses, opts: ReconstructionOptions
) -> tuple[np.ndarray, np.ndarray | None]:
    """``(K, poses)`` as float64 arrays, after one clear error for any bad argument."""
    if (depth_fn is None) == (depths is None):
        raise ValueError(
            "give exactly one of depth_fn (a depth network) or depths (given depth maps)"
            + (", not both." if depth_fn is not None else "; neither was given.")
        )
    if pose_fn is not None and poses is not None:
        raise ValueError(
            "give at most one of pose_fn (a pose network) or poses (given poses), not both."
        )
    opts.check()
    K = _to_numpy(K).astype(np.float64)
    if K.shape != (3, 3) or not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(
            f"K must be a finite (3, 3) intrinsics matrix with positive focals, got {K.tolist()}."
        )
    if poses is not None:
        poses = _to_numpy(poses).astype(np.float64)
        if poses.ndim != 3 or poses.shape[1:] != (4, 4) or not np.isfinite(poses).all():
            raise ValueError(
                f"poses must be finite (F, 4, 4) camera-to-world poses, got shape {poses.shape}."
            )
    return K, poses


def read_frames(
    frames: Iterable[np.ndarray],
    opts: ReconstructionOptions,
    depth_fn: Callable[[np.ndarray], np.ndarray] | None = None,
    depths: Sequence[np.ndarray] | None = None,
    pose_fn: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
) -> KeptFrames:
    """Step 1: every ``opts.stride``-th frame, its depth (``depth_fn`` × ``depth_scale`` or the
    given map, beyond ``max_depth`` dropped) and its motion from the previous kept frame
    (``pose_fn``, translation × ``depth_scale``).

    Raises:
        ValueError: an empty sequence, a bad frame, depth map or pose (naming the frame).
    """
    kept = KeptFrames()
    size: tuple[int, int] | None = None
    iterator = enumerate(frames)
    if opts.progress:
        from tqdm.auto import tqdm

        total = len(frames) if hasattr(frames, "__len__") else None
        iterator = tqdm(iterator, total=total, desc="depth and pose", unit="frame", leave=False)
    for i, rgb in iterator:
        kept.num_input = i + 1
        if i % opts.stride:
            continue
        rgb = _check_frame(rgb, i, size)
        size = rgb.shape[:2]
        if depths is not None:
            if i >= len(depths):
                continue  # reported by the caller with the full counts
            depth = _check_depth(depths[i], i, size, "depths[i]")
        else:
            depth = _check_depth(depth_fn(rgb), i, size, "depth_fn's depth") * opts.depth_scale
        if pose_fn is not None and kept.rgb:
            T = _check_pose(pose_fn(kept.rgb[-1], rgb), f"pose_fn's pose for frame {i}")
            T[:3, 3] *= opts.depth_scale
            kept.relative.append(T)
        if opts.max_depth is not None:
            depth = np.where(depth <= opts.max_depth, depth, 0.0).astype(np.float32)
        kept.rgb.append(rgb)
        kept.depth.append(depth)
        kept.index.append(i)
    if kept.num_input == 0:
        raise ValueError("no frames to reconstruct: the frame sequence is empty.")
    return kept


def camera_poses(
    kept: KeptFrames,
    poses: np.ndarray | None,
    timestamps: Sequence[float] | None,
    fps: float | None,
) -> tuple[Tensor, np.ndarray]:
    """Step 2: ``(F, 4, 4)`` float64 ``T_world_cam`` of the kept frames, world = the first kept
    camera (the given ``poses`` re-expressed in it, else the chained relative motions), and
    their ``(F,)`` TUM timestamps (``timestamps``, else frame index / ``fps``)."""
    if poses is not None:
        given = torch.from_numpy(poses[kept.index])
        T_world_cam = invert_transform(given[:1]) @ given
    elif kept.relative:
        T_world_cam = accumulate_poses(np.stack(kept.relative))
    else:
        T_world_cam = torch.eye(4, dtype=torch.float64)[None]
    if timestamps is not None:
        stamps = np.asarray(timestamps, dtype=np.float64)[kept.index]
    else:
        stamps = np.asarray(kept.index, dtype=np.float64) / (fps if fps else 1.0)
    return T_world_cam.to(torch.float64), stamps


@dataclass
class VolumeBox:
    """The voxel lattice of a reconstruction: ``lower`` / ``upper`` ``(3,)`` corners of the
    volume box (the lattice starts at ``lower``), voxel edge and truncation distance."""

    lower: Tensor
    upper: Tensor
    voxel: float
    trunc: float


def volume_box(
    depths: Sequence[Tensor], K: Tensor, T_world_cam: Tensor, opts: ReconstructionOptions
) -> VolumeBox:
    """Step 3: the volume's lattice. The box of the back-projected depths (merged one frame
    at a time, which bounds the memory), the voxel edge (``opts.voxel_size`` or
    :func:`default_voxel_size` of ``opts.resolution``), the truncation ``trunc_voxels · voxel``,
    and the box grown by ``trunc + voxel`` on every side.

    Raises:
        ValueError: no frame has valid depth.
    """
    boxes = [
        bounds_from_frames([d], [K], [T], stride=1)
        for d, T in zip(depths, T_world_cam, strict=True)
        if bool((d > 0).any())
    ]
    if not boxes:
        raise ValueError(
            "no valid depth in any frame"
            + (f" within max_depth = {opts.max_depth}" if opts.max_depth is not None else "")
            + "; nothing to reconstruct."
        )
    lower = torch.stack([lo for lo, _ in boxes]).min(0).values
    upper = torch.stack([hi for _, hi in boxes]).max(0).values
    voxel = (
        float(opts.voxel_size)
        if opts.voxel_size is not None
        else default_voxel_size(lower, upper, opts.resolution)
    )
    trunc = opts.trunc_voxels * voxel
    return VolumeBox(lower - (trunc + voxel), upper + (trunc + voxel), voxel, trunc)


def write_outputs(
    out: Path,
    fused: TSDFVolume | SparseTSDFVolume,
    box: VolumeBox,
    kept: KeptFrames,
    K: Tensor,
    T_world_cam: Tensor,
    stamps: np.ndarray,
    opts: ReconstructionOptions,
) -> ReconstructionOutputs:
    """Step 4's files in ``out``: the fused volume's mesh, the coloured point cloud of the kept
    frames (pixel stride the smallest that keeps ``opts.max_points``), the TUM trajectory and
    the preview; returns what was written."""
    verts, faces, colors = fused.extract_mesh()
    out.mkdir(parents=True, exist_ok=True)
    mesh_path = write_mesh_ply(out / MESH_FILE, verts, faces, colors)
    n_valid = sum(int((d > 0).sum()) for d in kept.depth)
    point_stride = max(1, math.ceil(math.sqrt(n_valid / max(1, int(opts.max_points)))))
    clouds = [
        depth_to_points(torch.from_numpy(d), K, T, color=torch.from_numpy(c), stride=point_stride)
        for d, T, c in zip(kept.depth, T_world_cam, kept.rgb, strict=True)
    ]
    points = torch.cat([p.to(torch.float64) for p, _ in clouds])
    point_colors = torch.cat([c for _, c in clouds])
    points_path = write_ply_points(out / POINTS_FILE, points, point_colors)
    trajectory_path = write_tum(out / TRAJECTORY_FILE, stamps, T_world_cam)
    preview_path = out / PREVIEW_FILE
    render_preview(verts, faces, colors, path=preview_path, size=opts.preview_size)
    return ReconstructionOutputs(
        mesh=mesh_path,
        point_cloud=points_path,
        trajectory=trajectory_path,
        preview=preview_path,
        num_frames=len(kept.rgb),
        voxel_size=box.voxel,
        num_vertices=int(verts.shape[0]),
        num_faces=int(faces.shape[0]),
        num_points=int(points.shape[0]),
        point_stride=point_stride,
        poses=T_world_cam.numpy(),
        timestamps=stamps,
        bounds=(box.lower.numpy(), box.upper.numpy()),
        allocated_voxels=int(fused.num_voxels),
    )


def _fuse(
    kind: str,
    box: VolumeBox,
    device: torch.device,
    depths: Sequence[Tensor],
    K: Tensor,
    poses: Tensor,
    rgbs: Sequence[np.ndarray],
    progress: bool,
) -> TSDFVolume | SparseTSDFVolume:
    """Fuse the kept frames into a ``kind`` volume whose voxel lattice starts at ``box.lower``.

    Raises:
        ValueError: the volume would be too large (the dense box above
            :data:`MAX_VOXELS`, the sparse box's longest side above
            :data:`MAX_SPARSE_SIDE` or its allocated blocks above :data:`MAX_VOXELS`).
    """
    lower, upper, voxel, trunc = box.lower, box.upper, box.voxel, box.trunc
    sides = [math.ceil(float(e) / voxel) + 1 for e in (upper - lower)]
    n_voxels = math.prod(sides)
    too_big = n_voxels > MAX_VOXELS if kind == "dense" else max(sides) > MAX_SPARSE_SIDE
    if too_big:
        limit = (
            f"more than {MAX_VOXELS}"
            if kind == "dense"
            else (f"{max(sides)} along its longest side, more than {MAX_SPARSE_SIDE}")
        )
        raise ValueError(
            f"voxel_size = {voxel:g} gives a volume of {n_voxels} voxels ({limit}) "
            f"for a scene of extent {(upper - lower).tolist()}; use a larger voxel_size or max_depth."
        )
    if kind == "dense":
        volume = TSDFVolume.from_bounds(lower, upper, voxel, trunc=trunc, device=device)
    else:
        volume = SparseTSDFVolume(voxel, trunc=trunc, origin=lower.float(), device=device)
    steps = range(len(depths))
    if progress:
        from tqdm.auto import tqdm

        steps = tqdm(steps, desc="TSDF fusion", unit="frame", leave=False)
    for k in steps:
        volume.integrate(depths[k], K, poses[k], color=torch.from_numpy(rgbs[k]))
        if volume.num_voxels > MAX_VOXELS:
            raise ValueError(
                f"voxel_size = {voxel:g} gives a volume of more than {MAX_VOXELS} allocated "
                f"voxels after {k + 1} frames; use a larger voxel_size or max_depth."
            )
    return volume


def reconstruct_from_layout(
    layout,
    sequence: str,
    out_dir: str | Path,
    use_gt_depth: bool,
    use_gt_pose: bool,
    depth_fn: Callable[[np.ndarray], np.ndarray] | None = None,
    pose_fn: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
    frame_range: tuple[int, int | None] | None = None,
    stride: int = 1,
    fps: float | None = None,
    **kwargs,
) -> ReconstructionOutputs:
    """Reconstruct one sequence of a dataset layout (:mod:`depthstream.data.formats`).

    Reads the kept frames (``frame_range = (start, stop)`` of the layout's frame indices,
    then every ``stride``-th), the left intrinsics and, when asked, the ground-truth depth
    and camera-to-world poses, and calls :func:`reconstruct_sequence`. Fusing the ground
    truth (``use_gt_depth=True, use_gt_pose=True``) checks a dataset: a clean mesh means its
    depth, poses and intrinsics agree. TUM timestamps are the layout frame indices
    (divided by ``fps`` when given). Only the kept frames are read.

    Args:
        layout: a :class:`~depthstream.data.formats.base.SequenceLayout`
            (e.g. ``open_layout("scared", root)``).
        sequence: one of ``layout.sequences()``.
        out_dir: output folder.
        use_gt_depth: fuse ``layout.depth`` instead of ``depth_fn``.
        use_gt_pose: use ``layout.pose`` instead of ``pose_fn``.
        depth_fn, pose_fn: as in :func:`reconstruct_sequence` (needed where GT is not used).
        frame_range: ``(start, stop)`` frame indices (``stop`` exclusive, None = end).
        stride: keep every ``stride``-th frame of the range.
        fps: frame rate for the TUM timestamps.
        **kwargs: ``options=`` (:class:`ReconstructionOptions`) and further
            :func:`reconstruct_sequence` settings (``voxel_size``, ``max_depth``,
            ``depth_scale``, ``device``, ``progress``, ...).

    Raises:
        ValueError: an unknown sequence, an empty frame range, ground truth asked of a
            layout without it (the message names the dataset root and sequence), or the
            errors of :func:`reconstruct_sequence`.
    """
    root = getattr(layout, "root", "?")
    _check_layout_request(layout, sequence, use_gt_depth, use_gt_pose, depth_fn, pose_fn)
    indices = layout_frame_indices(layout, sequence, frame_range, stride)
    depths = _layout_ground_truth(layout, sequence, indices, "depth") if use_gt_depth else None
    poses = None
    if use_gt_pose:
        poses = np.stack(_layout_ground_truth(layout, sequence, indices, "pose"))
    elif pose_fn is None and len(indices) > 1:
        raise ValueError(
            "give pose_fn (a pose network) or use_gt_pose=True to reconstruct "
            f"sequence '{sequence}' of '{root}'."
        )
    stamps = np.asarray(indices, dtype=np.float64) / (fps if fps else 1.0)
    frames = (layout.image(sequence, i) for i in indices)
    return reconstruct_sequence(
        _Sized(frames, len(indices)),
        layout.intrinsics(sequence),
        out_dir,
        depth_fn=depth_fn,
        depths=depths,
        pose_fn=pose_fn,
        poses=poses,
        timestamps=stamps,
        **{**kwargs, "stride": 1},  # the layout's frames are already strided
    )


def _check_layout_request(
    layout, sequence: str, use_gt_depth: bool, use_gt_pose: bool, depth_fn, pose_fn
) -> None:
    """One clear error for an unknown sequence or a depth / pose source given twice or not at all."""
    root = getattr(layout, "root", "?")
    names = layout.sequences()
    if sequence not in names:
        shown = ", ".join(names[:10]) + (", ..." if len(names) > 10 else "")
        raise ValueError(
            f"sequence {sequence!r} is not in the dataset at '{root}' (it holds: {shown})."
        )
    if use_gt_depth and depth_fn is not None:
        raise ValueError("give depth_fn or use_gt_depth=True, not both.")
    if use_gt_pose and pose_fn is not None:
        raise ValueError("give pose_fn or use_gt_pose=True, not both.")
    if not use_gt_depth and depth_fn is None:
        raise ValueError(
            "give depth_fn (a depth network) or use_gt_depth=True to reconstruct "
            f"sequence '{sequence}' of '{root}'."
        )


def layout_frame_indices(
    layout, sequence: str, frame_range: tuple[int, int | None] | None, stride: int
) -> list[int]:
    """The layout frame indices ``range(start, stop, stride)`` of ``frame_range`` (``stop``
    exclusive, None = the sequence's end, clipped to it).

    Raises:
        ValueError: a bad stride or a range that holds no frame.
    """
    if int(stride) != stride or stride < 1:
        raise ValueError(f"stride must be a positive integer, got {stride!r}.")
    n = layout.num_frames(sequence)
    start, stop = frame_range or (0, None)
    stop = n if stop is None else min(int(stop), n)
    indices = list(range(int(start), stop, int(stride)))
    if not indices or int(start) < 0:
        root = getattr(layout, "root", "?")
        raise ValueError(
            f"frame range {frame_range} holds no frames of sequence '{sequence}' of '{root}' ({n} frames)."
        )
    return indices


def _layout_ground_truth(
    layout, sequence: str, indices: Sequence[int], what: str
) -> list[np.ndarray]:
    """``layout.depth`` or ``layout.pose`` (``what``) of every kept frame.

    Raises:
        ValueError: a frame without it (naming the dataset root, sequence and frame).
    """
    root = getattr(layout, "root", "?")
    read = layout.depth if what == "depth" else layout.pose
    values = []
    for i in indices:
        value = read(sequence, i)
        if value is None:
            plural = "depth" if what == "depth" else "poses"
            raise ValueError(
                f"the dataset at '{root}' has no ground-truth {plural} for sequence '{sequence}' "
                f"(frame {i}); use a {what} checkpoint instead of ground-truth {plural}."
            )
        values.append(value)
    return values


class _Sized:
    """An iterable with a known length (so the progress bar shows a total), read lazily."""

    def __init__(self, iterable: Iterable, length: int) -> None:
        self._iterable, self._length = iterable, length

    def __iter__(self):
        return iter(self._iterable)

    def __len__(self) -> int:
        return self._length
