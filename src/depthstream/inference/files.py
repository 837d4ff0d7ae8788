"""Files in, files out: depth for an image, a folder of images or a video, written beside it.

:func:`predict_path` runs a :class:`~depthstream.inference.predictor.DepthPredictor` frame by
frame, through a :class:`~depthstream.inference.streaming.Streamer` when the network is
recurrent, so this module sits above both (the predictor imports neither).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image

from depthstream.inference.predictor import DepthPredictor

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".webm")


@dataclass
class PredictionOutputs:
    """What :func:`predict_path` wrote."""

    colour: list[Path]
    raw: list[Path]
    video: Path | None = None


def iter_input_frames(path: Path) -> Iterator[tuple[str, np.ndarray]]:
    """``(name, (H, W, 3) uint8)`` for an image, every image of a folder (sorted), or a video's frames."""
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not files:
            raise FileNotFoundError(f"folder '{path}' holds no images ({', '.join(IMAGE_SUFFIXES)}).")
        for file in files:
            yield file.stem, _read_rgb(file)
    elif path.suffix.lower() in VIDEO_SUFFIXES:
        import imageio.v3 as iio

        if not path.is_file():
            raise FileNotFoundError(f"video '{path}' does not exist.")
        try:
            for i, frame in enumerate(iio.imiter(path, plugin="FFMPEG")):
                yield f"{i:06d}", np.asarray(frame)[..., :3]
        except (OSError, RuntimeError) as err:
            raise ValueError(f"video '{path}' could not be decoded ({err}).") from None
    elif path.suffix.lower() in IMAGE_SUFFIXES:
        yield path.stem, _read_rgb(path)
    else:
        raise FileNotFoundError(f"input '{path}' is not an image, a folder of images or a video file.")


def _read_rgb(path: Path) -> np.ndarray:
    if not path.is_file():
        raise FileNotFoundError(f"image '{path}' does not exist.")
    try:
        with Image.open(path) as img:
            return np.asarray(img.convert("RGB"))
    except OSError as err:
        raise ValueError(f"image '{path}' could not be read ({err}).") from None


def predict_path(
    predictor: DepthPredictor,
    source: str | Path,
    out_dir: str | Path | None = None,
    raw_format: str = "npy",
    video_fps: float = 10.0,
    progress: bool = True,
    on_frame: Callable[[str, np.ndarray, np.ndarray], None] | None = None,
) -> PredictionOutputs:
    """Predict depth for an image, a folder or a video and write the results.

    Writes, into ``out_dir`` (default: ``<input>_depth`` beside the input): a colour-mapped
    PNG per frame (``<name>_depth.png``) — or, for a video, one MP4 of input beside depth —
    and the raw metric depth per frame as ``.npy`` (float32) or 16-bit PNG (depth × 256,
    the KITTI convention). Recurrent models stream a video or folder frame by frame
    carrying their state. ``on_frame(name, rgb, depth)``, when given, sees every frame
    (e.g. :class:`~depthstream.inference.rerun_stream.RerunLogger`).
    """
    from depthstream.viz import colorize_depth, side_by_side, write_depth_png16, write_video

    if raw_format not in ("npy", "png16"):
        raise ValueError(f"raw format must be 'npy' or 'png16', got {raw_format!r}.")
    source = Path(source)
    if not source.exists():
        raise FileNotFoundError(f"input '{source}' does not exist.")
    is_video = source.is_file() and source.suffix.lower() in VIDEO_SUFFIXES
    out = Path(out_dir) if out_dir is not None else source.parent / f"{source.stem}_depth"
    out.mkdir(parents=True, exist_ok=True)
    outputs = PredictionOutputs(colour=[], raw=[])
    frames = iter_input_frames(source)
    if progress:
        from tqdm.auto import tqdm

        frames = tqdm(frames, desc="predict", unit="frame", leave=False)
    step = predictor.predict
    if predictor.stateful:
        from depthstream.inference.streaming import Streamer

        step = Streamer(predictor.model, input_size=predictor.input_size, device=predictor.device, runner=predictor.runner).step
    video_frames: list[np.ndarray] = []
    for name, rgb in frames:
        depth = step(rgb)
        if on_frame is not None:
            on_frame(name, rgb, depth)
        colour = colorize_depth(depth)
        if is_video:
            video_frames.append(side_by_side([rgb, colour]))
        else:
            path = out / f"{name}_depth.png"
            Image.fromarray(colour).save(path)
            outputs.colour.append(path)
        if raw_format == "npy":
            raw_path = out / f"{name}_depth.npy"
            np.save(raw_path, depth.astype(np.float32))
        else:
            raw_path = out / f"{name}_depth16.png"
            write_depth_png16(raw_path, depth)
        outputs.raw.append(raw_path)
    if is_video:
        outputs.video = out / f"{source.stem}_depth.mp4"
        write_video(video_frames, outputs.video, fps=video_fps)
    return outputs
