"""SCARED (MICCAI EndoVis 2019) keyframes as AF-SfMLearner lays them out.

Layout (AF-SfMLearner's README, ``datasets/scared_dataset.py``, ``export_gt_depth.py`` and
``export_gt_pose.py``)::

    <root>/datasetN/keyframeM/
        image_02/data/%010d.png                      left frames, numbered from 1
        image_03/data/%010d.png                      right frames (optional)
        image_02/data/groundtruth/scene_points%06d.tiff   SCARED ground truth (see below)
        image_02/data/frame_data/frame_data%06d.json      SCARED per-frame camera data
        endoscope_calibration.yaml                   SCARED's OpenCV stereo calibration
    <split_dir>/{train,val,test}_files.txt           "datasetN/keyframeM<TAB><number><TAB>l"

Sequences are ``datasetN/keyframeM`` (``dataset_N/keyframe_M`` as SCARED names them works
too), sorted naturally. Frame ``k`` is the ``k``-th image file; split files hold the file
*number*, which :meth:`ScaredLayout.split` maps to ``k``.

Ground truth depth (millimetres) is SCARED's own ``scene_points`` TIFF: float32 ``(2H, W, 3)``
of XYZ points, the left view's rows on top. AF-SfMLearner reads it with
``cv2.imread(path, 3)[:, :, 0]`` (OpenCV's BGR order, so the stored Z channel) and keeps the
top 1024 rows; we read it with tifffile and keep channel 2 (Z) of the top ``H`` rows, so a
file written for one reader is right for the other. NaN or ``Z <= 0`` is invalid (0). The
SCARED index of an image is its number minus the first image's number (AF-SfMLearner reads
``scene_points{n-1}`` and ``frame_data{n-1}`` for image ``n`` of a tree numbered from 1).
Without a ``groundtruth`` folder (AF-SfMLearner's training keyframes) :meth:`depth` is None.
Only the left view has depth: the bottom half of ``scene_points`` is in the left camera's
frame, not a depth map of the right image.

Poses: ``frame_data%06d.json``'s ``"camera-pose"`` is SCARED's 4x4 world-to-camera matrix in
mm (AF-SfMLearner's ``export_gt_pose.py`` forms ``pose[i+1] @ inv(pose[i])`` as the relative
motion, and NeRF/Gaussian works on SCARED invert it to camera-to-world); :meth:`pose`
returns its inverse, ``T_world_cam``. Without a ``frame_data`` folder poses are None.

Intrinsics, first found: ``endoscope_calibration.yaml`` ``M1`` (``M2`` for the right view),
then the first frame's ``"camera-calibration"`` ``KL`` / ``KR``, then AF-SfMLearner's fixed
normalised K ``[[0.82, 0, 0.5], [0, 1.02, 0.5]]`` scaled by the image width and height. The
stereo rig is the yaml's ``R``, ``T`` (OpenCV ``stereoCalibrate``: ``X_right = R X_left + T``).
The raw SCARED tree (``<keyframe>/data/scene_points/``, ``<keyframe>/data/frame_data/``) is
read when the AF-SfMLearner folders are absent.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import tifffile
import yaml

from depthstream.data.formats import (
    check_side,
    image_size,
    numbered_files,
    read_rgb,
    read_split_file,
)
from depthstream.data.formats.base import DataFormatError, SplitEntry, StereoRig

#: AF-SfMLearner's ``SCAREDDataset.K``, normalised by the image width (row 0) and height (row 1).
AF_SFMLEARNER_K = np.array([[0.82, 0.0, 0.5], [0.0, 1.02, 0.5], [0.0, 0.0, 1.0]])
#: SCARED's native image size ``(H, W)``: AF-SfMLearner's ``scared_dataset.py`` notes
#: ``full_res_shape = (1280, 1024)`` (W, H) and its ``get_depth`` keeps GT rows ``0:1024``
SCARED_SIZE = (1024, 1280)
#: the depth evaluation range (mm) of AF-SfMLearner's ``evaluate_depth.py`` (``MIN_DEPTH = 1e-3``,
#: ``MAX_DEPTH = 150``) that the endoscopic paper's Tables 3 and 5 use
SCARED_MIN_DEPTH = 1e-3
SCARED_MAX_DEPTH = 150.0
CALIBRATION_FILE = "endoscope_calibration.yaml"
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg")
_IMAGE_DIR = {"l": "image_02", "r": "image_03"}


def _natural_key(text: str) -> list:
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", text)]


class _OpenCVYamlLoader(yaml.SafeLoader):
    """PyYAML loader for OpenCV ``FileStorage`` YAML (``!!opencv-matrix`` nodes)."""


def _opencv_matrix(loader: yaml.SafeLoader, node: yaml.Node) -> np.ndarray:
    fields = loader.construct_mapping(node, deep=True)
    return np.asarray(fields["data"], dtype=np.float64).reshape(
        int(fields["rows"]), int(fields["cols"])
    )


_OpenCVYamlLoader.add_constructor("tag:yaml.org,2002:opencv-matrix", _opencv_matrix)


def read_opencv_yaml(path: str | Path) -> dict:
    """Parse an OpenCV ``FileStorage`` YAML file (``%YAML:1.0`` header, ``!!opencv-matrix``
    nodes become float64 arrays).

    Raises:
        DataFormatError: naming ``path`` when it is missing or not such a file.
    """
    path = Path(path)
    if not path.is_file():
        raise DataFormatError(f"Calibration file '{path}' is missing.")
    text = "\n".join(
        line for line in path.read_text(errors="replace").splitlines() if not line.startswith("%")
    )
    try:
        data = yaml.load(text, Loader=_OpenCVYamlLoader)
    except (yaml.YAMLError, KeyError, ValueError, TypeError) as err:
        raise DataFormatError(
            f"Calibration file '{path}' is not valid OpenCV YAML ({err})."
        ) from err
    if not isinstance(data, dict):
        raise DataFormatError(f"Calibration file '{path}' is not valid OpenCV YAML (no mapping).")
    return data


def read_scene_points_depth(path: str | Path, height: int) -> np.ndarray:
    """``(height, W)`` float32 depth (Z, mm; 0 = invalid) of the left view of a SCARED
    ``scene_points`` TIFF (``(2H, W, 3)`` XYZ, left rows on top).

    Raises:
        DataFormatError: naming ``path`` when it is missing, corrupt or not ``(>=height, W, 3)``.
    """
    path = Path(path)
    if not path.is_file():
        raise DataFormatError(f"SCARED ground-truth file '{path}' is missing.")
    try:
        points = tifffile.imread(path)
    except Exception as err:  # tifffile raises many types on corrupt files
        raise DataFormatError(f"SCARED ground-truth file '{path}' is corrupt ({err}).") from err
    if points.ndim != 3 or points.shape[2] != 3 or points.shape[0] < height:
        raise DataFormatError(
            f"SCARED ground-truth file '{path}' has shape {points.shape}, not (>= {height}, W, 3) XYZ."
        )
    z = np.nan_to_num(points[:height, :, 2].astype(np.float32), nan=0.0, posinf=0.0, neginf=0.0)
    z[z < 0] = 0.0
    return z


def read_frame_data(path: str | Path) -> dict:
    """Parse a SCARED ``frame_data%06d.json`` (keys ``camera-pose``, ``camera-calibration``).

    Raises:
        DataFormatError: naming ``path`` when it is missing or not JSON with a 4x4 ``camera-pose``.
    """
    path = Path(path)
    if not path.is_file():
        raise DataFormatError(f"SCARED frame data file '{path}' is missing.")
    try:
        data = json.loads(path.read_text())
        pose = np.asarray(data["camera-pose"], dtype=np.float64)
    except (ValueError, KeyError, TypeError) as err:
        raise DataFormatError(f"SCARED frame data file '{path}' is corrupt ({err}).") from err
    if pose.shape != (4, 4):
        raise DataFormatError(
            f"SCARED frame data file '{path}' has a camera-pose of shape {pose.shape}, not 4x4."
        )
    return data


class ScaredLayout:
    """SCARED keyframes as sequences ``datasetN/keyframeM`` (depth in mm, see module).

    Args:
        root: folder holding the ``dataset*`` folders.
        split_dir: folder of ``<name>_files.txt`` (default ``<root>/splits``).
    """

    def __init__(self, root: str | Path, split_dir: str | Path | None = None) -> None:
        self.root = str(root)
        self.split_dir = Path(split_dir) if split_dir else Path(root) / "splits"
        root_path = Path(root)
        if not root_path.is_dir():
            raise DataFormatError(f"SCARED root folder '{root_path}' is missing.")
        self._keyframes: dict[str, Path] = {}
        for dataset in root_path.glob("dataset*"):
            for keyframe in dataset.glob("keyframe*"):
                if (keyframe / "image_02" / "data").is_dir():
                    self._keyframes[f"{dataset.name}/{keyframe.name}"] = keyframe
        if not self._keyframes:
            raise DataFormatError(
                f"SCARED root folder '{root_path}' holds no datasetN/keyframeM/image_02/data folders."
            )
        self._files: dict[tuple[str, str], list[Path]] = {}

    # -- helpers -----------------------------------------------------------------------
    def _keyframe(self, sequence: str) -> Path:
        folder = self._keyframes.get(sequence)
        if folder is None:
            raise DataFormatError(
                f"SCARED keyframe folder '{Path(self.root) / sequence}' is missing."
            )
        return folder

    def _images(self, sequence: str, side: str = "l") -> list[Path]:
        key = (sequence, check_side(side))
        if key not in self._files:
            folder = self._keyframe(sequence) / _IMAGE_DIR[side] / "data"
            self._files[key] = numbered_files(folder, IMAGE_EXTENSIONS, "SCARED image")
        return self._files[key]

    def frame_number(self, sequence: str, frame: int) -> int:
        """The file number of frame ``frame`` (AF-SfMLearner numbers images from 1)."""
        files = self._images(sequence)
        if not 0 <= frame < len(files):
            raise ValueError(
                f"Frame {frame} is out of range for SCARED sequence '{sequence}' ({len(files)} frames)."
            )
        return int(files[frame].stem)

    def scared_index(self, sequence: str, frame: int) -> int:
        """Index of the frame's ``scene_points`` / ``frame_data`` files (number - first number)."""
        return self.frame_number(sequence, frame) - int(self._images(sequence)[0].stem)

    def _data_folder(self, sequence: str, af_name: str, raw_name: str) -> Path | None:
        keyframe = self._keyframe(sequence)
        for folder in (keyframe / "image_02" / "data" / af_name, keyframe / "data" / raw_name):
            if folder.is_dir():
                return folder
        return None

    def _calibration_file(self, sequence: str) -> dict | None:
        path = self._keyframe(sequence) / CALIBRATION_FILE
        return read_opencv_yaml(path) if path.exists() else None

    def _yaml_matrix(
        self, calib: dict, key: str, shape: tuple[int, ...], sequence: str
    ) -> np.ndarray:
        value = calib.get(key)
        if not isinstance(value, np.ndarray) or value.size != int(np.prod(shape)):
            path = self._keyframe(sequence) / CALIBRATION_FILE
            raise DataFormatError(
                f"Calibration file '{path}' has no {key} matrix of {int(np.prod(shape))} values."
            )
        return value.reshape(shape)

    # -- SequenceLayout ----------------------------------------------------------------
    def sequences(self) -> list[str]:
        """Names ``datasetN/keyframeM``, sorted naturally (dataset2 before dataset10)."""
        return sorted(self._keyframes, key=_natural_key)

    def num_frames(self, sequence: str) -> int:
        """Number of left image files of the keyframe."""
        return len(self._images(sequence))

    def image_path(self, sequence: str, frame: int, side: str = "l") -> Path:
        """``<keyframe>/image_0{2,3}/data/%010d<ext>`` of the frame's number."""
        number = self.frame_number(sequence, frame)
        suffix = self._images(sequence)[frame].suffix
        return (
            self._keyframe(sequence)
            / _IMAGE_DIR[check_side(side)]
            / "data"
            / f"{number:010d}{suffix}"
        )

    def image(self, sequence: str, frame: int, side: str = "l") -> np.ndarray:
        """``(H0, W0, 3)`` uint8 RGB."""
        return read_rgb(self.image_path(sequence, frame, side), "SCARED image")

    def intrinsics(self, sequence: str, side: str = "l") -> np.ndarray:
        """``(3, 3)`` intrinsics at the native size (yaml ``M1``/``M2``, else ``KL``/``KR``, else
        AF-SfMLearner's fixed K; see module)."""
        check_side(side)
        calib = self._calibration_file(sequence)
        if calib is not None:
            return self._yaml_matrix(calib, "M1" if side == "l" else "M2", (3, 3), sequence).copy()
        folder = self._data_folder(sequence, "frame_data", "frame_data")
        if folder is not None:
            path = folder / f"frame_data{self.scared_index(sequence, 0):06d}.json"
            camera = read_frame_data(path).get("camera-calibration", {})
            key = "KL" if side == "l" else "KR"
            if key in camera:
                K = np.asarray(camera[key], dtype=np.float64)
                if K.shape != (3, 3):
                    raise DataFormatError(
                        f"SCARED frame data file '{path}' has a {key} of shape {K.shape}, not 3x3."
                    )
                return K
        height, width = image_size(self.image_path(sequence, 0), "SCARED image")
        return AF_SFMLEARNER_K * np.array([[width], [height], [1.0]])

    def depth(self, sequence: str, frame: int, side: str = "l") -> np.ndarray | None:
        """``(H0, W0)`` float32 depth in mm (0 = invalid) of the left view, or None without a
        ground-truth folder or for the right view."""
        if check_side(side) != "l":
            return None
        folder = self._data_folder(sequence, "groundtruth", "scene_points")
        if folder is None:
            return None
        height = image_size(self.image_path(sequence, frame), "SCARED image")[0]
        path = folder / f"scene_points{self.scared_index(sequence, frame):06d}.tiff"
        return read_scene_points_depth(path, height)

    def pose(self, sequence: str, frame: int) -> np.ndarray | None:
        """``(4, 4)`` T_world_cam (mm) = inverse of ``"camera-pose"``, or None without frame data."""
        folder = self._data_folder(sequence, "frame_data", "frame_data")
        if folder is None:
            return None
        path = folder / f"frame_data{self.scared_index(sequence, frame):06d}.json"
        return np.linalg.inv(np.asarray(read_frame_data(path)["camera-pose"], dtype=np.float64))

    def stereo(self, sequence: str) -> StereoRig | None:
        """The rig of the yaml's ``R``, ``T`` (mm), or None without right images or yaml."""
        if not (self._keyframe(sequence) / "image_03" / "data").is_dir():
            return None
        calib = self._calibration_file(sequence)
        if calib is None:
            return None
        T = np.eye(4)
        T[:3, :3] = self._yaml_matrix(calib, "R", (3, 3), sequence)
        T[:3, 3] = self._yaml_matrix(calib, "T", (3,), sequence)
        return StereoRig(T_right_left=T, baseline=float(np.linalg.norm(T[:3, 3])))

    def split(self, name: str) -> list[SplitEntry]:
        """Entries of ``<split_dir>/<name>_files.txt`` with file numbers mapped to frame indices.

        Raises:
            DataFormatError: naming the split file and line when a keyframe or number is unknown.
        """
        path = self.split_dir / f"{name}_files.txt"
        index: dict[str, dict[int, int]] = {}
        entries = []
        for sequence, number, side, line in read_split_file(path):
            if sequence not in self._keyframes:
                raise DataFormatError(
                    f"Split file '{path}' line {line} names keyframe '{sequence}', which is not under '{self.root}'."
                )
            if sequence not in index:
                index[sequence] = {int(p.stem): k for k, p in enumerate(self._images(sequence))}
            if number not in index[sequence]:
                raise DataFormatError(
                    f"Split file '{path}' line {line} names image {number:010d} of '{sequence}', which is missing."
                )
            entries.append(SplitEntry(sequence, index[sequence][number], side))
        return entries
