"""KITTI raw's OXTS (GPS/IMU) packets and sensor timestamps for rendered drives.

With them a synthetic drive opens in the tools users already have: pykitti's
``pykitti.raw(basedir, date, drive)`` and the KITTI raw devkit read ``oxts/data/%010d.txt``,
``oxts/dataformat.txt`` and every sensor's ``timestamps.txt``.

Conventions (KITTI raw's ``dataformat.txt``, pykitti ``utils.pose_from_oxts_packet``):

* the IMU frame is x forward, y left, z up; the world is East-North-Up, and the IMU's pose
  in it is ``T_w_imu = [Rz(yaw) Ry(pitch) Rx(roll) | t]`` (roll: left side up is positive,
  pitch: front down, yaw: counter-clockwise from east);
* ``t`` is the Mercator projection of (lat, lon) with the scale ``s = cos(lat_0)`` of the
  first packet, ``t = (s·lon·π·r/180, s·r·ln tan((90 + lat)·π/360), alt)``, ``r = 6378137``
  m; pykitti subtracts the first packet's ``t``, so its world's origin is the first position.

:data:`T_ENU_WORLD` puts the renderer's world (x right, y down = gravity, z forward along
the street) into East-North-Up (x east, y north, z up: the street runs north), so
``T_w_imu = T_ENU_WORLD · T_world_cam2 · T_cam2_imu``, and :func:`oxts_packets` inverts
pykitti's formulas exactly: pykitti's ``oxts[i].T_w_imu`` gives back these poses up to the
first position (and float64 rounding of the text, ~1e-7 m). The forward direction, packets
to poses, is the reader's (:func:`depthstream.data.formats.kitti_raw.oxts_T_w_imu`).

Velocities, accelerations and angular rates are central differences of the poses at the
frame rate (KITTI: 10 Hz); accelerations are specific forces (gravity included, ``az ≈ 9.81``
at rest, as an accelerometer measures). The status fields are those of an RTK-fixed KITTI
packet (``navstat 4, posmode 4, velmode 4, orimode 0``) with accuracies 0: the poses are exact.
"""

from __future__ import annotations

import datetime as dt
from pathlib import Path

import numpy as np
import torch
from kornia.geometry.conversions import rotation_matrix_to_axis_angle

# the forward formulas (packet -> pose) are the reader's; this module inverts them
from depthstream.data.formats.kitti_raw import EARTH_RADIUS, mercator_from_latlon

#: the 30 fields of an OXTS packet, in file order (KITTI raw ``oxts/dataformat.txt``)
OXTS_FIELDS = (
    ("lat", "latitude of the oxts-unit (deg)"),
    ("lon", "longitude of the oxts-unit (deg)"),
    ("alt", "altitude of the oxts-unit (m)"),
    ("roll", "roll angle (rad), 0 = level, positive = left side up, range: -pi .. +pi"),
    ("pitch", "pitch angle (rad), 0 = level, positive = front down, range: -pi/2 .. +pi/2"),
    ("yaw", "heading (rad), 0 = east, positive = counter clockwise, range: -pi .. +pi"),
    ("vn", "velocity towards north (m/s)"),
    ("ve", "velocity towards east (m/s)"),
    ("vf", "forward velocity, i.e. parallel to earth-surface (m/s)"),
    ("vl", "leftward velocity, i.e. parallel to earth-surface (m/s)"),
    ("vu", "upward velocity, i.e. perpendicular to earth-surface (m/s)"),
    ("ax", "acceleration in x, i.e. in direction of vehicle front (m/s^2)"),
    ("ay", "acceleration in y, i.e. in direction of vehicle left (m/s^2)"),
    ("az", "acceleration in z, i.e. in direction of vehicle top (m/s^2)"),
    ("af", "forward acceleration (m/s^2)"),
    ("al", "leftward acceleration (m/s^2)"),
    ("au", "upward acceleration (m/s^2)"),
    ("wx", "angular rate around x (rad/s)"),
    ("wy", "angular rate around y (rad/s)"),
    ("wz", "angular rate around z (rad/s)"),
    ("wf", "angular rate around forward axis (rad/s)"),
    ("wl", "angular rate around leftward axis (rad/s)"),
    ("wu", "angular rate around upward axis (rad/s)"),
    ("pos_accuracy", "position accuracy (north/east in m)"),
    ("vel_accuracy", "velocity accuracy (north/east in m/s)"),
    ("navstat", "navigation status (4: RTK fixed)"),
    ("numsats", "number of satellites tracked by primary GPS receiver"),
    ("posmode", "position mode of primary GPS receiver"),
    ("velmode", "velocity mode of primary GPS receiver"),
    ("orimode", "orientation mode of primary GPS receiver"),
)
#: (lat deg, lon deg, alt m) of a drive's first frame (Karlsruhe, where KITTI was recorded)
GEO_ORIGIN = (49.011, 8.4235, 112.0)
GRAVITY = 9.81
#: KITTI's camera / LiDAR / GPS rate (Hz)
KITTI_FRAME_RATE = 10.0
#: renderer world (x right, y down, z forward) -> East-North-Up: x -> E, z -> N, -y -> U
T_ENU_WORLD = np.array(
    [[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)
_STATUS = (0.0, 0.0, 4, 0, 4, 4, 0)  # pos_accuracy, vel_accuracy, navstat, numsats, modes


def latlon_from_mercator(tx, ty, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`mercator_from_latlon`: (lat, lon) in degrees of ``(tx, ty)`` metres."""
    tx, ty = np.asarray(tx, dtype=np.float64), np.asarray(ty, dtype=np.float64)
    lon = tx * 180.0 / (scale * np.pi * EARTH_RADIUS)
    lat = np.arctan(np.exp(ty / (scale * EARTH_RADIUS))) * 360.0 / np.pi - 90.0
    return lat, lon


def euler_from_rotation(R: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(roll, pitch, yaw)`` with ``R = Rz(yaw) · Ry(pitch) · Rx(roll)`` (pykitti's order).

    Args:
        R: ``(..., 3, 3)`` rotations (pitch in ``[-π/2, π/2]``; gimbal lock at ``±π/2``).

    Returns:
        three ``(...)`` arrays in radians.
    """
    R = np.asarray(R, dtype=np.float64)
    roll = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    pitch = np.arctan2(-R[..., 2, 0], np.hypot(R[..., 0, 0], R[..., 1, 0]))
    yaw = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    return roll, pitch, yaw


def _angular_rates(R: np.ndarray, frame_rate: float) -> np.ndarray:
    """``(F, 3)`` body-frame angular velocity: central differences of ``log(R_iᵀ R_(i+1))``."""
    if len(R) < 2:
        return np.zeros((len(R), 3))
    steps = np.einsum("nji,njk->nik", R[:-1], R[1:])  # R_i^T R_(i+1)
    omega = rotation_matrix_to_axis_angle(torch.from_numpy(steps)).numpy() * frame_rate
    rates = np.empty((len(R), 3))
    rates[0], rates[-1] = omega[0], omega[-1]
    rates[1:-1] = 0.5 * (omega[:-1] + omega[1:])
    return rates


def _heading_frame(yaw: np.ndarray) -> np.ndarray:
    """``(F, 3, 3)`` ``Rz(yaw)``: the vehicle's forward / left / up axes parallel to the earth."""
    c, s = np.cos(yaw), np.sin(yaw)
    H = np.zeros((len(yaw), 3, 3))
    H[:, 0, 0], H[:, 0, 1], H[:, 1, 0], H[:, 1, 1], H[:, 2, 2] = c, -s, s, c, 1.0
    return H


def oxts_packets(
    T_w_imu: np.ndarray, frame_rate: float = KITTI_FRAME_RATE, origin=GEO_ORIGIN
) -> np.ndarray:
    """The OXTS packets whose pykitti poses are ``T_w_imu`` (see the module).

    Args:
        T_w_imu: ``(F, 4, 4)`` IMU poses in East-North-Up metres (any origin: pykitti moves
            it to the first position).
        frame_rate: packets per second, for the velocities and rates.
        origin: (lat, lon, alt) of the first packet.

    Returns:
        ``(F, 30)`` float64 in :data:`OXTS_FIELDS` order.
    """
    T = np.asarray(T_w_imu, dtype=np.float64)
    R, p = T[:, :3, :3], T[:, :3, 3] - T[0, :3, 3]
    lat0, lon0, alt0 = origin
    scale = float(np.cos(lat0 * np.pi / 180.0))
    tx0, ty0 = mercator_from_latlon(lat0, lon0, scale)
    lat, lon = latlon_from_mercator(tx0 + p[:, 0], ty0 + p[:, 1], scale)
    roll, pitch, yaw = euler_from_rotation(R)
    dt_s = 1.0 / frame_rate
    grad = (lambda x: np.gradient(x, dt_s, axis=0)) if len(T) > 1 else np.zeros_like
    v = grad(p)
    f = grad(v) + np.array([0.0, 0.0, GRAVITY])  # specific force in ENU
    H = _heading_frame(yaw)
    w_body = _angular_rates(R, frame_rate)
    v_h = np.einsum("nji,nj->ni", H, v)  # forward, left, up
    a_body = np.einsum("nji,nj->ni", R, f)
    a_h = np.einsum("nji,nj->ni", H, f)
    w_h = np.einsum("nji,njk,nk->ni", H, R, w_body)
    status = np.broadcast_to(np.asarray(_STATUS, dtype=np.float64), (len(T), len(_STATUS)))
    columns = [lat, lon, alt0 + p[:, 2], roll, pitch, yaw, v[:, 1], v[:, 0], v_h[:, 0], v_h[:, 1], v[:, 2]]
    return np.column_stack(columns + [a_body, a_h, w_body, w_h, status])


def format_oxts_packet(packet: np.ndarray) -> str:
    """One ``oxts/data`` line: 25 floats (``%.15g``, lat/lon to ~1e-8 m) then 5 integers."""
    values = np.asarray(packet, dtype=np.float64) + 0.0  # no "-0"
    return " ".join([f"{v:.15g}" for v in values[:25]] + [str(int(v)) for v in values[25:]])


def kitti_timestamps(start: dt.datetime, count: int, frame_rate: float = KITTI_FRAME_RATE) -> list[str]:
    """``count`` KITTI timestamps ``YYYY-MM-DD HH:MM:SS.nnnnnnnnn`` (nanoseconds) at ``frame_rate``."""
    step_ns = round(1e9 / frame_rate)
    out = []
    for i in range(count):
        seconds, ns = divmod(i * step_ns, 10**9)
        t = start + dt.timedelta(seconds=seconds)
        out.append(f"{t:%Y-%m-%d %H:%M:%S}.{ns:09d}")
    return out


def drive_start_time(date: str, drive: int) -> dt.datetime:
    """The synthetic start time of a drive: its date at 13:00 plus ``drive`` minutes."""
    day = dt.datetime.strptime(date, "%Y_%m_%d")
    return day + dt.timedelta(hours=13, minutes=drive)


def write_lines(path: Path, lines: list[str]) -> Path:
    """Write ``lines`` with a newline after each (pykitti cuts 4 characters off every line)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(line + "\n" for line in lines))
    return path


def write_oxts(drive_dir: Path, T_w_imu: np.ndarray, stamps: list[str], frame_rate: float) -> None:
    """``oxts/data/%010d.txt`` (one packet each), ``oxts/timestamps.txt``, ``oxts/dataformat.txt``."""
    packets = oxts_packets(T_w_imu, frame_rate)
    for frame, packet in enumerate(packets):
        write_lines(drive_dir / "oxts" / "data" / f"{frame:010d}.txt", [format_oxts_packet(packet)])
    write_lines(drive_dir / "oxts" / "timestamps.txt", stamps)
    write_lines(drive_dir / "oxts" / "dataformat.txt", [f"{k}: {d}" for k, d in OXTS_FIELDS])
