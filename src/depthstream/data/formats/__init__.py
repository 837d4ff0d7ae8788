"""Readers of the real on-disk dataset layouts, and :func:`open_layout` to pick one by name.

* ``kitti_raw``: :class:`~.kitti_raw.KittiRawLayout` (``depth_source``, ``split_dir``,
  ``velodyne_depth``, ``velodyne_duplicates``, ``pixel_convention``);
* ``kitti_stereo2015``: :class:`~.kitti_stereo2015.KittiStereo2015Layout` (``subset``,
  ``disparity``, ``split_dir``);
* ``scared``: :class:`~.scared.ScaredLayout` (``split_dir``);
* ``cityscapes``: :class:`~.cityscapes.CityscapesLayout` (``images``, ``split_dir``);
* ``video``: :class:`~.video.VideoLayout` (``intrinsics``, required; ``name``).

This module also holds the few file helpers every reader shares (PIL image decoding,
16-bit PNGs, split files), so that each missing or corrupt file raises one
:class:`~depthstream.data.formats.base.DataFormatError` naming it, the same way in every
format. They are defined *before* the reader modules are imported at the bottom, which
import them from here.
"""

from __future__ import annotations

import inspect
import re
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import numpy as np
from PIL import Image

from depthstream.data.formats.base import DataFormatError, SequenceLayout, SplitEntry, StereoRig

FORMATS = ("kitti_raw", "kitti_stereo2015", "scared", "cityscapes", "video")

_SIDES = {"l": "l", "r": "r", "2": "l", "3": "r"}
_PIL_ERRORS = (OSError, SyntaxError, ValueError, Image.DecompressionBombError)
_T = TypeVar("_T")


def check_side(side: str) -> str:
    """Validate a camera side: ``"l"`` (left, KITTI camera 2) or ``"r"`` (right, camera 3)."""
    if side not in ("l", "r"):
        raise ValueError(f"side must be 'l' or 'r', got {side!r}.")
    return side


def _with_pil_image(path: str | Path, what: str, read: Callable[[Image.Image], _T]) -> _T:
    """``read`` of the image file at ``path`` opened with PIL; a missing or undecodable file is
    a :class:`DataFormatError` naming it (``what`` says what the file is)."""
    path = Path(path)
    if not path.is_file():
        raise DataFormatError(f"{what} file '{path}' is missing.")
    try:
        with Image.open(path) as im:
            return read(im)
    except _PIL_ERRORS as err:
        raise DataFormatError(f"{what} file '{path}' is corrupt and cannot be decoded.") from err


def read_rgb(path: str | Path, what: str = "Image") -> np.ndarray:
    """Decode an image file with PIL as ``(H, W, 3)`` uint8 RGB.

    Raises:
        DataFormatError: naming ``path`` when it is missing or cannot be decoded.
    """
    return _with_pil_image(path, what, lambda im: np.asarray(im.convert("RGB"), dtype=np.uint8).copy())


def image_size(path: str | Path, what: str = "Image") -> tuple[int, int]:
    """``(H, W)`` of an image file from its header, without decoding the pixels.

    Raises:
        DataFormatError: naming ``path`` when it is missing or not an image.
    """
    width, height = _with_pil_image(path, what, lambda im: im.size)
    return height, width


def read_png_uint16(path: str | Path, what: str = "16-bit PNG") -> np.ndarray:
    """Read a single-channel 16-bit PNG (KITTI depth / disparity maps) as ``(H, W)`` uint16.

    Raises:
        DataFormatError: naming ``path`` when it is missing, corrupt or not 16-bit grayscale.
    """
    mode, array = _with_pil_image(path, what, lambda im: (im.mode, np.asarray(im)))
    if mode.startswith("I;16"):
        return array.astype(np.uint16)
    if (
        mode == "I"
        and array.ndim == 2
        and array.min(initial=0) >= 0
        and array.max(initial=0) <= 65535
    ):
        return array.astype(np.uint16)
    raise DataFormatError(
        f"{what} file '{path}' is not a single-channel 16-bit PNG (PIL mode {mode})."
    )


def numbered_files(folder: str | Path, extensions: tuple[str, ...], what: str) -> list[Path]:
    """Files of ``folder`` whose stem is an integer and whose suffix is in ``extensions``,
    sorted by that integer.

    Raises:
        DataFormatError: naming ``folder`` when it is missing or holds no such file.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise DataFormatError(f"{what} folder '{folder}' is missing.")
    files = [p for p in folder.iterdir() if p.suffix.lower() in extensions and p.stem.isdigit()]
    if not files:
        raise DataFormatError(f"{what} folder '{folder}' holds no {'/'.join(extensions)} files.")
    return sorted(files, key=lambda p: int(p.stem))


def read_split_file(path: str | Path) -> list[tuple[str, int, str, int]]:
    """Parse a split file in the monodepth2 / AF-SfMLearner convention.

    Each non-empty line is ``<sequence> <frame> <side>`` separated by any whitespace
    (monodepth2 uses spaces, AF-SfMLearner's ``splits/endovis`` uses tabs); ``side`` is
    ``l``/``r`` (or ``2``/``3``) and may be omitted (``l``). ``frame`` is the number in the
    file name, not yet mapped to a layout frame index.

    Returns:
        ``(sequence, frame_number, side, line_number)`` per entry.

    Raises:
        DataFormatError: naming the file (and line) when it is missing or malformed.
    """
    path = Path(path)
    if not path.is_file():
        raise DataFormatError(f"Split file '{path}' is missing.")
    entries = []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        fields = line.split()
        if not fields:
            continue
        if len(fields) not in (2, 3) or not re.fullmatch(r"-?\d+", fields[1]):
            raise DataFormatError(
                f"Split file '{path}' line {number} is not '<sequence> <frame> <side>': {line!r}."
            )
        side = _SIDES.get(fields[2] if len(fields) == 3 else "l")
        if side is None:
            raise DataFormatError(
                f"Split file '{path}' line {number} has side {fields[2]!r}, not l or r."
            )
        entries.append((fields[0], int(fields[1]), side, number))
    return entries


#: the split names whose frames must not be scored as another split's
SPLIT_NAMES = ("train", "val", "test")


def held_out_note(layout: SequenceLayout, name: str) -> str | None:
    """Check that split ``name`` is held out from the other splits of ``layout``.

    Every other split of :data:`SPLIT_NAMES` that the layout has (a missing or unreadable
    split file is skipped) is compared frame by frame (sequence and frame, either side).

    Returns:
        None when no sequence is shared; one sentence when sequences are shared but frames
        are not (a split by frame range, as ``depthstream synth`` writes for fewer than three
        sequences), naming the sequences.

    Raises:
        ValueError: one sentence when ``name`` holds frames of another split: a score on
            them would be measured on training or validation frames.
    """
    entries = layout.split(name)
    frames = {(e.sequence, e.frame) for e in entries}
    sequences = {e.sequence for e in entries}
    notes = []
    for other in SPLIT_NAMES:
        if other == name:
            continue
        try:
            other_entries = layout.split(other)
        except DataFormatError:
            continue
        shared = frames & {(e.sequence, e.frame) for e in other_entries}
        if shared:
            seq, frame = min(shared)
            raise ValueError(
                f"The {name} split shares {len(shared)} of its {len(frames)} frames with the "
                f"{other} split (e.g. '{seq}' frame {frame}), so no {name} score is reported: "
                f"hold out other sequences (three or more) or frame ranges in the split files."
            )
        common = sorted(sequences & {e.sequence for e in other_entries})
        if common:
            notes.append(f"{other} ({', '.join(common)})")
    if not notes:
        return None
    return (
        f"The {name} split is split by frame range, not by sequence: it shares sequences with "
        f"{' and '.join(notes)}, but no frames."
    )


def open_layout(format: str, root: str | Path, **kwargs) -> SequenceLayout:
    """Open the dataset at ``root`` with the reader for ``format`` (see the module table).

    ``split_dir`` and ``depth_source`` (the ``data`` config fields every format is given)
    are dropped for readers that do not take them; an empty ``split_dir`` means the
    default ``<root>/splits``. Other keyword arguments go to the reader unchanged.

    Raises:
        ValueError: when ``format`` is not one of :data:`FORMATS`.
    """
    if format not in FORMATS:
        raise ValueError(
            f"Unknown dataset format {format!r}; expected one of {', '.join(FORMATS)}."
        )
    cls = {
        "kitti_raw": KittiRawLayout,
        "kitti_stereo2015": KittiStereo2015Layout,
        "scared": ScaredLayout,
        "cityscapes": CityscapesLayout,
        "video": VideoLayout,
    }[format]
    if kwargs.get("split_dir") in ("", None):
        kwargs.pop("split_dir", None)
    accepted = inspect.signature(cls).parameters
    for common in ("split_dir", "depth_source"):
        if common in kwargs and common not in accepted:
            kwargs.pop(common)
    return cls(root, **kwargs)


from depthstream.data.formats.cityscapes import CityscapesLayout  # noqa: E402
from depthstream.data.formats.kitti_raw import KittiRawLayout  # noqa: E402
from depthstream.data.formats.kitti_stereo2015 import KittiStereo2015Layout  # noqa: E402
from depthstream.data.formats.scared import ScaredLayout  # noqa: E402
from depthstream.data.formats.video import VideoLayout  # noqa: E402

__all__ = [
    "FORMATS",
    "CityscapesLayout",
    "DataFormatError",
    "KittiRawLayout",
    "KittiStereo2015Layout",
    "ScaredLayout",
    "SequenceLayout",
    "SplitEntry",
    "StereoRig",
    "VideoLayout",
    "SPLIT_NAMES",
    "held_out_note",
    "open_layout",
    "image_size",
    "read_png_uint16",
    "read_rgb",
    "read_split_file",
]
