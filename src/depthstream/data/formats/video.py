"""A plain video file (mp4, avi, mov, mkv, webm via imageio-ffmpeg) or a folder of images as
one sequence, for prediction and streaming on a user's own footage.

The user gives the intrinsics at the native resolution, as ``(fx, fy, cx, cy)``, a ``(3, 3)``
array, or the path of a text file holding the 3x3 matrix (``numpy.loadtxt`` format). There
is no depth, pose, stereo rig or split file: every split is all frames, in order.

An image folder's frames are its ``.png`` / ``.jpg`` / ``.jpeg`` files sorted by name
(numbers compared as numbers, so ``frame2`` precedes ``frame10``), read with PIL. A video's
frames are decoded with imageio's ffmpeg plugin; the reader is opened lazily and is not
pickled, so a layout can go to DataLoader workers.
"""

from __future__ import annotations

import re
from pathlib import Path

import imageio.v2 as imageio
import numpy as np

from depthstream.data.formats import check_side, read_rgb
from depthstream.data.formats.base import DataFormatError, SplitEntry, StereoRig

VIDEO_EXTENSIONS = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v")
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg")


def _reason(err: Exception) -> str:
    """The first line of an imageio / ffmpeg error (the rest is ffmpeg's banner)."""
    lines = str(err).strip().splitlines()
    return lines[0] if lines else type(err).__name__


def _natural_key(path: Path) -> list:
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", path.name)]


def parse_intrinsics(intrinsics) -> np.ndarray:
    """``(3, 3)`` float64 K from ``(fx, fy, cx, cy)``, a 3x3 array or a 3x3 text file path.

    Raises:
        DataFormatError: naming the file when it is missing or not a 3x3 matrix.
        ValueError: when the values are not 4 numbers / a 3x3 matrix with positive focals.
    """
    if isinstance(intrinsics, (str, Path)):
        path = Path(intrinsics)
        if not path.is_file():
            raise DataFormatError(f"Intrinsics file '{path}' is missing.")
        try:
            K = np.loadtxt(path, dtype=np.float64, ndmin=2)
        except ValueError as err:
            raise DataFormatError(
                f"Intrinsics file '{path}' is not a 3x3 matrix of numbers ({err})."
            ) from err
        if K.shape != (3, 3):
            raise DataFormatError(
                f"Intrinsics file '{path}' holds a {K.shape[0]}x{K.shape[1]} matrix, not 3x3."
            )
    else:
        values = np.asarray(intrinsics, dtype=np.float64)
        if values.shape == (4,):
            fx, fy, cx, cy = values
            K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        elif values.shape == (3, 3):
            K = values.copy()
        else:
            raise ValueError(
                f"intrinsics must be (fx, fy, cx, cy), a 3x3 matrix or a file, got shape {values.shape}."
            )
    if not (K[0, 0] > 0 and K[1, 1] > 0 and np.isfinite(K).all()):
        raise ValueError(
            f"intrinsics need positive finite focal lengths, got fx={K[0, 0]}, fy={K[1, 1]}."
        )
    return K


class VideoLayout:
    """One video file or image folder as a single sequence.

    Args:
        root: the video file or the image folder.
        intrinsics: ``(fx, fy, cx, cy)``, a 3x3 matrix or a 3x3 text file, native resolution.
        name: the sequence name (default: the file / folder name without suffix).
    """

    def __init__(self, root: str | Path, intrinsics=None, name: str | None = None) -> None:
        path = Path(root)
        self.root = str(root)
        if intrinsics is None:
            raise DataFormatError(
                f"the video or image folder '{root}' needs camera intrinsics at its native resolution: set "
                "data.layout_args={intrinsics: [fx, fy, cx, cy]} (or a 3x3 matrix [[fx, 0, cx], [0, fy, cy], "
                "[0, 0, 1]], or the path of a 3x3 text file)."
            )
        self.K = parse_intrinsics(intrinsics)
        self.name = name or path.stem
        self._reader = None
        self._count: int | None = None
        if path.is_dir():
            self._files = sorted(
                (p for p in path.iterdir() if p.suffix.lower() in IMAGE_EXTENSIONS),
                key=_natural_key,
            )
            if not self._files:
                raise DataFormatError(f"Image folder '{path}' holds no .png/.jpg files.")
            self._count = len(self._files)
        elif path.is_file():
            if path.suffix.lower() not in VIDEO_EXTENSIONS:
                raise DataFormatError(
                    f"Video file '{path}' has suffix {path.suffix!r}, not one of {', '.join(VIDEO_EXTENSIONS)}."
                )
            self._files = None
        else:
            raise DataFormatError(f"Video file or image folder '{path}' is missing.")

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_reader"] = None
        return state

    def _video(self):
        if self._reader is None:
            try:
                self._reader = imageio.get_reader(self.root, format="FFMPEG")
            except Exception as err:  # imageio / ffmpeg raise several types on bad files
                raise DataFormatError(
                    f"Video file '{self.root}' cannot be decoded ({_reason(err)})."
                ) from err
        return self._reader

    def _check(self, sequence: str) -> None:
        if sequence != self.name:
            raise ValueError(
                f"Unknown sequence {sequence!r}; this video layout holds only {self.name!r}."
            )

    def sequences(self) -> list[str]:
        """``[name]``."""
        return [self.name]

    def num_frames(self, sequence: str) -> int:
        """Number of images, or of decoded video frames (ffmpeg counts them exactly)."""
        self._check(sequence)
        if self._count is None:
            try:
                self._count = int(self._video().count_frames())
            except DataFormatError:
                raise
            except Exception as err:
                raise DataFormatError(
                    f"Video file '{self.root}' cannot be decoded ({_reason(err)})."
                ) from err
        return self._count

    def image(self, sequence: str, frame: int, side: str = "l") -> np.ndarray:
        """``(H0, W0, 3)`` uint8 RGB of frame ``frame``."""
        self._check(sequence)
        if check_side(side) != "l":
            raise ValueError("A video layout has only the left ('l') view.")
        if not 0 <= frame < self.num_frames(sequence):
            raise ValueError(
                f"Frame {frame} is out of range for '{self.root}' ({self.num_frames(sequence)} frames)."
            )
        if self._files is not None:
            return read_rgb(self._files[frame], "Image")
        try:
            data = np.asarray(self._video().get_data(frame))
        except Exception as err:
            raise DataFormatError(
                f"Video file '{self.root}' frame {frame} cannot be decoded ({_reason(err)})."
            ) from err
        if data.ndim == 2:
            data = np.repeat(data[..., None], 3, axis=2)
        return np.ascontiguousarray(data[..., :3], dtype=np.uint8)

    def intrinsics(self, sequence: str, side: str = "l") -> np.ndarray:
        """The user's ``(3, 3)`` K."""
        self._check(sequence)
        return self.K.copy()

    def depth(self, sequence: str, frame: int, side: str = "l") -> np.ndarray | None:
        """None: a video has no ground truth."""
        return None

    def pose(self, sequence: str, frame: int) -> np.ndarray | None:
        """None: a video has no poses."""
        return None

    def stereo(self, sequence: str) -> StereoRig | None:
        """None: monocular."""
        return None

    def split(self, name: str) -> list[SplitEntry]:
        """Every frame, in order, whatever ``name``."""
        return [SplitEntry(self.name, k, "l") for k in range(self.num_frames(self.name))]
