"""Cityscapes stereo as downloaded (``leftImg8bit``, ``rightImg8bit``, ``camera``, ``disparity``).

The stereo paper pretrains its Table 2 models on Cityscapes' rectified stereo pairs, as
Godard et al. did. Layout under ``root`` (the official zips extracted into one folder)::

    leftImg8bit/<split>/<city>/<city>_<seq>_<frame>_leftImg8bit.png     left colour (8 bit)
    rightImg8bit/<split>/<city>/<city>_<seq>_<frame>_rightImg8bit.png   right colour
    camera/<split>/<city>/<city>_<seq>_<frame>_camera.json              {"extrinsic": {"baseline": m, ...},
                                                                         "intrinsic": {"fx", "fy", "u0", "v0"}}
    disparity/<split>/<city>/<city>_<seq>_<frame>_disparity.png         uint16 p: d = (p - 1) / 256 px, p = 0 invalid

``<split>`` is ``train``, ``val``, ``test`` (or ``train_extra``), ``<seq>`` and ``<frame>`` are six
digits. The ``*_sequence`` packages (``leftImg8bit_sequence`` / ``rightImg8bit_sequence``, 30
frames around each annotated one) have the same names: pass ``images="sequence"``.

A *sequence* is one ``<split>/<city>/<city>_<seq>`` snippet; its frames are the frame
numbers present, in order (one in the standard package, 30 in the sequence package).
Depth = ``fx · baseline / d`` in metres where a disparity map exists (the annotated frames),
else None; the disparity maps come from SGM, so they are a reference, not laser ground truth.
Cityscapes has no camera poses. Without a ``<split_dir>/<name>_files.txt``, ``split(name)``
is every frame of the ``<name>`` folder, left view. Godard et al. crop the bottom fifth of
each image (the ego car's bonnet) before training; do that with the augmentation crop or a
pre-processing step, the reader returns the images as stored.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from depthstream.data.formats import check_side, read_png_uint16, read_rgb, read_split_file
from depthstream.data.formats.base import DataFormatError, SplitEntry, StereoRig

_NAME = re.compile(r"^(?P<city>.+)_(?P<seq>\d{6})_(?P<frame>\d{6})_leftImg8bit\.png$")
IMAGE_PACKAGES = ("standard", "sequence")


class CityscapesLayout:
    """Cityscapes' rectified stereo pairs as snippets ``<split>/<city>/<city>_<seq>``.

    Args:
        root: folder holding ``leftImg8bit/`` (``leftImg8bit_sequence/``), ``rightImg8bit/``,
            ``camera/`` and, optionally, ``disparity/``.
        images: ``"standard"`` (``leftImg8bit``) or ``"sequence"`` (``leftImg8bit_sequence``).
        split_dir: folder of optional ``<name>_files.txt`` (default ``<root>/splits``).
    """

    def __init__(
        self, root: str | Path, images: str = "standard", split_dir: str | Path | None = None
    ) -> None:
        if images not in IMAGE_PACKAGES:
            raise ValueError(f"images must be 'standard' or 'sequence', got {images!r}.")
        self.root = str(root)
        suffix = "" if images == "standard" else "_sequence"
        self._left = Path(root) / f"leftImg8bit{suffix}"
        self._right = Path(root) / f"rightImg8bit{suffix}"
        self.split_dir = Path(split_dir) if split_dir else Path(root) / "splits"
        if not self._left.is_dir():
            raise DataFormatError(f"Cityscapes image folder '{self._left}' is missing.")
        frames: dict[str, list[int]] = {}
        for path in self._left.glob("*/*/*_leftImg8bit.png"):
            match = _NAME.match(path.name)
            if match is None:
                continue
            split, city = path.parent.parent.name, path.parent.name
            name = f"{split}/{city}/{match['city']}_{match['seq']}"
            frames.setdefault(name, []).append(int(match["frame"]))
        if not frames:
            raise DataFormatError(
                f"Cityscapes image folder '{self._left}' holds no "
                "<split>/<city>/<city>_<seq>_<frame>_leftImg8bit.png files."
            )
        self._frames = {name: sorted(numbers) for name, numbers in sorted(frames.items())}
        self._camera: dict[tuple[str, int], dict] = {}

    # ----------------------------------------------------------------- paths
    def _number(self, sequence: str, frame: int) -> int:
        if sequence not in self._frames:
            raise DataFormatError(
                f"Cityscapes sequence '{sequence}' has no images under '{self._left}'."
            )
        numbers = self._frames[sequence]
        if not 0 <= frame < len(numbers):
            raise ValueError(
                f"Cityscapes sequence '{sequence}' has frames 0..{len(numbers) - 1}, got {frame}."
            )
        return numbers[frame]

    def _path(self, folder: Path, sequence: str, frame: int, kind: str, ext: str = "png") -> Path:
        number = self._number(sequence, frame)
        return folder / f"{sequence}_{number:06d}_{kind}.{ext}"

    def image_path(self, sequence: str, frame: int, side: str = "l") -> Path:
        """``leftImg8bit/...`` or ``rightImg8bit/...`` of the frame."""
        if check_side(side) == "l":
            return self._path(self._left, sequence, frame, "leftImg8bit")
        return self._path(self._right, sequence, frame, "rightImg8bit")

    def camera_path(self, sequence: str, frame: int) -> Path:
        """``camera/<split>/<city>/<city>_<seq>_<frame>_camera.json``."""
        return self._path(Path(self.root) / "camera", sequence, frame, "camera", "json")

    def disparity_path(self, sequence: str, frame: int) -> Path:
        """``disparity/<split>/<city>/<city>_<seq>_<frame>_disparity.png``."""
        return self._path(Path(self.root) / "disparity", sequence, frame, "disparity")

    def _camera_json(self, sequence: str, frame: int) -> dict:
        key = (sequence, frame)
        if key not in self._camera:
            path = self.camera_path(sequence, frame)
            if not path.is_file():
                raise DataFormatError(f"Cityscapes camera file '{path}' is missing.")
            try:
                data = json.loads(path.read_text())
                intrinsic, extrinsic = data["intrinsic"], data["extrinsic"]
                values = {k: float(intrinsic[k]) for k in ("fx", "fy", "u0", "v0")}
                values["baseline"] = float(extrinsic["baseline"])
            except (ValueError, KeyError, TypeError) as err:
                raise DataFormatError(
                    f"Cityscapes camera file '{path}' lacks intrinsic fx, fy, u0, v0 or extrinsic baseline."
                ) from err
            if values["baseline"] <= 0 or values["fx"] <= 0:
                raise DataFormatError(
                    f"Cityscapes camera file '{path}' has a non-positive focal length or baseline."
                )
            self._camera[key] = values
        return self._camera[key]

    # ------------------------------------------------------------- protocol
    def sequences(self) -> list[str]:
        """``<split>/<city>/<city>_<seq>`` names, sorted."""
        return list(self._frames)

    def num_frames(self, sequence: str) -> int:
        """Frame numbers present for the snippet."""
        self._number(sequence, 0)
        return len(self._frames[sequence])

    def image(self, sequence: str, frame: int, side: str = "l") -> np.ndarray:
        """``(H0, W0, 3)`` uint8 RGB of the left or right image."""
        return read_rgb(self.image_path(sequence, frame, side), "Cityscapes image")

    def intrinsics(self, sequence: str, side: str = "l") -> np.ndarray:
        """``(3, 3)`` from the first frame's ``camera.json`` (both rectified views share it)."""
        check_side(side)
        c = self._camera_json(sequence, 0)
        return np.array([[c["fx"], 0.0, c["u0"]], [0.0, c["fy"], c["v0"]], [0.0, 0.0, 1.0]])

    def disparity_map(self, sequence: str, frame: int) -> np.ndarray | None:
        """``(H0, W0)`` float32 disparity in pixels, ``(p - 1) / 256`` (0 = invalid), or None
        where the frame has no disparity file."""
        path = self.disparity_path(sequence, frame)
        if not path.is_file():
            return None
        raw = read_png_uint16(path, "Cityscapes disparity PNG").astype(np.float32)
        return np.where(raw > 0, (raw - 1.0) / 256.0, 0.0).astype(np.float32)

    def depth(self, sequence: str, frame: int, side: str = "l") -> np.ndarray | None:
        """``(H0, W0)`` float32 depth ``fx · B / d`` (m, 0 = invalid) of the left view, or None."""
        if check_side(side) != "l":
            return None
        disparity = self.disparity_map(sequence, frame)
        if disparity is None:
            return None
        c = self._camera_json(sequence, frame)
        depth = np.zeros_like(disparity)
        valid = disparity > 0
        depth[valid] = c["fx"] * c["baseline"] / disparity[valid]
        return depth

    def pose(self, sequence: str, frame: int) -> np.ndarray | None:
        """None: Cityscapes has no camera poses."""
        return None

    def stereo(self, sequence: str) -> StereoRig | None:
        """The rectified rig: the right camera at ``+baseline`` along x."""
        baseline = self._camera_json(sequence, 0)["baseline"]
        T = np.eye(4)
        T[0, 3] = -baseline
        return StereoRig(T_right_left=T, baseline=baseline)

    def split(self, name: str) -> list[SplitEntry]:
        """``<split_dir>/<name>_files.txt`` (``<sequence> <frame index> <side>``); without
        it, every frame of the ``<name>/`` folder, left."""
        path = self.split_dir / f"{name}_files.txt"
        if not path.is_file():
            entries = [
                SplitEntry(s, f, "l")
                for s in self._frames
                if s.split("/", 1)[0] == name
                for f in range(len(self._frames[s]))
            ]
            if not entries:
                raise DataFormatError(
                    f"Split file '{path}' is missing and '{self._left / name}' holds no images."
                )
            return entries
        entries = []
        for sequence, frame, side, line in read_split_file(path):
            if sequence not in self._frames or not 0 <= frame < len(self._frames[sequence]):
                raise DataFormatError(
                    f"Split file '{path}' line {line} names {sequence} frame {frame}, which is not "
                    f"under '{self._left}'."
                )
            entries.append(SplitEntry(sequence, frame, side))
        return entries
