"""The built-in synthetic scene renderer: seeded sequences of RGB and dense metric depth.

:func:`render_sequence` builds a scene (:mod:`~depthstream.data.synth.scenes`) and ray-casts
every frame in PyTorch, on the device of its tensors (CUDA when asked, CPU otherwise):

* ``driving`` — a KITTI-like street seen by a rectified stereo rig (baseline 0.54 m, the
  right camera the left one moved +0.54 m along its x axis), 1.65 m above the road,
  KITTI intrinsics scaled to the requested size; depth in metres, 0 on sky;
* ``endoscopy`` — a monocular endoscope with a co-located point light in a folded
  tissue tube, SCARED-like intrinsics; depth in millimetres.

Depth is z-depth (along the optical axis), the convention of KITTI's ``proj_depth`` and
of :func:`depthstream.geometry.backproject`. ``scene_model.intersect`` casts further rays
into the same world (e.g. a LiDAR).
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from depthstream.data.synth.scenes import SCENES, SceneModel, build_scene


@dataclass
class RenderedSequence:
    """A rendered synthetic sequence (all arrays on the CPU)."""

    scene: str  # "driving" | "endoscopy"
    rgb: np.ndarray  # (F, H, W, 3) uint8, left/only camera
    depth: (
        np.ndarray
    )  # (F, H, W) float32 z-depth in metres (driving) or mm (endoscopy), 0 = invalid
    rgb_right: np.ndarray | None  # (F, H, W, 3) uint8 (driving only)
    depth_right: np.ndarray | None  # (F, H, W) float32
    K: np.ndarray  # (3, 3) float64 intrinsics at (H, W)
    poses: np.ndarray  # (F, 4, 4) float64 T_world_cam of the left camera
    baseline: float | None  # 0.54 for driving, None for endoscopy
    unit: str  # "m" or "mm"
    scene_model: object  # the scene, so others can cast more rays into it (velodyne simulation)


def to_uint8(image: Tensor) -> Tensor:
    """Round a ``[0, 1]`` float image to uint8 (values outside are clipped)."""
    return (image.clamp(0.0, 1.0) * 255.0 + 0.5).to(torch.uint8)


@contextmanager
def _view_parallelism(device: torch.device):
    """On CPU, render views in ``min(2, torch.get_num_threads())`` Python threads with a
    single intra-op thread each (restored afterwards), instead of splitting every small op
    across cores: the renderer is many small tensor ops, where OpenMP synchronisation
    costs more than it saves (and collapses when the cores are shared). Yields the number
    of worker threads."""
    if device.type != "cpu":
        yield 1
        return
    previous = torch.get_num_threads()
    workers = max(1, min(2, previous))
    torch.set_num_threads(1)
    try:
        yield workers
    finally:
        torch.set_num_threads(previous)


def render_sequence(
    scene: str,
    num_frames: int,
    height: int,
    width: int,
    seed: int,
    device: str | torch.device = "cpu",
    progress: bool = False,
    lighting: bool = True,
    speed: float | None = None,
    lowfreq_texture: float | None = None,
    rotation_scale: float | None = None,
) -> RenderedSequence:
    """Render ``num_frames`` frames of the synthetic ``scene``.

    The result is a deterministic function of ``(scene, num_frames, height, width, seed,
    lighting)``; the layout and trajectory of a shorter sequence are the start of those of
    a longer one with the same seed.

    Args:
        scene: ``"driving"`` or ``"endoscopy"``.
        num_frames: number of frames ``F``.
        height, width: image size ``(H, W)``.
        seed: scene seed.
        device: where to ray-cast (``"cuda"`` when available is much faster). On CPU the
            views are rendered by up to two threads, each with one intra-op thread
            (``torch.set_num_threads`` is set to 1 while rendering and restored after).
        progress: show a progress bar over frames.
        lighting: ``False`` renders albedo (no shading, highlights, haze or vignetting).
        speed, lowfreq_texture: driving only (None: the defaults), see
            :func:`~depthstream.data.synth.scenes.build_scene`.
        rotation_scale: endoscopy only (None: the default 1), see
            :func:`~depthstream.data.synth.scenes.build_scene`.

    Returns:
        :class:`RenderedSequence`.

    Raises:
        ValueError: unknown scene, or a non-positive size or frame count.
    """
    if scene not in SCENES:
        raise ValueError(
            f"unknown synthetic scene {scene!r}; choose one of: {', '.join(sorted(SCENES))}"
        )
    for name, value in (("num_frames", num_frames), ("height", height), ("width", width)):
        if int(value) != value or int(value) < 1:
            raise ValueError(f"{name} must be a positive integer, got {value!r}")
    if height < 8 or width < 8:
        raise ValueError(f"image size must be at least 8x8, got {height}x{width}")
    model = build_scene(scene, seed=seed, num_frames=num_frames, device=device, speed=speed,
                        lowfreq_texture=lowfreq_texture, rotation_scale=rotation_scale)
    return render_model(model, height, width, lighting=lighting, progress=progress)


def render_model(
    model: SceneModel, height: int, width: int, lighting: bool = True, progress: bool = False
) -> RenderedSequence:
    """Render every frame of an already built scene model (see :func:`render_sequence`)."""
    num_frames = model.num_frames
    stereo = model.baseline is not None
    sides = ("left", "right") if stereo else ("left",)
    jobs = [(f, side) for f in range(num_frames) for side in sides]

    def job(item: tuple[int, str]) -> tuple[np.ndarray, np.ndarray]:
        with torch.inference_mode():
            out = model.render(item[0], item[1], height, width, lighting=lighting)
            return to_uint8(out["rgb"]).cpu().numpy(), out["depth"].float().cpu().numpy()

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=num_frames, desc=f"rendering {model.name}", unit="frame")
    results = []
    with _view_parallelism(torch.device(getattr(model, "device", "cpu"))) as workers:
        if workers > 1:
            with ThreadPoolExecutor(workers) as pool:
                for i, res in enumerate(pool.map(job, jobs)):
                    results.append(res)
                    if bar is not None and (i + 1) % len(sides) == 0:
                        bar.update(1)
        else:
            for i, item in enumerate(jobs):
                results.append(job(item))
                if bar is not None and (i + 1) % len(sides) == 0:
                    bar.update(1)
    if bar is not None:
        bar.close()
    n = len(sides)
    return RenderedSequence(
        scene=model.name,
        rgb=np.stack([r[0] for r in results[0::n]]),
        depth=np.stack([r[1] for r in results[0::n]]).astype(np.float32),
        rgb_right=np.stack([r[0] for r in results[1::n]]) if stereo else None,
        depth_right=np.stack([r[1] for r in results[1::n]]).astype(np.float32) if stereo else None,
        K=model.intrinsics(height, width),
        poses=np.stack([model.pose(f) for f in range(num_frames)]),
        baseline=model.baseline,
        unit=model.unit,
        scene_model=model,
    )


def colorize_inverse_depth(depth: np.ndarray, cmap: str = "magma") -> np.ndarray:
    """Colour-map ``1 / depth`` of a ``(H, W)`` map (normalised by its 99th percentile)
    to ``(H, W, 3)`` uint8 with matplotlib; invalid pixels (depth 0) are black."""
    import matplotlib

    valid = depth > 0
    inv = np.zeros_like(depth, dtype=np.float64)
    inv[valid] = 1.0 / depth[valid]
    top = np.percentile(inv[valid], 99) if valid.any() else 1.0
    colours = matplotlib.colormaps[cmap](np.clip(inv / max(top, 1e-12), 0.0, 1.0))[..., :3]
    colours[~valid] = 0.0
    return (colours * 255.0 + 0.5).astype(np.uint8)


def save_preview(seq: RenderedSequence, path: str, frame: int = 0) -> str:
    """Write a PNG with frame ``frame`` of ``seq`` beside its colour-mapped inverse depth
    (magma; black where depth is invalid). Returns ``path``."""
    from PIL import Image

    if not 0 <= frame < len(seq.rgb):
        raise ValueError(f"frame {frame} is outside the sequence (0..{len(seq.rgb) - 1})")
    panel = np.concatenate([seq.rgb[frame], colorize_inverse_depth(seq.depth[frame])], axis=1)
    parent = os.path.dirname(os.path.abspath(path))
    os.makedirs(parent, exist_ok=True)
    Image.fromarray(panel).save(path)
    return path
