"""The interface every on-disk layout reader offers (KITTI raw, KITTI stereo 2015, SCARED, video).

A *layout* is a read-only view of a dataset folder as sequences of frames. Datasets
(:mod:`depthstream.data.sequences`) cut samples from any layout through this interface
alone, so a new format is one new reader and nothing else.

Arrays are numpy at the files' native resolution; depth is in the dataset's unit
(metres for KITTI, millimetres for SCARED), 0 where invalid.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


class DataFormatError(ValueError):
    """A dataset file is missing or corrupt; the message names the file."""


@dataclass(frozen=True)
class SplitEntry:
    """One line of a split file: ``<sequence> <frame> <side>`` (monodepth2 convention)."""

    sequence: str
    frame: int
    side: str = "l"  # "l" (camera 2) or "r" (camera 3)


@dataclass(frozen=True)
class StereoRig:
    """Rectified stereo calibration: ``T_right_left`` maps left-camera points to the right camera."""

    T_right_left: np.ndarray  # (4, 4)
    baseline: float  # metres (dataset unit)


class SequenceLayout(Protocol):
    """What every format reader provides."""

    root: str

    def sequences(self) -> list[str]:
        """Names of all sequences, sorted."""

    def num_frames(self, sequence: str) -> int:
        """Number of frames in ``sequence``; frames are indexed 0..n-1."""

    def image(self, sequence: str, frame: int, side: str = "l") -> np.ndarray:
        """``(H0, W0, 3)`` uint8 RGB."""

    def intrinsics(self, sequence: str, side: str = "l") -> np.ndarray:
        """``(3, 3)`` float64 intrinsics at the native image resolution."""

    def depth(self, sequence: str, frame: int, side: str = "l") -> np.ndarray | None:
        """``(H0, W0)`` float32 ground-truth depth (0 = invalid), or None if the layout has none."""

    def pose(self, sequence: str, frame: int) -> np.ndarray | None:
        """``(4, 4)`` camera-to-world pose of the (left) camera, or None if unknown."""

    def stereo(self, sequence: str) -> StereoRig | None:
        """The stereo rig of ``sequence``, or None for monocular data."""

    def split(self, name: str) -> list[SplitEntry]:
        """Entries of the split file ``<name>_files.txt`` (train / val / test)."""
