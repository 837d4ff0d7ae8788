"""A synthetic KITTI raw drive opens in pykitti (utiasSTARS/pykitti ``pykitti.raw``) and
gives back the poses, calibration and LiDAR scans the renderer meant."""

import dataclasses
import datetime as dt

import numpy as np
import pykitti
import pytest

from depthstream.data.formats.kitti_raw import DEVKIT_PIXEL_OFFSET
from depthstream.data.synth.oxts import T_ENU_WORLD
from depthstream.data.synth.velodyne import simulate_velodyne
from depthstream.data.synth.writers import write_kitti_raw
from test_synth_writers import make_sequence

DATE = "2011_09_26"
FRAMES = 5


def _rot(axis: int, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    root = tmp_path_factory.mktemp("kitti")
    seq = make_sequence(frames=FRAMES)  # forward 0.5 m per frame, turning right 1.5 deg per frame
    scans = [simulate_velodyne(seq, f) for f in range(FRAMES)]
    write_kitti_raw(root, DATE, 1, seq, scans)
    return root, seq, scans


def _camera_poses(data) -> np.ndarray:
    """pykitti's poses of camera 2: ``T_w_imu · T_cam2_imu⁻¹``."""
    return np.stack([o.T_w_imu @ np.linalg.inv(data.calib.T_cam2_imu) for o in data.oxts])


def test_pykitti_reproduces_the_rendered_poses(drive):
    root, seq, _ = drive
    data = pykitti.raw(str(root), DATE, "0001")
    assert len(data) == len(data.oxts) == FRAMES
    poses = _camera_poses(data)
    # pykitti's world is East-North-Up with its origin at the first IMU position: the
    # renderer's world turned by T_ENU_WORLD and shifted, the motion between frames exact
    expected = T_ENU_WORLD @ seq.poses
    np.testing.assert_allclose(poses[:, :3, :3], expected[:, :3, :3], atol=1e-9)
    shift = poses[0, :3, 3] - expected[0, :3, 3]
    np.testing.assert_allclose(poses[:, :3, 3], expected[:, :3, 3] + shift, atol=1e-6)
    np.testing.assert_allclose(data.oxts[0].T_w_imu[:3, 3], 0.0, atol=1e-9)
    for i in range(1, FRAMES):
        rel = np.linalg.inv(poses[0]) @ poses[i]
        np.testing.assert_allclose(rel, np.linalg.inv(seq.poses[0]) @ seq.poses[i], atol=1e-6)
    # KITTI's conventions: level driving, heading north (pi/2) turning clockwise, 10 Hz
    packets = [o.packet for o in data.oxts]
    assert all(abs(p.roll) < 1e-12 and abs(p.pitch) < 1e-12 for p in packets)
    np.testing.assert_allclose(
        [p.yaw for p in packets], np.pi / 2 - np.deg2rad(1.5) * np.arange(FRAMES), atol=1e-12
    )
    assert packets[0].vf == pytest.approx(5.0, rel=0.05) and packets[0].az == pytest.approx(9.81)
    assert packets[2].wz == pytest.approx(-np.deg2rad(1.5) * 10.0, rel=1e-9)
    steps = np.diff([t.timestamp() for t in data.timestamps])
    np.testing.assert_allclose(steps, 0.1, atol=1e-6)
    assert data.timestamps[0] == dt.datetime(2011, 9, 26, 13, 1)


def test_oxts_roll_pitch_and_altitude_follow_kitti(drive, tmp_path):
    _, seq, _ = drive
    # the camera pitched down by 0.1 rad, rolled left side up by 0.05 rad, 1 m higher at frame 1
    poses = seq.poses[:2].copy()
    poses[1, :3, :3] = poses[1, :3, :3] @ _rot(0, -0.1) @ _rot(2, 0.05)
    poses[1, 1, 3] -= 1.0  # world y points down
    tilted = dataclasses.replace(
        seq, rgb=seq.rgb[:2], depth=seq.depth[:2], rgb_right=seq.rgb_right[:2],
        depth_right=seq.depth_right[:2], poses=poses,
    )
    write_kitti_raw(tmp_path, DATE, 2, tilted)
    data = pykitti.raw(str(tmp_path), DATE, "0002")
    second = data.oxts[1].packet
    # R = Rz(yaw) Ry(pitch) Rx(roll) over the IMU's x forward, y left, z up
    assert second.pitch == pytest.approx(0.1, abs=1e-9)  # positive = front down
    assert second.roll == pytest.approx(0.05, abs=1e-9)  # positive = left side up
    imu_rise = (T_ENU_WORLD @ poses @ data.calib.T_cam2_imu)[:, 2, 3]
    assert second.alt - data.oxts[0].packet.alt == pytest.approx(imu_rise[1] - imu_rise[0], abs=1e-9)
    rel = np.linalg.inv(_camera_poses(data)[0]) @ _camera_poses(data)[1]
    np.testing.assert_allclose(rel, np.linalg.inv(poses[0]) @ poses[1], atol=1e-6)


def test_pykitti_reads_calibration_images_and_velodyne(drive):
    root, seq, scans = drive
    data = pykitti.raw(str(root), DATE, "0001")
    calib = data.calib
    # pykitti reads P_rect as written: the devkit's 1-based pixels, the renderer's K + (1, 1)
    devkit_K = seq.K.copy()
    devkit_K[:2, 2] += DEVKIT_PIXEL_OFFSET
    for K in (calib.K_cam0, calib.K_cam1, calib.K_cam2, calib.K_cam3):
        np.testing.assert_allclose(K, devkit_K, atol=1e-9)
    assert calib.b_rgb == pytest.approx(seq.baseline, abs=1e-9)
    assert calib.b_gray == pytest.approx(seq.baseline, abs=1e-9)
    # grayscale cameras 0 / 1: the luma of the left / right views
    for k in (0, FRAMES - 1):
        for gray, rgb in ((data.get_cam0(k), seq.rgb[k]), (data.get_cam1(k), seq.rgb_right[k])):
            luma = rgb.astype(np.float64) @ np.array([0.299, 0.587, 0.114])
            assert np.abs(np.asarray(gray, dtype=np.float64) - luma).max() <= 1.0
        np.testing.assert_array_equal(np.asarray(data.get_cam2(k)), seq.rgb[k])
    # the scan is the simulated one, and it lands on the rendered depth through pykitti's calibration
    k = 2
    np.testing.assert_array_equal(data.get_velo(k), scans[k])
    points = np.c_[scans[k][:, :3], np.ones(len(scans[k]))] @ calib.T_cam2_velo.T
    points = points[points[:, 2] > 0.5]
    uvw = points[:, :3] @ calib.P_rect_20[:, :3].T + calib.P_rect_20[:, 3]
    # the devkit's pixel of a projection: round(u) - 1 (1-based P_rect)
    u = np.round(uvw[:, 0] / uvw[:, 2]).astype(int) - int(DEVKIT_PIXEL_OFFSET)
    v = np.round(uvw[:, 1] / uvw[:, 2]).astype(int) - int(DEVKIT_PIXEL_OFFSET)
    h, w = seq.depth.shape[1:]
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    rendered = seq.depth[k][v[inside], u[inside]]
    hit = rendered > 0
    assert hit.sum() > 200
    assert np.median(np.abs(points[inside, 2][hit] - rendered[hit]) / rendered[hit]) < 0.01


def test_every_sensor_has_kitti_timestamps_and_the_oxts_format(drive):
    root, _, _ = drive
    folder = root / DATE / f"{DATE}_drive_0001_sync"
    oxts = (folder / "oxts" / "timestamps.txt").read_text()
    assert len(oxts.splitlines()) == FRAMES and oxts.endswith("\n")
    assert oxts.splitlines()[1] == "2011-09-26 13:01:00.100000000"
    for sensor in ("image_00", "image_01", "image_02", "image_03", "velodyne_points"):
        assert (folder / sensor / "timestamps.txt").read_text() == oxts, sensor
    for name in ("timestamps_start.txt", "timestamps_end.txt"):
        assert (folder / "velodyne_points" / name).read_text() == oxts
    fields = [line.split(":")[0] for line in (folder / "oxts" / "dataformat.txt").read_text().splitlines()]
    assert fields == list(pykitti.utils.OxtsPacket._fields)
    assert (root / DATE / "calib_imu_to_velo.txt").is_file()


def test_without_gray_cameras_pykitti_still_opens_the_drive(drive, tmp_path):
    _, seq, _ = drive
    write_kitti_raw(tmp_path, DATE, 3, seq, gray=False)
    folder = tmp_path / DATE / f"{DATE}_drive_0003_sync"
    assert not (folder / "image_00").exists() and not (folder / "image_01").exists()
    data = pykitti.raw(str(tmp_path), DATE, "0003")
    assert data.cam0_files == [] and len(data.cam2_files) == len(data.oxts) == FRAMES
    assert not (folder / "velodyne_points").exists()  # no scans given, no timestamps either
