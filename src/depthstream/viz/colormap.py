"""Pictures of depth: colour maps, error maps, panels, videos and 16-bit depth PNGs.

Colour maps come from matplotlib, videos from imageio-ffmpeg, PNG files from Pillow;
this module only chooses normalisations and layouts.

* :func:`colorize_depth` maps *inverse* depth, normalised monodepth2-style (``test_simple.py``:
  ``vmax = percentile(disp, 95)``), so near is bright and far is dark with ``magma``.
* 16-bit PNG depth follows the KITTI depth benchmark: ``uint16 = round(depth * 256)``,
  0 = invalid.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
import torch
from PIL import Image

from depthstream.core.images import image_to_tensor


def _to_numpy_2d(array: Any, name: str) -> np.ndarray:
    if isinstance(array, torch.Tensor):
        array = array.detach().float().cpu().numpy()
    out = np.asarray(array, dtype=np.float64)
    while out.ndim > 2 and out.shape[0] == 1:
        out = out[0]
    if out.ndim != 2:
        raise ValueError(f"{name} must be an (H, W) map, got shape {tuple(out.shape)}.")
    return out


def _valid(depth: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore"):
        return np.isfinite(depth) & (depth > 0)


def _apply_cmap(values01: np.ndarray, valid: np.ndarray, cmap: str, invalid_color) -> np.ndarray:
    rgba = matplotlib.colormaps[cmap](np.clip(values01, 0.0, 1.0))
    rgb = (rgba[..., :3] * 255.0 + 0.5).astype(np.uint8)
    rgb[~valid] = np.asarray(invalid_color, dtype=np.uint8)
    return rgb


def disparity_range(depth: Any, vmin: float | None = None, vmax: float | None = None) -> tuple[float, float]:
    """The inverse-depth range ``(disp_lo, disp_hi)`` that :func:`colorize_depth` normalises by.

    With ``vmin`` / ``vmax`` (depths) given: ``(1 / vmax, 1 / vmin)``. Otherwise monodepth2's
    choice on the valid pixels: ``(min(disp), percentile(disp, 95))``.
    """
    d = _to_numpy_2d(depth, "depth")
    valid = _valid(d)
    disp = 1.0 / d[valid] if valid.any() else np.array([1.0])
    lo = 1.0 / vmax if vmax is not None else float(disp.min())
    hi = 1.0 / vmin if vmin is not None else float(np.percentile(disp, 95))
    if hi <= lo:
        hi = lo + 1e-6
    return lo, hi


def colorize_depth(
    depth: Any,
    vmin: float | None = None,
    vmax: float | None = None,
    cmap: str = "magma",
    invalid_color: tuple[int, int, int] = (0, 0, 0),
) -> np.ndarray:
    """Colour-map inverse depth (monodepth2 style): near is bright, far is dark.

    ``disp = 1 / depth`` is normalised to ``[0, 1]`` over ``(1 / vmax, 1 / vmin)`` when the
    depth limits are given, else over ``(min(disp), percentile(disp, 95))`` (monodepth2's
    ``test_simple.py``), clipped, and mapped through the matplotlib colour map.

    Args:
        depth: ``(H, W)`` (or ``(1, H, W)``) depth, numpy or tensor; ``<= 0`` or non-finite = invalid.
        vmin: depth shown with the brightest colour (and anything nearer).
        vmax: depth shown with the darkest colour (and anything farther).
        cmap: matplotlib colour-map name.
        invalid_color: RGB of invalid pixels.

    Returns:
        ``(H, W, 3)`` uint8 RGB.
    """
    d = _to_numpy_2d(depth, "depth")
    valid = _valid(d)
    lo, hi = disparity_range(d, vmin, vmax)
    disp = np.zeros_like(d)
    disp[valid] = 1.0 / d[valid]
    return _apply_cmap((disp - lo) / (hi - lo), valid, cmap, invalid_color)


def abs_rel_error(pred: Any, gt: Any) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel ``|pred - gt| / gt`` and the mask of valid GT (``gt > 0``); ``(H, W)`` each."""
    p = _to_numpy_2d(pred, "pred")
    g = _to_numpy_2d(gt, "gt")
    if p.shape != g.shape:
        raise ValueError(f"prediction shape {p.shape} differs from ground truth {g.shape}.")
    valid = _valid(g) & np.isfinite(p)
    err = np.zeros_like(g)
    err[valid] = np.abs(p[valid] - g[valid]) / g[valid]
    return err, valid


def error_map(
    pred: Any,
    gt: Any,
    vmax: float | None = None,
    cmap: str = "inferno",
    invalid_color: tuple[int, int, int] = (0, 0, 0),
) -> np.ndarray:
    """Colour-mapped absolute relative error ``|pred - gt| / gt``; brighter = larger error.

    Args:
        pred: ``(H, W)`` predicted depth.
        gt: ``(H, W)`` ground truth, ``<= 0`` = invalid (drawn with ``invalid_color``).
        vmax: error shown with the brightest colour; default the 95th percentile of the
            valid errors (so sparse outliers do not wash out the map).
        cmap: matplotlib colour-map name.

    Returns:
        ``(H, W, 3)`` uint8 RGB.
    """
    err, valid = abs_rel_error(pred, gt)
    if vmax is None:
        vmax = float(np.percentile(err[valid], 95)) if valid.any() else 1.0
    vmax = max(vmax, 1e-6)
    return _apply_cmap(err / vmax, valid, cmap, invalid_color)


def _to_uint8_rgb(image: Any) -> np.ndarray:
    if isinstance(image, torch.Tensor):
        image = image.detach().float().cpu().numpy()
        if image.ndim == 3 and image.shape[0] in (1, 3):
            image = np.moveaxis(image, 0, -1)
    arr = np.asarray(image)
    if arr.ndim == 2:
        arr = arr[..., None]
    if arr.ndim != 3 or arr.shape[-1] not in (1, 3, 4):
        raise ValueError(f"expected an (H, W, 3) or (H, W) image, got shape {arr.shape}.")
    arr = arr[..., :3]
    if arr.shape[-1] == 1:
        arr = np.repeat(arr, 3, axis=-1)
    if arr.dtype != np.uint8:
        arr = (np.clip(arr.astype(np.float64), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    return arr


def side_by_side(images: list[Any], vertical: bool = False) -> np.ndarray:
    """One panel of images next to each other (or stacked with ``vertical=True``).

    Images may be uint8 or float in ``[0, 1]``, ``(H, W, 3)``, ``(H, W)`` or ``(3, H, W)``
    tensors; each is resized (bilinear, Pillow) to the first image's height (width when
    vertical), keeping its aspect ratio.

    Returns:
        ``(H, sum W, 3)`` (or ``(sum H, W, 3)``) uint8.
    """
    if not images:
        raise ValueError("side_by_side needs at least one image.")
    arrs = [_to_uint8_rgb(im) for im in images]
    h0, w0 = arrs[0].shape[:2]
    out = []
    for a in arrs:
        h, w = a.shape[:2]
        if vertical and w != w0:
            a = np.asarray(Image.fromarray(a).resize((w0, max(1, round(h * w0 / w))), Image.BILINEAR))
        elif not vertical and h != h0:
            a = np.asarray(Image.fromarray(a).resize((max(1, round(w * h0 / h)), h0), Image.BILINEAR))
        out.append(a)
    return np.concatenate(out, axis=0 if vertical else 1)


def write_video(frames: Iterable[np.ndarray], path: str | Path, fps: float = 10) -> int:
    """Write RGB frames as an H.264 MP4 (libx264, yuv420p) with imageio-ffmpeg.

    yuv420p needs even dimensions: odd frames are padded by one replicated row / column
    (never rescaled). All frames must have the first frame's size.

    Args:
        frames: ``(H, W, 3)`` uint8 (or float in [0, 1]) frames, a list or any iterator.
        path: output ``.mp4`` path (parent folders are created).
        fps: frames per second.

    Returns:
        The number of frames written.
    """
    import imageio.v2 as imageio

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    count = 0
    shape = None
    writer = None
    try:
        for frame in frames:
            f = _to_uint8_rgb(frame)
            if shape is None:
                shape = f.shape
                writer = imageio.get_writer(
                    str(path), format="FFMPEG", mode="I", fps=fps, codec="libx264",
                    pixelformat="yuv420p", macro_block_size=1,
                )
            elif f.shape != shape:
                raise ValueError(f"video frame {count} has shape {f.shape}, the first had {shape}.")
            pad_h, pad_w = f.shape[0] % 2, f.shape[1] % 2
            if pad_h or pad_w:
                f = np.pad(f, ((0, pad_h), (0, pad_w), (0, 0)), mode="edge")
            writer.append_data(f)
            count += 1
    finally:
        if writer is not None:
            writer.close()
    if count == 0:
        raise ValueError(f"no frames to write to '{path}'.")
    return count


def write_depth_png16(path: str | Path, depth: Any, scale: float = 256.0) -> Path:
    """Save depth as a 16-bit PNG, KITTI convention: ``round(depth * scale)``, 0 = invalid.

    Invalid (``<= 0`` or non-finite) pixels become 0; values beyond ``65535 / scale`` saturate.

    Args:
        path: output ``.png``.
        depth: ``(H, W)`` depth.
        scale: counts per depth unit (256 for KITTI).
    """
    d = _to_numpy_2d(depth, "depth")
    valid = _valid(d)
    out = np.zeros(d.shape, dtype=np.uint16)
    out[valid] = np.clip(np.round(d[valid] * scale), 1, 65535).astype(np.uint16)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(out).save(path)
    return path


def read_depth_png16(path: str | Path, scale: float = 256.0) -> np.ndarray:
    """Read a 16-bit depth PNG (KITTI convention) as ``(H, W)`` float32 ``uint16 / scale``, 0 = invalid.

    Decoding is :func:`depthstream.data.formats.read_png_uint16` (the readers' helper).

    Raises:
        DataFormatError: the file is missing, unreadable or not a 16-bit single-channel PNG.
    """
    from depthstream.data.formats import read_png_uint16

    return (read_png_uint16(path, "Depth PNG").astype(np.float32) / np.float32(scale)).astype(np.float32)


def tensorboard_panel(image: Any, pred_depth: Any, gt_depth: Any | None = None) -> torch.Tensor:
    """Input / prediction / GT / abs-rel error stacked vertically, for ``SummaryWriter.add_image``.

    Prediction and GT share the prediction's colour normalisation (so colours compare);
    the error map is :func:`error_map` (brighter = larger ``|pred - gt| / gt``, black = no GT).
    Without GT the panel holds input and prediction only.

    Args:
        image: ``(3, H, W)`` tensor in [0, 1] (or an ``(H, W, 3)`` array).
        pred_depth: ``(1, H, W)`` or ``(H, W)`` depth.
        gt_depth: ``(1, H, W)`` or ``(H, W)`` depth at the same resolution, 0 = invalid, or None.

    Returns:
        ``(3, 4H, W)`` (``(3, 2H, W)`` without GT) float32 tensor in [0, 1].
    """
    rgb = _to_uint8_rgb(image)
    pred = _to_numpy_2d(pred_depth, "pred_depth")
    if pred.shape != rgb.shape[:2]:
        raise ValueError(f"prediction shape {pred.shape} differs from the image {rgb.shape[:2]}.")
    lo, hi = disparity_range(pred)
    vmin, vmax = 1.0 / hi, 1.0 / lo
    rows = [rgb, colorize_depth(pred, vmin=vmin, vmax=vmax)]
    if gt_depth is not None:
        gt = _to_numpy_2d(gt_depth, "gt_depth")
        rows += [colorize_depth(gt, vmin=vmin, vmax=vmax), error_map(pred, gt)]
    panel = side_by_side(rows, vertical=True)
    return image_to_tensor(panel)
