"""KITTI raw camera poses from the OXTS packets when a drive has no ``poses.txt`` (real KITTI raw).

The reference is pykitti (https://github.com/utiasSTARS/pykitti): ``pykitti/utils.py``
``load_oxts_packets_and_poses`` / ``pose_from_oxts_packet`` (Mercator scale from the first
packet's latitude, ``R = Rz(yaw) Ry(pitch) Rx(roll)``, ``T_w_imu`` with the first position as
origin) and ``pykitti/raw.py`` ``raw._load_calib`` (``T_cam2_imu = T2 · R_rect_00 ·
T_cam0_velo · T_velo_imu``). pykitti itself is run here (a dev dependency), not re-typed.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pykitti
import pytest

from depthstream.data.formats import DataFormatError
from depthstream.data.formats.kitti_raw import (
    KittiRawLayout,
    oxts_T_w_imu,
    read_oxts_packets,
    rotation_from_oxts,
)
from depthstream.data.synth.writers import write_kitti_raw
from depthstream.evaluation.endoscopy import evaluate_pose
from test_formats_kitti import CAM_TO_CAM, VELO_TO_CAM
from test_pykitti import _rot
from test_synth_writers import make_sequence

DATE = "2011_09_26"
DRIVE = f"{DATE}/{DATE}_drive_0001_sync"
FRAMES = 6


def _wobbly_poses(frames: int) -> np.ndarray:
    """Renderer-world ``T_world_cam2`` (x right, y down, z forward) driving ~9 m per frame
    while turning, pitching, rolling and climbing, so every OXTS field and angle matters."""
    poses = np.tile(np.eye(4), (frames, 1, 1))
    for k in range(frames):
        poses[k, :3, :3] = _rot(1, 0.3 + 0.05 * k) @ _rot(0, -0.02 * k) @ _rot(2, 0.03 * np.sin(k))
        poses[k, :3, 3] = (4.0 + 2.0 * k, -1.65 - 0.3 * k, 9.0 * k + 0.5 * k * k)
    return poses


@pytest.fixture(scope="module")
def trees(tmp_path_factory):
    """One drive written twice: with its ``poses.txt`` and (as real KITTI) without it."""
    base = make_sequence(frames=FRAMES)
    seq = dataclasses.replace(base, poses=_wobbly_poses(FRAMES))
    with_file, without = tmp_path_factory.mktemp("with_poses"), tmp_path_factory.mktemp("oxts_only")
    for root in (with_file, without):
        write_kitti_raw(root, DATE, 1, seq, gray=False)
    (without / DRIVE / "poses.txt").unlink()
    return with_file, without, seq


def test_oxts_camera_poses_equal_the_rendered_poses(trees):
    with_file, without, seq = trees
    oxts = KittiRawLayout(without)
    poses = np.stack([oxts.pose(DRIVE, k) for k in range(FRAMES)])
    # the world of OXTS poses is camera 2 at frame 0: the rendered poses seen from their first camera
    expected = np.linalg.inv(seq.poses[0]) @ seq.poses
    np.testing.assert_allclose(poses, expected, atol=1e-6)
    np.testing.assert_allclose(poses[0], np.eye(4), atol=1e-12)
    assert np.abs(poses[-1, :3, 3]).max() > 50  # a long, non-trivial drive
    # with the file the layout keeps reading it (the renderer's world)
    np.testing.assert_allclose(KittiRawLayout(with_file).pose(DRIVE, 3), seq.poses[3], atol=1e-11)  # %.12e text


def _pykitti_camera_poses(root) -> tuple[np.ndarray, np.ndarray]:
    """pykitti's ``oxts[i].T_w_imu`` and its camera-2 poses ``T_w_imu · T_cam2_imu⁻¹``."""
    data = pykitti.raw(str(root), DATE, "0001")
    T_w_imu = np.stack([o.T_w_imu for o in data.oxts])
    return T_w_imu, T_w_imu @ np.linalg.inv(data.calib.T_cam2_imu)


def test_oxts_poses_equal_pykitti(trees):
    _, without, _ = trees
    layout = KittiRawLayout(without)
    T_w_imu, cameras = _pykitti_camera_poses(without)
    packets = read_oxts_packets(without / DRIVE / "oxts" / "data", FRAMES)
    np.testing.assert_allclose(oxts_T_w_imu(packets), T_w_imu, rtol=0, atol=1e-9)
    data = pykitti.raw(str(without), DATE, "0001")
    np.testing.assert_allclose(layout.T_cam2_imu(DRIVE), data.calib.T_cam2_imu, rtol=0, atol=1e-12)
    expected = np.linalg.inv(cameras[0]) @ cameras
    np.testing.assert_allclose([layout.pose(DRIVE, k) for k in range(FRAMES)], expected, atol=1e-9)


def test_real_kitti_calibration_goes_through_the_rectification(trees, tmp_path):
    """With KITTI's own 2011_09_26 calibration (R_rect_00 ≠ I, camera 2 6 cm off camera 0, a
    real IMU mount) the chain still equals pykitti's, and the camera poses differ from the IMU's."""
    import shutil

    _, without, _ = trees
    root = tmp_path / "kitti"
    shutil.copytree(without, root)
    # pykitti also reshapes P_rect_01 (KITTI's) and R_rect_01..03 (R_rect_00's values stand in:
    # no camera-2 transform uses them)
    r_rect = next(line for line in CAM_TO_CAM.splitlines() if line.startswith("R_rect_00")).split(":")[1]
    extra = "P_rect_01: 7.215377e+02 0.000000e+00 6.095593e+02 -3.875744e+02 0.000000e+00 7.215377e+02 " \
            "1.728540e+02 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00\n"
    extra += "".join(f"R_rect_0{c}:{r_rect}\n" for c in (1, 2, 3))
    (root / DATE / "calib_cam_to_cam.txt").write_text(CAM_TO_CAM + extra)
    (root / DATE / "calib_velo_to_cam.txt").write_text(VELO_TO_CAM)
    (root / DATE / "calib_imu_to_velo.txt").write_text(
        "calib_time: 25-May-2012 16:47:16\n"
        "R: 9.999976e-01 7.553071e-04 -2.035826e-03 -7.854027e-04 9.998898e-01 -1.482298e-02 "
        "2.024406e-03 1.482454e-02 9.998881e-01\nT: -8.086759e-01 3.195559e-01 -7.997231e-01\n"
    )
    layout = KittiRawLayout(root)
    data = pykitti.raw(str(root), DATE, "0001")
    np.testing.assert_allclose(layout.T_cam2_imu(DRIVE), data.calib.T_cam2_imu, rtol=0, atol=1e-12)
    unrectified = data.calib.T_cam0_velo_unrect @ data.calib.T_velo_imu
    assert np.abs(layout.T_cam2_imu(DRIVE)[:3, :3] - unrectified[:3, :3]).max() > 5e-3  # R_rect_00 is applied
    _, cameras = _pykitti_camera_poses(root)
    expected = np.linalg.inv(cameras[0]) @ cameras
    poses = np.stack([layout.pose(DRIVE, k) for k in range(FRAMES)])
    np.testing.assert_allclose(poses, expected, atol=1e-9)
    imu_motion = np.linalg.inv(data.oxts[0].T_w_imu) @ data.oxts[-1].T_w_imu
    assert np.abs(poses[-1, :3, 3] - imu_motion[:3, 3]).max() > 1.0  # the mount matters


def test_oxts_rotation_order_by_hand():
    # yaw turns east (x) towards north (y); pitch "front down" turns x towards -z; roll "left
    # side up" turns the left axis (y) towards up (z)
    np.testing.assert_allclose(rotation_from_oxts(0.0, 0.0, np.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(rotation_from_oxts(0.0, np.pi / 2, 0.0) @ [1, 0, 0], [0, 0, -1], atol=1e-15)
    np.testing.assert_allclose(rotation_from_oxts(np.pi / 2, 0.0, 0.0) @ [0, 1, 0], [0, 0, 1], atol=1e-15)
    angles = (0.1, -0.2, 0.7)
    np.testing.assert_allclose(rotation_from_oxts(*angles), _rot(2, 0.7) @ _rot(1, -0.2) @ _rot(0, 0.1), atol=1e-15)
    # one degree of latitude north of 49° is ~111.2 km · cos(49°) on the Mercator scale of the first packet
    packets = np.zeros((2, 30))
    packets[:, 0], packets[1, 0] = 49.0, 49.001
    T = oxts_T_w_imu(packets)
    assert T[1, 1, 3] == pytest.approx(6378137.0 * np.deg2rad(0.001), rel=1e-4)
    np.testing.assert_array_equal(T[0], np.eye(4))


def _perturbed_relative_poses(seq_poses: np.ndarray):
    """A pose function that returns the true ``T_i_(i+1)`` with 20 % short translations and a
    small extra turn: the k-th call answers pair (k, k+1) (evaluate_pose walks the pairs in order)."""
    rel = np.linalg.inv(seq_poses[:-1]) @ seq_poses[1:]
    rel[:, :3, 3] *= 0.8
    rel[:, :3, :3] = rel[:, :3, :3] @ _rot(1, 0.01)
    calls = iter(range(len(rel)))
    return lambda previous, current: rel[next(calls)]


def test_pose_evaluation_on_a_tree_without_poses_file(trees):
    with_file, without, seq = trees
    reports = [
        evaluate_pose(_perturbed_relative_poses(seq.poses), KittiRawLayout(root), DRIVE)
        for root in (with_file, without)
    ]
    a, b = (r.as_dict() for r in reports)
    assert a["snippet_ate_mean"] > 0.1 and a["trajectory_ate"] > 0.1  # the perturbation is seen
    for key in ("snippet_ate_mean", "snippet_ate_std", "snippet_re_mean", "snippet_re_std", "trajectory_ate"):
        assert b[key] == pytest.approx(a[key], rel=1e-6, abs=1e-9), key


def test_bad_oxts_files_name_the_file(trees, tmp_path):
    import shutil

    _, without, _ = trees
    root = tmp_path / "kitti"
    shutil.copytree(without, root)
    packet = root / DRIVE / "oxts" / "data" / f"{2:010d}.txt"
    packet.write_text("49.0 8.4 112.0\n")
    with pytest.raises(DataFormatError, match=r"0000000002\.txt' does not hold 30 numbers"):
        KittiRawLayout(root).pose(DRIVE, 0)
    packet.unlink()
    with pytest.raises(DataFormatError, match=f"oxts.data' holds {FRAMES - 1} packets for {FRAMES} frames"):
        KittiRawLayout(root).pose(DRIVE, 0)
    shutil.rmtree(root / DRIVE / "oxts")
    assert KittiRawLayout(root).pose(DRIVE, 0) is None  # neither poses.txt nor OXTS: no poses
    shutil.copytree(without / DRIVE / "oxts", root / DRIVE / "oxts")
    (root / DATE / "calib_imu_to_velo.txt").unlink()
    with pytest.raises(DataFormatError, match=r"calib_imu_to_velo\.txt' is missing"):
        KittiRawLayout(root).pose(DRIVE, 0)
