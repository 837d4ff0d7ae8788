"""Write rendered sequences in the real dataset layouts, so the readers of
:mod:`depthstream.data.formats` (and monodepth2 / AF-SfMLearner) read them unchanged.

* :func:`write_kitti_raw`: KITTI raw + ``proj_depth``. Camera 0 is the left camera and the
  cameras are already rectified: ``R_rect_00 = I``, ``P_rect_00 = P_rect_02 = [K' | 0]``,
  ``P_rect_01 = P_rect_03 = [K' | (-fx·B, 0, 0)]`` (so camera 2 coincides with camera 0,
  where KITTI's sits 6 cm to its left). ``K'`` is the renderer's 0-based ``K`` in the KITTI
  devkit's 1-based pixel convention (``cx + 1, cy + 1``; ``K_0x`` too), so that monodepth2's
  ``round(u) - 1`` puts each LiDAR point on the pixel the renderer drew it at and the readers'
  ``intrinsics`` give ``K`` back (see :mod:`depthstream.data.formats.kitti_raw`). ``proj_depth/groundtruth`` holds the renderer's
  *dense* depth (KITTI's benchmark ground truth is semi-dense accumulated LiDAR; dense
  valid depth is a superset for training and evaluation). Depth and disparity PNGs are
  ``round(v · 256)`` as uint16, 0 = invalid; values above 65535 / 256 are written invalid.
* :func:`write_kitti_stereo2015`: one KITTI 2015 image id from two consecutive frames of a
  stereo sequence, ``disp = fx · B / depth``; ``disp_noc_0`` keeps the pixels that pass a
  left-right check against the right view's disparity (:func:`left_right_visible`).
* :func:`write_scared`: AF-SfMLearner's SCARED tree (see :mod:`depthstream.data.formats.scared`),
  with SCARED's ``scene_points`` TIFFs, ``frame_data`` JSONs and ``endoscope_calibration.yaml``.
* :func:`write_split_files` and :func:`holdout_splits`: split files that hold out whole
  sequences.

Numbers in text files are written with 13 significant digits (``%.12e``), in KITTI's
``KEY: v v v`` form with single spaces (monodepth2's ``read_calib_file`` splits on ``' '``).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import tifffile
import torch
from PIL import Image

from depthstream.data.formats.base import SplitEntry
from depthstream.data.formats.kitti_raw import (
    DEVKIT_PIXEL_OFFSET,
    kitti_T_cam_imu,
    read_kitti_calib,
    rigid_from_calib,
)
from depthstream.data.formats.scared import CALIBRATION_FILE
from depthstream.data.synth.oxts import (
    KITTI_FRAME_RATE,
    T_ENU_WORLD,
    drive_start_time,
    kitti_timestamps,
    write_lines,
    write_oxts,
)
from depthstream.data.synth.velodyne import KITTI_T_CAM_VELO
from depthstream.geometry import backproject, warp_by_disparity

#: Baseline written when a driving sequence has no right camera (KITTI's, metres).
KITTI_BASELINE = 0.54
_CALIB_TIME = "depthstream synthetic"
#: KITTI's IMU -> velodyne mount (rounded from 2011_09_26), for a complete calibration folder.
_T_VELO_IMU = np.array(
    [[1.0, 0.0, 0.0, -0.81], [0.0, 1.0, 0.0, 0.32], [0.0, 0.0, 1.0, -0.8], [0.0, 0.0, 0.0, 1.0]]
)


def _fmt(values) -> str:
    return " ".join(f"{v:.12e}" for v in np.asarray(values, dtype=np.float64).ravel())


def write_kitti_calib(path: str | Path, entries: dict[str, np.ndarray | str]) -> Path:
    """Write ``KEY: v v v`` lines (row-major values; strings as they are), KITTI's text format."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [
        f"{key}: {value if isinstance(value, str) else _fmt(value)}"
        for key, value in entries.items()
    ]
    path.write_text("\n".join(lines) + "\n")
    return path


def kitti_cam_to_cam(
    K: np.ndarray, image_size: tuple[int, int], baseline: float
) -> dict[str, np.ndarray | str]:
    """The entries of a ``calib_cam_to_cam.txt`` for a rectified rig (see module).

    Args:
        K: ``(3, 3)`` 0-based intrinsics of both cameras; written with ``cx, cy`` moved by
            ``+1`` into the devkit's 1-based convention.
        image_size: ``(H, W)``.
        baseline: metres; the right cameras (1 and 3) sit at ``+baseline`` along x.
    """
    K = np.array(K, dtype=np.float64)
    K[:2, 2] += DEVKIT_PIXEL_OFFSET
    h, w = image_size
    entries: dict[str, np.ndarray | str] = {
        "calib_time": _CALIB_TIME,
        "corner_dist": np.array([0.0995]),
    }
    for cam in range(4):
        right = cam in (1, 3)
        P = np.concatenate([K, np.zeros((3, 1))], axis=1)
        if right:
            P[0, 3] = -K[0, 0] * baseline
        entries[f"S_0{cam}"] = np.array([w, h], dtype=np.float64)
        entries[f"K_0{cam}"] = K
        entries[f"D_0{cam}"] = np.zeros(5)
        entries[f"R_0{cam}"] = np.eye(3)
        entries[f"T_0{cam}"] = np.array([-baseline if right else 0.0, 0.0, 0.0])
        entries[f"S_rect_0{cam}"] = np.array([w, h], dtype=np.float64)
        entries[f"R_rect_0{cam}"] = np.eye(3)
        entries[f"P_rect_0{cam}"] = P
    return entries


def encode_png_uint16(values: np.ndarray, scale: float = 256.0) -> np.ndarray:
    """``round(values · scale)`` as uint16; 0 where a value is not positive and finite or
    would overflow 65535 (the KITTI depth / disparity PNG encoding)."""
    values = np.asarray(values, dtype=np.float64)
    valid = np.isfinite(values) & (values > 0)
    scaled = np.where(valid, np.round(np.where(valid, values, 0.0) * scale), 0.0)
    scaled[scaled > 65535] = 0
    return scaled.astype(np.uint16)


def _write_png(path: Path, array: np.ndarray) -> None:
    """PNG at zlib level 3: 3x faster to encode than PIL's default 6 on rendered frames
    (12-15 ms instead of 40 ms at 192x640), for files about 6 % larger; lossless either way."""
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(array).save(path, compress_level=3)


def _check_same_calibration(path: Path, entries: dict) -> None:
    """Refuse to overwrite a date's calibration with a different one (drives share it)."""
    if not path.exists():
        return
    old = read_kitti_calib(path)
    for key, value in entries.items():
        if isinstance(value, str):
            continue
        if not isinstance(old.get(key), np.ndarray) or not np.allclose(
            old[key], np.ravel(value), rtol=1e-9
        ):
            raise ValueError(
                f"KITTI calibration file '{path}' already holds a different {key}; use another date."
            )


def _numeric(entries: dict, keys: tuple[str, ...]) -> dict[str, np.ndarray]:
    """The written calibration values of ``keys`` as the flat arrays the KITTI reader parses."""
    return {k: np.asarray(entries[k], dtype=np.float64).ravel() for k in keys}


def _write_gray_png(path: Path, rgb: np.ndarray) -> None:
    """8-bit grayscale PNG of an RGB frame (PIL's ITU-R 601-2 luma, KITTI's cameras 0 / 1);
    ~4.5 ms to encode at 192x640, a third of an RGB frame."""
    _write_png(path, np.asarray(Image.fromarray(rgb).convert("L")))


def _write_sensor_timestamps(drive_dir: Path, stamps: list[str], folders: list[str]) -> None:
    """``<folder>/timestamps.txt`` for each sensor, and the velodyne's sweep start / end (the
    simulated sweep is instantaneous, so both equal the capture time)."""
    for folder in folders:
        write_lines(drive_dir / folder / "timestamps.txt", stamps)
        if folder == "velodyne_points":
            write_lines(drive_dir / folder / "timestamps_start.txt", stamps)
            write_lines(drive_dir / folder / "timestamps_end.txt", stamps)


def _write_date_calibration(
    date_dir: Path, seq, size: tuple[int, int], T_cam_velo: np.ndarray
) -> tuple[dict, dict, dict]:
    """Write (or check against the date's existing files) ``calib_cam_to_cam.txt``,
    ``calib_velo_to_cam.txt`` and ``calib_imu_to_velo.txt`` for ``seq`` at ``size``
    ``(height, width)``; returns those three calibrations' entries."""
    baseline = float(seq.baseline) if seq.baseline is not None else KITTI_BASELINE
    cam_to_cam = kitti_cam_to_cam(seq.K, size, baseline)
    velo_to_cam = {
        "calib_time": _CALIB_TIME,
        "R": np.asarray(T_cam_velo)[:3, :3],
        "T": np.asarray(T_cam_velo)[:3, 3],
        "delta_f": np.zeros(2),
        "delta_c": np.zeros(2),
    }
    imu_to_velo = {"calib_time": _CALIB_TIME, "R": _T_VELO_IMU[:3, :3], "T": _T_VELO_IMU[:3, 3]}
    for name, entries in (
        ("calib_cam_to_cam.txt", cam_to_cam),
        ("calib_velo_to_cam.txt", velo_to_cam),
        ("calib_imu_to_velo.txt", imu_to_velo),
    ):
        _check_same_calibration(date_dir / name, entries)
        write_kitti_calib(date_dir / name, entries)
    return cam_to_cam, velo_to_cam, imu_to_velo


def _write_drive_frames(
    drive_dir: Path, seq, velodyne_scans: list[np.ndarray] | None, gray: bool
) -> None:
    """Per frame: ``image_02`` / ``image_03`` PNGs and their ``proj_depth/groundtruth``
    (16-bit, from the dense depth), grayscale ``image_00`` / ``image_01`` when ``gray``, and
    ``velodyne_points/data/%010d.bin`` when scans are given."""
    views = [("02", seq.rgb, seq.depth), ("03", seq.rgb_right, seq.depth_right)]
    for frame in range(seq.rgb.shape[0]):
        name = f"{frame:010d}"
        for cam, rgb, depth in views:
            if rgb is not None:
                _write_png(
                    drive_dir / f"image_{cam}" / "data" / f"{name}.png",
                    np.asarray(rgb[frame], dtype=np.uint8),
                )
            if depth is not None:
                _write_png(
                    drive_dir / "proj_depth" / "groundtruth" / f"image_{cam}" / f"{name}.png",
                    encode_png_uint16(depth[frame]),
                )
        for cam, rgb in (("00", seq.rgb), ("01", seq.rgb_right)):
            if gray and rgb is not None:
                _write_gray_png(
                    drive_dir / f"image_{cam}" / "data" / f"{name}.png",
                    np.asarray(rgb[frame], dtype=np.uint8),
                )
        if velodyne_scans is not None:
            path = drive_dir / "velodyne_points" / "data" / f"{name}.bin"
            path.parent.mkdir(parents=True, exist_ok=True)
            np.ascontiguousarray(velodyne_scans[frame], dtype=np.float32).reshape(-1, 4).tofile(
                path
            )


def write_kitti_raw(
    root: str | Path,
    date: str,
    drive: int,
    seq,
    velodyne_scans: list[np.ndarray] | None = None,
    T_cam_velo: np.ndarray = KITTI_T_CAM_VELO,
    gray: bool = True,
    frame_rate: float = KITTI_FRAME_RATE,
) -> Path:
    """Write one rendered driving sequence as ``<root>/<date>/<date>_drive_%04d_sync``.

    Writes (or checks, when the date already has them) ``calib_cam_to_cam.txt``,
    ``calib_velo_to_cam.txt``, ``calib_imu_to_velo.txt``, then ``image_02`` / ``image_03``
    PNGs, ``velodyne_points/data/%010d.bin`` (when ``velodyne_scans`` is given),
    ``proj_depth/groundtruth/image_02`` / ``image_03`` (from the dense depth) and
    ``poses.txt`` (row-major 3x4 ``T_world_cam2`` per line). For pykitti and the devkit also
    grayscale ``image_00`` / ``image_01`` (the left / right view's luma: cameras 0 and 2, 1
    and 3 coincide here), ``oxts/data/%010d.txt`` packets whose ``T_w_imu`` is
    ``T_ENU_WORLD · T_world_cam2 · T_cam2_imu`` (:mod:`~depthstream.data.synth.oxts`, with
    ``T_cam2_imu`` chained from the calibration written), ``oxts/dataformat.txt`` and
    ``timestamps.txt`` for every sensor (``frame_rate`` Hz from the date at 13:00 plus
    ``drive`` minutes; the velodyne's ``timestamps_start`` / ``_end`` too).

    Args:
        seq: a ``RenderedSequence`` (depth in metres).
        velodyne_scans: one ``(N, 4)`` float32 scan per frame, in the velodyne frame.
        T_cam_velo: the velodyne mount written to ``calib_velo_to_cam.txt``.
        gray: write the grayscale cameras 0 / 1 (about 1/3 of an RGB PNG's encode time).
        frame_rate: frames per second of the timestamps and OXTS rates (KITTI: 10).

    Returns:
        The drive folder.
    """
    num_frames, height, width = seq.rgb.shape[:3]
    if velodyne_scans is not None and len(velodyne_scans) != num_frames:
        raise ValueError(f"velodyne_scans has {len(velodyne_scans)} scans for {num_frames} frames.")
    date_dir = Path(root) / date
    cam_to_cam, velo_to_cam, imu_to_velo = _write_date_calibration(
        date_dir, seq, (height, width), T_cam_velo
    )

    drive_dir = date_dir / f"{date}_drive_{drive:04d}_sync"
    _write_drive_frames(drive_dir, seq, velodyne_scans, gray)
    poses = np.asarray(seq.poses, dtype=np.float64)
    (drive_dir / "poses.txt").write_text("".join(_fmt(p[:3, :4]) + "\n" for p in poses))
    stamps = kitti_timestamps(drive_start_time(date, drive), num_frames, frame_rate)
    T_cam2_imu = kitti_T_cam_imu(  # the reader's chain, so that writing and reading agree
        _numeric(cam_to_cam, ("P_rect_02", "R_rect_00")),
        rigid_from_calib(_numeric(velo_to_cam, ("R", "T")), "calib_velo_to_cam.txt"),
        rigid_from_calib(_numeric(imu_to_velo, ("R", "T")), "calib_imu_to_velo.txt"),
    )
    write_oxts(drive_dir, T_ENU_WORLD @ poses @ T_cam2_imu, stamps, frame_rate)
    sensors = [f"image_{c}" for c in ("00", "01", "02", "03") if (drive_dir / f"image_{c}").is_dir()]
    if velodyne_scans is not None:
        sensors.append("velodyne_points")
    _write_sensor_timestamps(drive_dir, stamps, sensors)
    return drive_dir


def disparity_from_depth(depth: np.ndarray, fx: float, baseline: float) -> np.ndarray:
    """``(H, W)`` float32 disparity ``fx · B / depth`` in pixels, 0 where depth is invalid."""
    depth = np.asarray(depth, dtype=np.float64)
    valid = np.isfinite(depth) & (depth > 0)
    return np.where(valid, fx * baseline / np.where(valid, depth, 1.0), 0.0).astype(np.float32)


def left_right_visible(
    disp_left: np.ndarray, disp_right: np.ndarray, threshold: float = 1.0
) -> np.ndarray:
    """Left pixels that are seen by the right camera (KITTI's "non-occluded").

    A left pixel ``u`` with disparity ``d_L(u) > 0`` is visible when ``u - d_L(u)`` falls
    inside the right image and the right view's disparity there (bilinearly sampled with
    :func:`~depthstream.geometry.warp_by_disparity`) agrees within ``threshold`` pixels:
    otherwise something nearer covers it in the right view (or it left the view). Bilinear
    sampling across a right-view depth edge mixes both sides and fails the check, so the
    mask errs on the side of calling edge pixels occluded.

    Args:
        disp_left: ``(H, W)`` left disparity (pixels, 0 = invalid).
        disp_right: ``(H, W)`` right disparity of the same frame.

    Returns:
        ``(H, W)`` bool.
    """
    left = torch.as_tensor(np.asarray(disp_left, dtype=np.float32))[None, None]
    right = torch.as_tensor(np.asarray(disp_right, dtype=np.float32))[None, None]
    sampled, inside = warp_by_disparity(right, left, padding_mode="zeros")
    agree = (sampled - left).abs() <= threshold
    return ((left > 0) & (inside > 0) & agree)[0, 0].numpy()


def write_kitti_stereo2015(
    root: str | Path, image_id: int, seq, frame: int = 0, subset: str = "training"
) -> None:
    """Write frames ``frame`` and ``frame + 1`` of a stereo sequence as KITTI 2015 image ``image_id``.

    ``<subset>/image_2|image_3/%06d_10.png, _11.png``, ``disp_occ_0`` / ``disp_noc_0``
    ``%06d_10.png`` (uint16 disparity · 256 of frame ``frame``, see module) and
    ``calib_cam_to_cam/%06d.txt``.
    """
    if seq.rgb_right is None or seq.depth_right is None or seq.baseline is None:
        raise ValueError(
            "write_kitti_stereo2015 needs a stereo sequence (rgb_right, depth_right, baseline)."
        )
    if not 0 <= frame < len(seq.rgb) - 1:
        raise ValueError(
            f"frame must leave a next frame: 0 <= frame < {len(seq.rgb) - 1}, got {frame}."
        )
    base = Path(root) / subset
    name = f"{image_id:06d}"
    for offset, suffix in ((0, "_10"), (1, "_11")):
        _write_png(
            base / "image_2" / f"{name}{suffix}.png",
            np.asarray(seq.rgb[frame + offset], dtype=np.uint8),
        )
        _write_png(
            base / "image_3" / f"{name}{suffix}.png",
            np.asarray(seq.rgb_right[frame + offset], dtype=np.uint8),
        )
    fx, baseline = float(seq.K[0, 0]), float(seq.baseline)
    disp_left = disparity_from_depth(seq.depth[frame], fx, baseline)
    disp_right = disparity_from_depth(seq.depth_right[frame], fx, baseline)
    visible = left_right_visible(disp_left, disp_right)
    _write_png(base / "disp_occ_0" / f"{name}_10.png", encode_png_uint16(disp_left))
    _write_png(
        base / "disp_noc_0" / f"{name}_10.png", encode_png_uint16(np.where(visible, disp_left, 0.0))
    )
    write_kitti_calib(
        base / "calib_cam_to_cam" / f"{name}.txt",
        kitti_cam_to_cam(seq.K, seq.rgb.shape[1:3], baseline),
    )


def write_cityscapes(root: str | Path, split: str, city: str, snippet: int, seq) -> Path:
    """Write a stereo sequence as Cityscapes snippet ``<city>_<snippet:06d>`` of ``split``.

    Frame ``f`` becomes ``leftImg8bit/<split>/<city>/<city>_<snippet>_<f:06d>_leftImg8bit.png``,
    the right view, ``camera/...camera.json`` (``intrinsic`` fx, fy, u0, v0; ``extrinsic``
    baseline and a zero mount) and ``disparity/...disparity.png`` (Cityscapes' encoding:
    ``p = 256 d + 1``, 0 = invalid; ``d = fx · B / depth`` of the left view). Returns the
    left city folder.
    """
    if seq.rgb_right is None or seq.baseline is None:
        raise ValueError("write_cityscapes needs a stereo sequence (rgb_right, baseline).")
    root = Path(root)
    K, baseline = np.asarray(seq.K, dtype=np.float64), float(seq.baseline)
    camera = {
        "extrinsic": {"baseline": baseline, "pitch": 0.0, "roll": 0.0, "x": 0.0, "y": 0.0, "yaw": 0.0, "z": 0.0},
        "intrinsic": {"fx": K[0, 0], "fy": K[1, 1], "u0": K[0, 2], "v0": K[1, 2]},
    }
    for frame in range(len(seq.rgb)):
        stem = f"{city}_{snippet:06d}_{frame:06d}"
        where = Path(split) / city
        _write_png(root / "leftImg8bit" / where / f"{stem}_leftImg8bit.png", np.asarray(seq.rgb[frame], np.uint8))
        _write_png(root / "rightImg8bit" / where / f"{stem}_rightImg8bit.png", np.asarray(seq.rgb_right[frame], np.uint8))
        path = root / "camera" / where / f"{stem}_camera.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(camera, indent=2) + "\n")
        disparity = disparity_from_depth(seq.depth[frame], float(K[0, 0]), baseline)
        # p = round(256 d) + 1 = round(256 (d + 1/256)); invalid stays 0
        shifted = np.where(disparity > 0, disparity + 1.0 / 256.0, 0.0)
        _write_png(root / "disparity" / where / f"{stem}_disparity.png", encode_png_uint16(shifted))
    return root / "leftImg8bit" / split / city


def _opencv_yaml(matrices: dict[str, np.ndarray]) -> str:
    """OpenCV ``FileStorage`` YAML text of named float64 matrices."""
    lines = ["%YAML:1.0", "---"]
    for key, value in matrices.items():
        value = np.atleast_2d(np.asarray(value, dtype=np.float64))
        data = ", ".join(repr(float(v)) for v in value.ravel())
        lines += [
            f"{key}: !!opencv-matrix",
            f"   rows: {value.shape[0]}",
            f"   cols: {value.shape[1]}",
            "   dt: d",
            f"   data: [ {data} ]",
        ]
    return "\n".join(lines) + "\n"


def _scene_points(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """``(H, W, 3)`` float32 camera-frame XYZ of a depth map, zeros where depth is invalid."""
    d = np.where(np.isfinite(depth) & (depth > 0), depth, 0.0).astype(np.float64)
    h, w = d.shape
    points = backproject(
        torch.from_numpy(d)[None, None], torch.from_numpy(np.asarray(K, dtype=np.float64))[None]
    )
    return points[0].T.reshape(h, w, 3).numpy().astype(np.float32)


def write_scared(root: str | Path, dataset: int, keyframe: int, seq, first_number: int = 1) -> Path:
    """Write one rendered endoscopy sequence as ``<root>/dataset<N>/keyframe<M>`` (AF-SfMLearner).

    Frame ``f`` is ``image_02/data/%010d.png`` of ``first_number + f`` (AF-SfMLearner numbers
    from 1) and ``scene_points%06d.tiff`` / ``frame_data%06d.json`` of ``f``. ``scene_points`` is
    ``(2H, W, 3)`` float32 XYZ in mm in the left camera's frame: the left view's points on top,
    the right view's (moved into the left frame) below, zeros without a right view.
    ``camera-pose`` is ``T_cam_world`` (mm); ``endoscope_calibration.yaml`` and
    ``camera-calibration`` hold K for both views, zero distortion, ``R = I``, ``T = (-B, 0, 0)``.

    Returns:
        The keyframe folder.
    """
    num_frames, height, width = seq.rgb.shape[:3]
    folder = Path(root) / f"dataset{dataset}" / f"keyframe{keyframe}"
    K = np.asarray(seq.K, dtype=np.float64)
    baseline = float(seq.baseline) if seq.baseline is not None else 0.0
    R, T = np.eye(3), np.array([[-baseline], [0.0], [0.0]])
    folder.mkdir(parents=True, exist_ok=True)
    (folder / CALIBRATION_FILE).write_text(
        _opencv_yaml(
            {"M1": K, "D1": np.zeros((1, 5)), "M2": K, "D2": np.zeros((1, 5)), "R": R, "T": T}
        )
    )
    calibration = {
        "KL": K.tolist(),
        "KR": K.tolist(),
        "DL": [[0.0] * 5],
        "DR": [[0.0] * 5],
        "R": R.tolist(),
        "T": T.tolist(),
    }
    data = folder / "image_02" / "data"
    (data / "groundtruth").mkdir(parents=True, exist_ok=True)
    (data / "frame_data").mkdir(parents=True, exist_ok=True)
    for f in range(num_frames):
        name = f"{first_number + f:010d}.png"
        _write_png(data / name, np.asarray(seq.rgb[f], dtype=np.uint8))
        if seq.rgb_right is not None:
            _write_png(
                folder / "image_03" / "data" / name, np.asarray(seq.rgb_right[f], dtype=np.uint8)
            )
        points = np.zeros((2 * height, width, 3), dtype=np.float32)
        points[:height] = _scene_points(seq.depth[f], K)
        if seq.depth_right is not None:
            right = _scene_points(seq.depth_right[f], K)
            valid = np.any(right != 0, axis=2)
            right[..., 0] += baseline  # right camera -> left camera: X_left = X_right + (B, 0, 0)
            points[height:] = np.where(valid[..., None], right, 0.0)
        tifffile.imwrite(
            data / "groundtruth" / f"scene_points{f:06d}.tiff", points, photometric="rgb"
        )
        frame_data = {
            "camera-pose": np.linalg.inv(np.asarray(seq.poses[f], dtype=np.float64)).tolist(),
            "camera-calibration": calibration,
            "timestamp": f,
        }
        (data / "frame_data" / f"frame_data{f:06d}.json").write_text(json.dumps(frame_data))
    return folder


def holdout_roles(n: int) -> list[str]:
    """The split each of ``n`` sequences is held out for: the last ``"test"``, with three or
    more the one before ``"val"``, the rest ``"train"`` (see :func:`holdout_splits`)."""
    return ["test" if i == n - 1 else "val" if n >= 3 and i == n - 2 else "train" for i in range(n)]


#: fewest frames of a frame range that leaves an entry with both neighbours inside it
_MIN_RANGE = 3


def holdout_ranges(num_frames: list[int]) -> dict[str, list[tuple[int, int, int]]] | None:
    """Frame ranges ``(sequence index, start, stop)`` per split when fewer than three
    sequences (of ``num_frames`` frames each) cannot be held out whole, or None when they
    can (three or more) or when the last sequence is too short to be split (then the splits
    share frames, see :func:`holdout_note`).

    With two sequences the first is ``train`` and the second is split in halves, ``val``
    the first and ``test`` the second (at least 6 frames); with one, ``train`` is the first
    frames, ``val`` and ``test`` the last two fifths (at least 3 frames each; 9 in all).
    """
    n, frames = len(num_frames), num_frames[-1]
    if n >= 3:
        return None
    if n == 2:
        if frames < 2 * _MIN_RANGE:
            return None
        half = frames // 2
        return {"train": [(0, 0, num_frames[0])], "val": [(1, 0, half)], "test": [(1, half, frames)]}
    held = max(_MIN_RANGE, frames // 5)
    if frames < held * 2 + _MIN_RANGE:
        return None
    return {
        "train": [(0, 0, frames - 2 * held)],
        "val": [(0, frames - 2 * held, frames - held)],
        "test": [(0, frames - held, frames)],
    }


def holdout_note(n: int, frames: int) -> str | None:
    """One sentence saying how :func:`holdout_splits` splits ``n`` sequences of ``frames``
    frames when it cannot hold out whole sequences for val and test (None when it can)."""
    if n >= 3:
        return None
    ranges = holdout_ranges([frames] * n)
    if ranges is None:
        shared = "val and test are the same frames" if n == 2 else "train, val and test are the same frames"
        return (
            f"With {n} sequence{'s' if n > 1 else ''} of {frames} frames nothing more can be held out: "
            f"{shared}, so `depthstream evaluate` refuses to report a test score on them."
        )
    (_, v0, v1), (_, t0, t1) = ranges["val"][0], ranges["test"][0]
    where = "the second sequence" if n == 2 else "the only sequence, after training's frames"
    return (
        f"With {n} sequence{'s' if n > 1 else ''}, val and test are frame ranges of {where} "
        f"(val frames {v0}-{v1 - 1}, test frames {t0}-{t1 - 1}), not held-out sequences."
    )


def holdout_splits(
    sequences: list[str], num_frames: list[int], sides: tuple[str, ...] = ("l",)
) -> dict[str, list[SplitEntry]]:
    """Train / val / test entries that hold out whole sequences (monodepth2 convention).

    The last sequence is ``test``; with three or more, the one before it is ``val`` and the
    rest ``train``. With fewer, val and test are frame ranges (:func:`holdout_ranges`) when
    the sequences are long enough; otherwise with two ``val`` reuses the test sequence and
    with one all three splits are that sequence (:func:`holdout_note` says which). Each entry
    is a frame with both neighbours inside its sequence or range (``start+1 .. stop-2``, so
    ``t - 1`` and ``t + 1`` exist and belong to the same split; every frame when ``F < 3``),
    once per side.
    """
    if not sequences or len(sequences) != len(num_frames):
        raise ValueError(
            "holdout_splits needs one frame count per sequence, and at least one sequence."
        )
    n = len(sequences)

    def entries(ranges: list[tuple[int, int, int]]) -> list[SplitEntry]:
        out = []
        for i, start, stop in ranges:
            frames = range(start + 1, stop - 1) if stop - start >= 3 else range(start, stop)
            out += [SplitEntry(sequences[i], f, side) for f in frames for side in sides]
        return out

    ranges = holdout_ranges(list(num_frames))
    if ranges is None:
        roles = holdout_roles(n)
        test = [n - 1]
        val = [roles.index("val")] if "val" in roles else test
        train = [i for i, role in enumerate(roles) if role == "train"] or test
        ranges = {
            name: [(i, 0, num_frames[i]) for i in indices]
            for name, indices in (("train", train), ("val", val), ("test", test))
        }
    return {name: entries(r) for name, r in ranges.items()}


def write_split_files(
    split_dir: str | Path,
    splits: dict[str, list[SplitEntry]],
    frame_offset: int = 0,
    separator: str = " ",
) -> dict[str, Path]:
    """Write ``<split_dir>/<name>_files.txt``, one ``<sequence> <frame + offset> <side>`` line per entry.

    ``frame_offset`` turns layout frame indices into file numbers (1 for AF-SfMLearner's
    SCARED tree, 0 for KITTI); AF-SfMLearner's endovis files use ``separator="\\t"``.
    """
    split_dir = Path(split_dir)
    split_dir.mkdir(parents=True, exist_ok=True)
    paths = {}
    for name, entries in splits.items():
        path = split_dir / f"{name}_files.txt"
        path.write_text(
            "".join(
                f"{e.sequence}{separator}{e.frame + frame_offset}{separator}{e.side}\n"
                for e in entries
            )
        )
        paths[name] = path
    return paths
