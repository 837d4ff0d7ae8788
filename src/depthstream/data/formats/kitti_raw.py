"""KITTI raw (+ the KITTI depth benchmark's ``proj_depth``) as users have it on disk.

Layout (the same tree monodepth2's ``KITTIRAWDataset`` / ``KITTIDepthDataset`` read)::

    <root>/<date>/calib_cam_to_cam.txt        S_rect_0x, R_rect_00, P_rect_0x, K_0x, D_0x, ...
    <root>/<date>/calib_velo_to_cam.txt       R, T  (velodyne -> camera 0)
    <root>/<date>/<date>_drive_XXXX_sync/
        image_02/data/%010d.png|.jpg          left colour camera (camera 2)
        image_03/data/%010d.png|.jpg          right colour camera (camera 3)
        velodyne_points/data/%010d.bin        float32 (x, y, z, reflectance), x fwd, y left, z up
        proj_depth/groundtruth/image_02/%010d.png   uint16 depth * 256, 0 = invalid
        oxts/data/%010d.txt                   GPS/IMU packets (30 values, KITTI's dataformat.txt)
        poses.txt                             optional: one row-major 3x4 T_world_cam2 per frame
    <root>/<date>/calib_imu_to_velo.txt       R, T  (IMU -> velodyne; read for OXTS poses)
    <split_dir>/{train,val,test}_files.txt    "<date>/<drive> <frame> l|r" (default <root>/splits)

The KITTI depth benchmark ships ``proj_depth`` in a separate tree
(``data_depth_annotated/<split>/<drive>/proj_depth/...``); like monodepth2's
``KITTIDepthDataset.get_depth`` we read it *inside* the drive folder, so users merge the
two trees (or symlink ``proj_depth``). The benchmark has no annotation for the first and
last five frames of a drive: :meth:`KittiRawLayout.depth` returns ``None`` for a frame
whose PNG is absent while the drive's ``proj_depth/groundtruth/image_0x`` folder exists.

Velodyne points become a depth map exactly as monodepth2's ``kitti_utils.generate_depth_map``
does for its official Eigen ground truth (``export_gt_depth.py``: ``vel_depth=True``) —
``P_rect_0c · R_rect_00 · T_cam0_velo``, drop points with velodyne ``x < 0``, divide by the
projected z, ``round(u) - 1`` / ``round(v) - 1`` ("to get the exact same value as KITTI matlab
code"), image shape from ``S_rect_02``, the depth of a point is its velodyne ``x`` (the
scanner's forward distance, ``velodyne_depth="forward"``), and where its ``sub2ind``
(``row * (n - 1) + col - 1``) gives two points one index, the first point's pixel gets their
minimum (``velodyne_duplicates="monodepth2"``; the index collides across pixels, so that
minimum can come from a neighbouring pixel). Named departures: ``velodyne_depth="camera_z"``
(the rectified camera's z) and ``velodyne_duplicates="nearest"`` (each pixel keeps its own
nearest point; points behind the camera dropped).

**Pixel convention.** The ``- 1`` says that ``P_rect`` maps to the KITTI devkit's 1-based
(MATLAB) pixel coordinates: the 0-based pixel of a projection ``u`` is ``u - 1``. The readers
keep that convention everywhere (``pixel_convention="devkit"``): :meth:`KittiRawLayout.intrinsics`
is ``P_rect[:3, :3]`` with the principal point moved by ``-1`` (:func:`intrinsics_from_projection`),
and the synthetic writer puts ``cx + 1, cy + 1`` into ``P_rect``, so LiDAR points of real KITTI
and of a synthetic tree land on the pixels the cameras saw them at. ``pixel_convention="zero_based"``
reads a calibration whose ``P_rect`` is already 0-based (depthstream trees written before this
convention).

**Camera poses.** A drive's ``poses.txt`` (the renderer writes one) gives ``T_world_cam2``
directly. Real KITTI raw has none, only the OXTS packets: then :meth:`KittiRawLayout.pose`
derives them as pykitti does (``utils.load_oxts_packets_and_poses`` / ``pose_from_oxts_packet``;
:func:`oxts_T_w_imu`): a Mercator projection of (lat, lon) with the scale ``cos(lat_0)`` of the
first packet, ``R = Rz(yaw) · Ry(pitch) · Rx(roll)``, ``T_w_imu`` in East-North-Up with the
first position as origin; the camera's pose is ``T_w_imu · T_cam2_imu⁻¹`` with ``T_cam2_imu``
chained through the rectification as pykitti's ``raw._load_calib`` chains it
(:func:`kitti_T_cam_imu`), and it is returned relative to the drive's first camera
(``T_world_cam2 = C_0⁻¹ · C_k``: the world is camera 2 at frame 0, as in KITTI odometry's poses).

Hand-written rather than taken from a library: no maintained package reads this layout
(pykitti has no velodyne-to-depth projection and is unmaintained).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from depthstream.data.formats import (
    check_side,
    numbered_files,
    read_png_uint16,
    read_rgb,
    read_split_file,
)
from depthstream.data.formats.base import DataFormatError, SplitEntry, StereoRig

DEPTH_SOURCES = ("proj_depth", "velodyne", "dense")
VELODYNE_DEPTHS = ("forward", "camera_z")
VELODYNE_DUPLICATES = ("monodepth2", "nearest")
PIXEL_CONVENTIONS = ("devkit", "zero_based")
#: The KITTI devkit's pixel offset: ``P_rect`` gives 1-based (MATLAB) pixel coordinates.
DEVKIT_PIXEL_OFFSET = 1.0
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg")
#: earth radius (m) of pykitti's ``pose_from_oxts_packet`` Mercator projection
EARTH_RADIUS = 6378137.0
#: values per OXTS packet (KITTI raw ``oxts/dataformat.txt``: lat, lon, alt, roll, pitch, yaw, ...)
OXTS_PACKET_SIZE = 30
_CAMERA = {"l": 2, "r": 3}
_DATE = re.compile(r"\d{4}_\d{2}_\d{2}")


def read_kitti_calib(path: str | Path) -> dict[str, np.ndarray | str]:
    """Parse a KITTI calibration text file of ``KEY: v v v`` lines.

    Numeric values become float64 arrays, the rest (``calib_time``) stay strings; blank
    lines are skipped. Same result as monodepth2's ``read_calib_file`` on valid files.

    Raises:
        DataFormatError: naming ``path`` when it is missing or a line has no ``KEY:``.
    """
    path = Path(path)
    if not path.is_file():
        raise DataFormatError(f"KITTI calibration file '{path}' is missing.")
    data: dict[str, np.ndarray | str] = {}
    for number, line in enumerate(path.read_text(errors="replace").splitlines(), start=1):
        if not line.strip():
            continue
        if ":" not in line:
            raise DataFormatError(
                f"KITTI calibration file '{path}' is corrupt: line {number} has no 'KEY:'."
            )
        key, value = line.split(":", 1)
        value = value.strip()
        try:
            data[key.strip()] = np.array([float(v) for v in value.split()], dtype=np.float64)
        except ValueError:
            data[key.strip()] = value
    return data


def calib_matrix(calib: dict, key: str, shape: tuple[int, ...], path: str | Path) -> np.ndarray:
    """``calib[key]`` reshaped to ``shape``.

    Raises:
        DataFormatError: naming the file and key when the key is absent or has the wrong size.
    """
    value = calib.get(key)
    if not isinstance(value, np.ndarray) or value.size != int(np.prod(shape)):
        raise DataFormatError(
            f"KITTI calibration file '{path}' has no numeric {key} of {int(np.prod(shape))} values."
        )
    return value.reshape(shape)


def velo_to_cam_transform(calib_velo: dict, path: str | Path) -> np.ndarray:
    """``(4, 4)`` ``T_cam0_velo`` from a parsed ``calib_velo_to_cam.txt`` (keys ``R``, ``T``)."""
    return rigid_from_calib(calib_velo, path)


def stereo_rig_from_projections(P_left: np.ndarray, P_right: np.ndarray) -> StereoRig:
    """The rectified rig of two ``(3, 4)`` rectified projection matrices (KITTI ``P_rect_02/03``).

    ``P_rect_0i = K [I | t_i]`` maps rectified camera-0 points to camera ``i``'s pixels, so
    ``t_i = K⁻¹ P_rect_0i[:, 3]`` and ``T_right_left = [I | t_right - t_left]``. The baseline is
    ``(P_left[0, 3] - P_right[0, 3]) / fx`` as in Godard et al.'s ``get_focal_length_baseline``.
    """
    t_left = np.linalg.solve(P_left[:, :3], P_left[:, 3])
    t_right = np.linalg.solve(P_right[:, :3], P_right[:, 3])
    T = np.eye(4)
    T[:3, 3] = t_right - t_left
    baseline = float((P_left[0, 3] - P_right[0, 3]) / P_left[0, 0])
    return StereoRig(T_right_left=T, baseline=baseline)


def load_velodyne_points(path: str | Path) -> np.ndarray:
    """A KITTI velodyne scan: ``(N, 4)`` float32 ``(x, y, z, reflectance)`` in the velodyne frame.

    Raises:
        DataFormatError: naming ``path`` when it is missing or its size is not a multiple of
            16 bytes (a truncated scan).
    """
    path = Path(path)
    if not path.is_file():
        raise DataFormatError(f"KITTI velodyne scan '{path}' is missing.")
    raw = np.fromfile(path, dtype=np.uint8)
    if raw.size % 16:
        raise DataFormatError(
            f"KITTI velodyne scan '{path}' is truncated: {raw.size} bytes is not a whole number of "
            "16-byte (x, y, z, reflectance) points."
        )
    return raw.view(np.float32).reshape(-1, 4).copy()


def intrinsics_from_projection(P_rect: np.ndarray, pixel_offset: float = DEVKIT_PIXEL_OFFSET) -> np.ndarray:
    """``(3, 3)`` 0-based intrinsics of a ``(3, 4)`` rectified projection: ``P_rect[:3, :3]``
    with ``cx, cy`` moved by ``-pixel_offset`` (1 for the devkit convention, see module)."""
    K = np.array(P_rect, dtype=np.float64)[:, :3].copy()
    K[0, 2] -= pixel_offset
    K[1, 2] -= pixel_offset
    return K


def _first_point_minimum(depth: np.ndarray, u: np.ndarray, v: np.ndarray, z: np.ndarray) -> None:
    """monodepth2's duplicate rule (``kitti_utils.generate_depth_map``), in place: every index
    ``v · (W - 1) + u - 1`` held by several points gives the pixel of its first point the
    minimum ``z`` of all of them."""
    index = v * (depth.shape[1] - 1) + u - 1
    unique, first, inverse, counts = np.unique(index, return_index=True, return_inverse=True, return_counts=True)
    minimum = np.full(len(unique), np.inf)
    np.minimum.at(minimum, inverse, z)
    dup = counts > 1
    depth[v[first[dup]], u[first[dup]]] = minimum[dup]


def velodyne_to_depth(
    points: np.ndarray,
    P_rect: np.ndarray,
    R_rect: np.ndarray,
    T_cam_velo: np.ndarray,
    image_shape: tuple[int, int],
    matlab_offset: bool = True,
    depth: str = "forward",
    duplicates: str = "monodepth2",
) -> np.ndarray:
    """Sparse depth map of a velodyne scan, as monodepth2's ``generate_depth_map`` (see module).

    ``p = P_rect · R_rect · T_cam_velo · X`` for the points with velodyne ``x >= 0``; pixel
    ``(round(p_x / p_z) - o, round(p_y / p_z) - o)`` with ``o = 1`` if ``matlab_offset`` else 0.

    Args:
        points: ``(N, 3+)`` velodyne points (x forward, y left, z up).
        P_rect: ``(3, 4)`` rectified projection of the camera.
        R_rect: ``(3, 3)`` rectifying rotation ``R_rect_00``.
        T_cam_velo: ``(4, 4)`` velodyne -> camera 0.
        image_shape: ``(H, W)``.
        depth: ``"forward"``: the point's velodyne ``x`` (``vel_depth=True``, monodepth2's
            official GT); ``"camera_z"``: ``p_z``.
        duplicates: ``"monodepth2"``: the last point written per pixel, then its ``sub2ind``
            minimum rule (:func:`_first_point_minimum`), negative depths zeroed; ``"nearest"``:
            points with ``p_z <= 0`` dropped and each pixel keeps its nearest point.

    Returns:
        ``(H, W)`` float32 depth, 0 where no point falls.
    """
    if depth not in VELODYNE_DEPTHS or duplicates not in VELODYNE_DUPLICATES:
        raise ValueError(
            f"depth must be one of {VELODYNE_DEPTHS} and duplicates one of {VELODYNE_DUPLICATES}, "
            f"got {depth!r}, {duplicates!r}."
        )
    h, w = image_shape
    R4 = np.eye(4)
    R4[:3, :3] = R_rect
    velo = np.asarray(points, dtype=np.float64)[:, :3]
    velo = velo[velo[:, 0] >= 0]
    proj = np.concatenate([velo, np.ones((len(velo), 1))], axis=1) @ (P_rect @ R4 @ T_cam_velo).T
    if duplicates == "nearest":
        keep = proj[:, 2] > 0
        velo, proj = velo[keep], proj[keep]
    z = velo[:, 0] if depth == "forward" else proj[:, 2]
    offset = 1 if matlab_offset else 0
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.round(proj[:, 0] / proj[:, 2]) - offset
        v = np.round(proj[:, 1] / proj[:, 2]) - offset
        inside = (u >= 0) & (v >= 0) & (u < w) & (v < h)
    u, v, z = u[inside].astype(np.int64), v[inside].astype(np.int64), z[inside]
    if duplicates == "nearest":
        out = np.full((h, w), np.inf)
        np.minimum.at(out, (v, u), z)
        out[np.isinf(out)] = 0.0
    else:
        out = np.zeros((h, w))
        out[v, u] = z
        _first_point_minimum(out, u, v, z)
        out[out < 0] = 0.0
    return out.astype(np.float32)


def rigid_from_calib(calib: dict, path: str | Path) -> np.ndarray:
    """``(4, 4)`` rigid transform of a parsed KITTI calibration with keys ``R`` (9) and ``T`` (3)."""
    T = np.eye(4)
    T[:3, :3] = calib_matrix(calib, "R", (3, 3), path)
    T[:3, 3] = calib_matrix(calib, "T", (3,), path)
    return T


def kitti_T_cam_imu(
    cam_to_cam: dict, T_cam0_velo: np.ndarray, T_velo_imu: np.ndarray, cam: int = 2, path: str | Path = ""
) -> np.ndarray:
    """``(4, 4)`` IMU -> rectified camera ``cam``, as pykitti's ``raw._load_calib`` chains it:
    ``T_N · R_rect_00 · T_cam0_velo · T_velo_imu`` with ``T_N`` the x shift ``P_rect_0N[0, 3] / fx``.

    Args:
        cam_to_cam: parsed ``calib_cam_to_cam.txt`` (:func:`read_kitti_calib`) of file ``path``.
        T_cam0_velo: ``(4, 4)`` velodyne -> unrectified camera 0 (``calib_velo_to_cam.txt``).
        T_velo_imu: ``(4, 4)`` IMU -> velodyne (``calib_imu_to_velo.txt``).
    """
    P = calib_matrix(cam_to_cam, f"P_rect_0{cam}", (3, 4), path)
    shift = np.eye(4)
    shift[0, 3] = P[0, 3] / P[0, 0]
    rect = np.eye(4)
    rect[:3, :3] = calib_matrix(cam_to_cam, "R_rect_00", (3, 3), path)
    return shift @ rect @ T_cam0_velo @ T_velo_imu


def mercator_from_latlon(lat, lon, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """pykitti's ``pose_from_oxts_packet`` translation: ``(tx, ty)`` in metres of (lat, lon) in degrees,
    ``tx = s·lon·π·r/180``, ``ty = s·r·ln tan((90 + lat)·π/360)``, ``r`` = :data:`EARTH_RADIUS`."""
    lat, lon = np.asarray(lat, dtype=np.float64), np.asarray(lon, dtype=np.float64)
    tx = scale * lon * np.pi * EARTH_RADIUS / 180.0
    ty = scale * EARTH_RADIUS * np.log(np.tan((90.0 + lat) * np.pi / 360.0))
    return tx, ty


def rotation_from_oxts(roll, pitch, yaw) -> np.ndarray:
    """``(..., 3, 3)`` ``R = Rz(yaw) · Ry(pitch) · Rx(roll)`` of OXTS angles in radians (pykitti's order)."""
    roll, pitch, yaw = (np.asarray(a, dtype=np.float64) for a in (roll, pitch, yaw))
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    R = np.empty(roll.shape + (3, 3))
    R[..., 0, :] = np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1)
    R[..., 1, :] = np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1)
    R[..., 2, :] = np.stack([-sp, cp * sr, cp * cr], -1)
    return R


def oxts_T_w_imu(packets: np.ndarray) -> np.ndarray:
    """``(F, 4, 4)`` IMU poses of ``(F, 30)`` OXTS packets, pykitti's ``oxts[i].T_w_imu``.

    East-North-Up metres: ``t = (tx, ty, alt)`` (:func:`mercator_from_latlon` with the scale
    ``cos(lat_0)`` of the first packet) minus the first packet's ``t``;
    ``R`` = :func:`rotation_from_oxts` of (roll, pitch, yaw).
    """
    packets = np.asarray(packets, dtype=np.float64)
    scale = float(np.cos(packets[0, 0] * np.pi / 180.0))
    tx, ty = mercator_from_latlon(packets[:, 0], packets[:, 1], scale)
    t = np.stack([tx, ty, packets[:, 2]], axis=-1)
    T = np.tile(np.eye(4), (len(packets), 1, 1))
    T[:, :3, :3] = rotation_from_oxts(packets[:, 3], packets[:, 4], packets[:, 5])
    T[:, :3, 3] = t - t[0]
    return T


def read_oxts_packets(folder: str | Path, num_frames: int) -> np.ndarray:
    """``(F, 30)`` float64 packets of ``<drive>/oxts/data/%010d.txt``, one file per frame.

    Raises:
        DataFormatError: naming the folder when it holds another number of packets than
            ``num_frames``, or the file whose line does not hold 30 numbers.
    """
    files = numbered_files(folder, (".txt",), "KITTI OXTS")
    if len(files) != num_frames:
        raise DataFormatError(f"KITTI OXTS folder '{folder}' holds {len(files)} packets for {num_frames} frames.")
    packets = []
    for path in files:
        try:
            values = [float(v) for v in path.read_text().split()]
        except ValueError:
            values = []
        if len(values) != OXTS_PACKET_SIZE:
            raise DataFormatError(f"KITTI OXTS packet '{path}' does not hold {OXTS_PACKET_SIZE} numbers.")
        packets.append(values)
    return np.asarray(packets, dtype=np.float64)


class KittiRawLayout:
    """KITTI raw drives as sequences named ``<date>/<date>_drive_XXXX_sync``.

    Args:
        root: folder holding the ``<date>`` folders.
        depth_source: ``"proj_depth"`` (benchmark PNGs), ``"velodyne"`` (scans projected as
            :func:`velodyne_to_depth`) or ``"dense"`` (an alias of ``"proj_depth"``: the
            synthetic trees write dense depth there).
        split_dir: folder of ``<name>_files.txt`` (default ``<root>/splits``).
        velodyne_depth: ``"forward"`` (monodepth2's ``vel_depth=True``) or ``"camera_z"``.
        velodyne_duplicates: ``"monodepth2"`` (its ``sub2ind`` rule) or ``"nearest"``.
        pixel_convention: ``"devkit"`` (``P_rect`` is 1-based: LiDAR pixels ``round(u) - 1``,
            intrinsics ``cx - 1, cy - 1``) or ``"zero_based"`` (see module).
    """

    def __init__(
        self,
        root: str | Path,
        depth_source: str = "proj_depth",
        split_dir: str | Path | None = None,
        velodyne_depth: str = "forward",
        velodyne_duplicates: str = "monodepth2",
        pixel_convention: str = "devkit",
    ) -> None:
        for name, value, choices in (
            ("depth_source", depth_source, DEPTH_SOURCES),
            ("velodyne_depth", velodyne_depth, VELODYNE_DEPTHS),
            ("velodyne_duplicates", velodyne_duplicates, VELODYNE_DUPLICATES),
            ("pixel_convention", pixel_convention, PIXEL_CONVENTIONS),
        ):
            if value not in choices:
                raise ValueError(f"{name} must be one of {', '.join(choices)}, got {value!r}.")
        self.root = str(root)
        self.depth_source = depth_source
        self.split_dir = Path(split_dir) if split_dir else Path(root) / "splits"
        self.velodyne_depth_kind = velodyne_depth
        self.velodyne_duplicates = velodyne_duplicates
        self.pixel_convention = pixel_convention
        root_path = Path(root)
        if not root_path.is_dir():
            raise DataFormatError(f"KITTI raw root folder '{root_path}' is missing.")
        self._drives: dict[str, Path] = {}
        for date_dir in sorted(
            p for p in root_path.iterdir() if p.is_dir() and _DATE.fullmatch(p.name)
        ):
            for drive in sorted(date_dir.glob(f"{date_dir.name}_drive_*_sync")):
                if drive.is_dir():
                    self._drives[f"{date_dir.name}/{drive.name}"] = drive
        if not self._drives:
            raise DataFormatError(
                f"KITTI raw root folder '{root_path}' holds no <date>/<date>_drive_XXXX_sync folders."
            )
        self._frames: dict[tuple[str, str], list[Path]] = {}
        self._calib: dict[str, dict] = {}
        self._velo_to_cam: dict[str, np.ndarray] = {}
        self._poses: dict[str, np.ndarray | None] = {}

    # -- helpers -----------------------------------------------------------------------
    def _drive(self, sequence: str) -> Path:
        drive = self._drives.get(sequence)
        if drive is None:
            raise DataFormatError(f"KITTI drive folder '{Path(self.root) / sequence}' is missing.")
        return drive

    def _images(self, sequence: str, side: str) -> list[Path]:
        key = (sequence, check_side(side))
        if key not in self._frames:
            folder = self._drive(sequence) / f"image_0{_CAMERA[side]}" / "data"
            self._frames[key] = numbered_files(folder, IMAGE_EXTENSIONS, "KITTI image")
        return self._frames[key]

    def _cam_calib(self, sequence: str) -> tuple[dict, Path]:
        date = sequence.split("/")[0]
        path = Path(self.root) / date / "calib_cam_to_cam.txt"
        if date not in self._calib:
            self._calib[date] = read_kitti_calib(path)
        return self._calib[date], path

    def projection(self, sequence: str, side: str = "l") -> np.ndarray:
        """``(3, 4)`` ``P_rect_02`` (left) or ``P_rect_03`` (right) of the drive's date."""
        calib, path = self._cam_calib(sequence)
        return calib_matrix(calib, f"P_rect_0{_CAMERA[check_side(side)]}", (3, 4), path)

    # -- SequenceLayout ----------------------------------------------------------------
    def sequences(self) -> list[str]:
        """Names ``<date>/<date>_drive_XXXX_sync`` of all drives, sorted."""
        return sorted(self._drives)

    def num_frames(self, sequence: str) -> int:
        """Number of left images of the drive (frame ``k`` is file ``%010d`` of ``k``)."""
        return len(self._images(sequence, "l"))

    def image_path(self, sequence: str, frame: int, side: str = "l") -> Path:
        """Path of a frame's image, built as monodepth2's ``get_image_path``."""
        extension = self._images(sequence, "l")[0].suffix
        return (
            self._drive(sequence)
            / f"image_0{_CAMERA[check_side(side)]}"
            / "data"
            / f"{frame:010d}{extension}"
        )

    def image(self, sequence: str, frame: int, side: str = "l") -> np.ndarray:
        """``(H0, W0, 3)`` uint8 RGB of camera 2 (``l``) or 3 (``r``)."""
        return read_rgb(self.image_path(sequence, frame, side), "KITTI image")

    def intrinsics(self, sequence: str, side: str = "l") -> np.ndarray:
        """``(3, 3)`` 0-based intrinsics of ``P_rect_02`` (or ``P_rect_03``) of the drive's date:
        :func:`intrinsics_from_projection` (principal point ``-1`` under the devkit convention)."""
        offset = DEVKIT_PIXEL_OFFSET if self.pixel_convention == "devkit" else 0.0
        return intrinsics_from_projection(self.projection(sequence, side), offset)

    def velodyne_path(self, sequence: str, frame: int) -> Path:
        """``<drive>/velodyne_points/data/%010d.bin``."""
        return self._drive(sequence) / "velodyne_points" / "data" / f"{frame:010d}.bin"

    def _T_cam0_velo(self, sequence: str) -> np.ndarray:
        """``(4, 4)`` velodyne -> camera 0 of the drive's date (``calib_velo_to_cam.txt``)."""
        date = sequence.split("/")[0]
        if date not in self._velo_to_cam:
            velo_path = Path(self.root) / date / "calib_velo_to_cam.txt"
            self._velo_to_cam[date] = velo_to_cam_transform(read_kitti_calib(velo_path), velo_path)
        return self._velo_to_cam[date]

    def T_cam2_imu(self, sequence: str) -> np.ndarray:
        """``(4, 4)`` IMU -> rectified camera 2 of the drive's date (:func:`kitti_T_cam_imu`;
        pykitti's ``calib.T_cam2_imu``)."""
        calib, path = self._cam_calib(sequence)
        imu_path = Path(self.root) / sequence.split("/")[0] / "calib_imu_to_velo.txt"
        T_velo_imu = rigid_from_calib(read_kitti_calib(imu_path), imu_path)
        return kitti_T_cam_imu(calib, self._T_cam0_velo(sequence), T_velo_imu, 2, path)

    def velodyne_depth(self, sequence: str, frame: int, side: str = "l") -> np.ndarray:
        """``(H0, W0)`` float32 sparse depth of the frame's scan (:func:`velodyne_to_depth`),
        at the ``S_rect_02`` image size like monodepth2."""
        calib, path = self._cam_calib(sequence)
        T_cam_velo = self._T_cam0_velo(sequence)
        width, height = calib_matrix(calib, "S_rect_02", (2,), path)
        return velodyne_to_depth(
            load_velodyne_points(self.velodyne_path(sequence, frame)),
            self.projection(sequence, side),
            calib_matrix(calib, "R_rect_00", (3, 3), path),
            T_cam_velo,
            (int(height), int(width)),
            matlab_offset=self.pixel_convention == "devkit",
            depth=self.velodyne_depth_kind,
            duplicates=self.velodyne_duplicates,
        )

    def depth_path(self, sequence: str, frame: int, side: str = "l") -> Path:
        """``<drive>/proj_depth/groundtruth/image_0x/%010d.png`` as monodepth2's ``KITTIDepthDataset``."""
        folder = (
            self._drive(sequence)
            / "proj_depth"
            / "groundtruth"
            / f"image_0{_CAMERA[check_side(side)]}"
        )
        return folder / f"{frame:010d}.png"

    def depth(self, sequence: str, frame: int, side: str = "l") -> np.ndarray | None:
        """``(H0, W0)`` float32 depth in metres (0 = invalid) from ``depth_source``.

        ``proj_depth``: PNG / 256; ``None`` when the frame has no PNG but the drive has the
        folder (the benchmark's unannotated first / last five frames).
        """
        if self.depth_source == "velodyne":
            return self.velodyne_depth(sequence, frame, side)
        path = self.depth_path(sequence, frame, side)
        if not path.parent.is_dir():
            raise DataFormatError(f"KITTI depth folder '{path.parent}' is missing.")
        if not path.exists():
            return None
        return read_png_uint16(path, "KITTI depth PNG").astype(np.float32) / 256.0

    def oxts_camera_poses(self, sequence: str) -> np.ndarray:
        """``(F, 4, 4)`` ``T_world_cam2`` of the drive's OXTS packets, the world being camera 2 at
        frame 0: ``C_0⁻¹ · C_k`` with ``C_k = T_w_imu[k] · T_cam2_imu⁻¹`` (:func:`oxts_T_w_imu`)."""
        folder = self._drive(sequence) / "oxts" / "data"
        T_w_imu = oxts_T_w_imu(read_oxts_packets(folder, self.num_frames(sequence)))
        cameras = T_w_imu @ np.linalg.inv(self.T_cam2_imu(sequence))
        return np.linalg.inv(cameras[0]) @ cameras

    def pose(self, sequence: str, frame: int) -> np.ndarray | None:
        """``(4, 4)`` T_world_cam2 from ``<drive>/poses.txt``; without it from the OXTS packets
        (:meth:`oxts_camera_poses`, world = the first camera); None when the drive has neither."""
        if sequence not in self._poses:
            drive = self._drive(sequence)
            path = drive / "poses.txt"
            if path.exists():
                self._poses[sequence] = read_pose_file(path, self.num_frames(sequence))
            elif (drive / "oxts" / "data").is_dir():
                self._poses[sequence] = self.oxts_camera_poses(sequence)
            else:
                self._poses[sequence] = None
        poses = self._poses[sequence]
        return None if poses is None else poses[frame].copy()

    def stereo(self, sequence: str) -> StereoRig | None:
        """The rig of ``P_rect_02`` / ``P_rect_03`` (:func:`stereo_rig_from_projections`);
        None when the drive has no ``image_03``."""
        if not (self._drive(sequence) / "image_03" / "data").is_dir():
            return None
        return stereo_rig_from_projections(
            self.projection(sequence, "l"), self.projection(sequence, "r")
        )

    def split(self, name: str) -> list[SplitEntry]:
        """Entries of ``<split_dir>/<name>_files.txt``; each must name an existing drive and frame.

        Raises:
            DataFormatError: naming the split file and line otherwise.
        """
        path = self.split_dir / f"{name}_files.txt"
        entries = []
        for sequence, frame, side, line in read_split_file(path):
            if sequence not in self._drives:
                raise DataFormatError(
                    f"Split file '{path}' line {line} names drive '{sequence}', which is not under '{self.root}'."
                )
            if not 0 <= frame < self.num_frames(sequence):
                raise DataFormatError(
                    f"Split file '{path}' line {line} names frame {frame} of '{sequence}', "
                    f"which has {self.num_frames(sequence)} frames."
                )
            entries.append(SplitEntry(sequence, frame, side))
        return entries


def read_pose_file(path: str | Path, num_frames: int | None = None) -> np.ndarray:
    """``(F, 4, 4)`` poses from a KITTI odometry-style file: one row-major 3x4 matrix per line.

    Raises:
        DataFormatError: naming ``path`` when a line does not hold 12 numbers or the number
            of lines differs from ``num_frames``.
    """
    path = Path(path)
    if not path.is_file():
        raise DataFormatError(f"Pose file '{path}' is missing.")
    rows = []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        try:
            values = [float(v) for v in line.split()]
        except ValueError:
            values = []
        if len(values) != 12:
            raise DataFormatError(f"Pose file '{path}' line {number} does not hold 12 numbers.")
        rows.append(values)
    if num_frames is not None and len(rows) != num_frames:
        raise DataFormatError(f"Pose file '{path}' has {len(rows)} poses for {num_frames} frames.")
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    poses[:, :3, :] = np.asarray(rows, dtype=np.float64).reshape(-1, 3, 4)
    return poses
