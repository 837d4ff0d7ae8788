"""KITTI stereo / scene flow 2015 (``data_scene_flow`` + ``data_scene_flow_calib``) as downloaded.

Layout under ``root`` (both zips extracted into the same folder)::

    <subset>/image_2/%06d_10.png, %06d_11.png     left colour frames 10 and 11
    <subset>/image_3/%06d_10.png, %06d_11.png     right colour frames
    <subset>/disp_noc_0/%06d_10.png               uint16 disparity * 256 of frame 10, 0 = invalid,
                                                  only pixels visible in both views
    <subset>/disp_occ_0/%06d_10.png               the same including occluded pixels
    <subset>/calib_cam_to_cam/%06d.txt            KITTI calibration text (P_rect_02, P_rect_03, ...)

A sequence is one image id (``"000042"``): frame 0 is ``_10``, frame 1 is ``_11``. Ground
truth exists for frame 0 of the left view only (``disp_*_1`` is the disparity of frame 11
*warped into frame 10*, not a depth map of frame 11). Depth = ``fx · baseline / disparity``.

``disparity="noc"`` is the default because Godard et al.'s ``load_gt_disp_kitti`` (monodepth,
``utils/evaluation_utils.py``) evaluates on ``disp_noc_0``. When a calibration file is
missing we fall back, as that code does, to its width -> focal table and a 0.54 m baseline,
with the principal point at the image centre (an approximation; the real ``cx`` of a
1242-wide image is about 609.6, not 621).

The dataset has no split files: ``split("test")`` is every image id, frame 0, left, unless
``<split_dir>/test_files.txt`` exists.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from depthstream.data.formats import (
    check_side,
    image_size,
    read_png_uint16,
    read_rgb,
    read_split_file,
)
from depthstream.data.formats.base import DataFormatError, SplitEntry, StereoRig
from depthstream.data.formats.kitti_raw import (
    calib_matrix,
    intrinsics_from_projection,
    read_kitti_calib,
    stereo_rig_from_projections,
)

#: Godard et al. (monodepth ``evaluation_utils.py``): focal length of each KITTI image width.
WIDTH_TO_FOCAL = {1242: 721.5377, 1241: 718.856, 1224: 707.0493, 1238: 718.3351}
#: The baseline Godard et al. assume with :data:`WIDTH_TO_FOCAL`, metres.
DEFAULT_BASELINE = 0.54
DISPARITIES = ("noc", "occ")
_FRAME_SUFFIX = ("_10", "_11")
_IMAGE_DIR = {"l": "image_2", "r": "image_3"}


class KittiStereo2015Layout:
    """KITTI 2015 stereo pairs as two-frame sequences named by image id.

    Args:
        root: folder holding ``training/`` (and ``testing/``).
        subset: ``"training"`` (has ground truth) or ``"testing"``.
        disparity: ``"noc"`` (``disp_noc_0``) or ``"occ"`` (``disp_occ_0``).
        split_dir: folder of optional ``<name>_files.txt`` (default ``<root>/splits``).
    """

    def __init__(
        self,
        root: str | Path,
        subset: str = "training",
        disparity: str = "noc",
        split_dir: str | Path | None = None,
    ) -> None:
        if disparity not in DISPARITIES:
            raise ValueError(f"disparity must be 'noc' or 'occ', got {disparity!r}.")
        self.root = str(root)
        self.subset = subset
        self.disparity = disparity
        self.split_dir = Path(split_dir) if split_dir else Path(root) / "splits"
        self._base = Path(root) / subset
        left = self._base / "image_2"
        if not left.is_dir():
            raise DataFormatError(f"KITTI 2015 image folder '{left}' is missing.")
        self._ids = sorted(p.name[:6] for p in left.glob("*_10.png") if p.name[:6].isdigit())
        if not self._ids:
            raise DataFormatError(f"KITTI 2015 image folder '{left}' holds no %06d_10.png files.")
        self._rig: dict[str, tuple[np.ndarray, np.ndarray, StereoRig]] = {}

    def _check(self, sequence: str) -> str:
        if sequence not in self._ids:
            raise DataFormatError(
                f"KITTI 2015 image '{self._base / 'image_2' / (sequence + '_10.png')}' is missing."
            )
        return sequence

    def calib_path(self, sequence: str) -> Path:
        """``<subset>/calib_cam_to_cam/<id>.txt``."""
        return self._base / "calib_cam_to_cam" / f"{sequence}.txt"

    def _calibration(self, sequence: str) -> tuple[np.ndarray, np.ndarray, StereoRig]:
        """``(K_left, K_right, rig)`` from the calibration file, else Godard's table."""
        if sequence in self._rig:
            return self._rig[sequence]
        path = self.calib_path(self._check(sequence))
        if path.is_file():
            calib = read_kitti_calib(path)
            P2 = calib_matrix(calib, "P_rect_02", (3, 4), path)
            P3 = calib_matrix(calib, "P_rect_03", (3, 4), path)
            # the devkit's 1-based pixel convention, as for KITTI raw (kitti_raw module)
            result = (
                intrinsics_from_projection(P2), intrinsics_from_projection(P3), stereo_rig_from_projections(P2, P3)
            )
        else:
            height, width = image_size(
                self._base / "image_2" / f"{sequence}_10.png", "KITTI 2015 image"
            )
            if width not in WIDTH_TO_FOCAL:
                raise DataFormatError(
                    f"KITTI 2015 calibration file '{path}' is missing and width {width} is not in "
                    "Godard's width-to-focal table."
                )
            warnings.warn(
                f"KITTI 2015 calibration file '{path}' is missing; using Godard's focal table and a "
                f"{DEFAULT_BASELINE} m baseline.",
                stacklevel=2,
            )
            f = WIDTH_TO_FOCAL[width]
            K = np.array([[f, 0.0, width / 2.0], [0.0, f, height / 2.0], [0.0, 0.0, 1.0]])
            T = np.eye(4)
            T[0, 3] = -DEFAULT_BASELINE
            result = (K, K.copy(), StereoRig(T_right_left=T, baseline=DEFAULT_BASELINE))
        self._rig[sequence] = result
        return result

    def sequences(self) -> list[str]:
        """The 6-digit image ids, sorted."""
        return list(self._ids)

    def num_frames(self, sequence: str) -> int:
        """2 (frames ``_10`` and ``_11``), or 1 when ``_11`` is absent."""
        return 2 if (self._base / "image_2" / f"{self._check(sequence)}_11.png").is_file() else 1

    def image(self, sequence: str, frame: int, side: str = "l") -> np.ndarray:
        """``(H0, W0, 3)`` uint8 RGB of ``image_2`` / ``image_3``, frame 0 = ``_10``, 1 = ``_11``."""
        if frame not in (0, 1):
            raise ValueError(f"KITTI 2015 sequences have frames 0 (_10) and 1 (_11), got {frame}.")
        path = (
            self._base
            / _IMAGE_DIR[check_side(side)]
            / f"{self._check(sequence)}{_FRAME_SUFFIX[frame]}.png"
        )
        return read_rgb(path, "KITTI 2015 image")

    def intrinsics(self, sequence: str, side: str = "l") -> np.ndarray:
        """``(3, 3)`` 0-based intrinsics of ``P_rect_02`` (``P_rect_03`` for the right view):
        ``P_rect[:3, :3]`` with the principal point moved by the devkit's -1."""
        K_left, K_right, _ = self._calibration(sequence)
        return (K_left if check_side(side) == "l" else K_right).copy()

    def disparity_path(self, sequence: str, disparity: str | None = None) -> Path:
        """``<subset>/disp_{noc,occ}_0/<id>_10.png`` (``disparity``: default the layout's)."""
        which = disparity or self.disparity
        if which not in DISPARITIES:
            raise ValueError(f"disparity must be 'noc' or 'occ', got {which!r}.")
        return self._base / f"disp_{which}_0" / f"{self._check(sequence)}_10.png"

    def disparity_map(self, sequence: str, disparity: str | None = None) -> np.ndarray:
        """``(H0, W0)`` float32 disparity in pixels of frame 10, 0 = invalid (PNG / 256), of
        ``disp_noc_0`` or ``disp_occ_0`` (``disparity``: default the layout's)."""
        return (
            read_png_uint16(self.disparity_path(sequence, disparity), "KITTI 2015 disparity PNG").astype(
                np.float32
            )
            / 256.0
        )

    def depth(self, sequence: str, frame: int, side: str = "l") -> np.ndarray | None:
        """``(H0, W0)`` float32 depth ``fx · B / d`` in metres (0 = invalid) for frame 0, left;
        None for other frames / the right view and for ``testing``."""
        if frame != 0 or check_side(side) != "l" or self.subset != "training":
            return None
        disparity = self.disparity_map(sequence)
        K, _, rig = self._calibration(sequence)
        depth = np.zeros_like(disparity)
        valid = disparity > 0
        depth[valid] = K[0, 0] * rig.baseline / disparity[valid]
        return depth

    def pose(self, sequence: str, frame: int) -> np.ndarray | None:
        """None: KITTI 2015 has no camera poses."""
        return None

    def stereo(self, sequence: str) -> StereoRig | None:
        """The rig of ``P_rect_02`` / ``P_rect_03`` (or the fallback 0.54 m rig)."""
        return self._calibration(sequence)[2]

    def split(self, name: str) -> list[SplitEntry]:
        """``<split_dir>/<name>_files.txt`` (``<id> <frame> <side>``, frame 0 / 1 or the file
        numbers 10 / 11); without that file, ``"test"`` is every image id at frame 0, left."""
        path = self.split_dir / f"{name}_files.txt"
        if not path.is_file() and name == "test":
            return [SplitEntry(i, 0, "l") for i in self._ids]
        entries = []
        for sequence, number, side, line in read_split_file(path):
            frame = {10: 0, 11: 1}.get(number, number)
            if sequence not in self._ids or frame not in (0, 1):
                raise DataFormatError(
                    f"Split file '{path}' line {line} names image {sequence} frame {frame}, which is not "
                    f"under '{self._base}'."
                )
            entries.append(SplitEntry(sequence, frame, side))
        return entries
