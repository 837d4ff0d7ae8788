"""KITTI raw and KITTI 2015 readers on hand-made trees in the real formats (no writer involved)."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
from PIL import Image

from depthstream.data.formats import DataFormatError, open_layout
from depthstream.data.formats.base import SplitEntry
from depthstream.data.formats.kitti_raw import (
    KittiRawLayout,
    load_velodyne_points,
    read_kitti_calib,
    stereo_rig_from_projections,
    velodyne_to_depth,
)
from depthstream.data.formats.kitti_stereo2015 import KittiStereo2015Layout

# The 2011_09_26 calibration as KITTI ships it (abridged to the keys readers use, plus the
# string-valued calib_time line).
CAM_TO_CAM = """calib_time: 09-Jan-2012 13:57:47
corner_dist: 9.950000e-02
S_00: 1.392000e+03 5.120000e+02
K_00: 9.842439e+02 0.000000e+00 6.900000e+02 0.000000e+00 9.808141e+02 2.331966e+02 0.000000e+00 0.000000e+00 1.000000e+00
D_00: -3.728755e-01 2.037299e-01 2.219027e-03 1.383707e-03 -7.233722e-02
S_rect_00: 1.242000e+03 3.750000e+02
R_rect_00: 9.999239e-01 9.837760e-03 -7.445048e-03 -9.869795e-03 9.999421e-01 -4.278459e-03 7.402527e-03 4.351614e-03 9.999631e-01
P_rect_00: 7.215377e+02 0.000000e+00 6.095593e+02 0.000000e+00 0.000000e+00 7.215377e+02 1.728540e+02 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00
S_rect_02: 1.242000e+03 3.750000e+02
P_rect_02: 7.215377e+02 0.000000e+00 6.095593e+02 4.485728e+01 0.000000e+00 7.215377e+02 1.728540e+02 2.163791e-01 0.000000e+00 0.000000e+00 1.000000e+00 2.745884e-03
S_rect_03: 1.242000e+03 3.750000e+02
P_rect_03: 7.215377e+02 0.000000e+00 6.095593e+02 -3.395242e+02 0.000000e+00 7.215377e+02 1.728540e+02 2.199936e+00 0.000000e+00 0.000000e+00 1.000000e+00 2.729905e-03
"""
VELO_TO_CAM = """calib_time: 15-Mar-2012 11:37:16
R: 7.533745e-03 -9.999714e-01 -6.166020e-04 1.480249e-02 7.280733e-04 -9.998902e-01 9.998621e-01 7.523790e-03 1.480755e-02
T: -4.069766e-03 -7.631618e-02 -2.717806e-01
delta_f: 0.000000e+00 0.000000e+00
delta_c: 0.000000e+00 0.000000e+00
"""
DRIVE = "2011_09_26/2011_09_26_drive_0001_sync"


def _save(path, array):
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(array).save(path)


def make_kitti_tree(root, frames=3, ext=".png", right=True):
    rng = np.random.default_rng(0)
    (root / "2011_09_26").mkdir(parents=True)
    (root / "2011_09_26" / "calib_cam_to_cam.txt").write_text(CAM_TO_CAM)
    (root / "2011_09_26" / "calib_velo_to_cam.txt").write_text(VELO_TO_CAM)
    images = rng.integers(0, 256, (frames, 2, 6, 10, 3), dtype=np.uint8)
    for k in range(frames):
        _save(root / DRIVE / "image_02" / "data" / f"{k:010d}{ext}", images[k, 0])
        if right:
            _save(root / DRIVE / "image_03" / "data" / f"{k:010d}{ext}", images[k, 1])
    return images


def test_calibration_parser_reads_kitti_text(tmp_path):
    (tmp_path / "c.txt").write_text(CAM_TO_CAM + "\n\n")
    calib = read_kitti_calib(tmp_path / "c.txt")
    assert calib["calib_time"] == "09-Jan-2012 13:57:47"
    np.testing.assert_array_equal(calib["S_rect_02"], [1242.0, 375.0])
    assert calib["P_rect_03"].reshape(3, 4)[0, 3] == -339.5242


def test_stereo_rig_from_real_kitti_projections(tmp_path):
    calib = read_kitti_calib(_write(tmp_path / "c.txt", CAM_TO_CAM))
    P2, P3 = calib["P_rect_02"].reshape(3, 4), calib["P_rect_03"].reshape(3, 4)
    rig = stereo_rig_from_projections(P2, P3)
    assert rig.baseline == pytest.approx((44.85728 + 339.5242) / 721.5377, rel=1e-12)
    assert rig.baseline == pytest.approx(0.532725, abs=1e-6)
    fx, cx, cy = 721.5377, 609.5593, 172.8540
    t2 = np.array(
        [(44.85728 - cx * 2.745884e-03) / fx, (2.163791e-01 - cy * 2.745884e-03) / fx, 2.745884e-03]
    )
    t3 = np.array(
        [(-339.5242 - cx * 2.729905e-03) / fx, (2.199936 - cy * 2.729905e-03) / fx, 2.729905e-03]
    )
    np.testing.assert_allclose(rig.T_right_left[:3, 3], t3 - t2, rtol=1e-9)
    np.testing.assert_array_equal(rig.T_right_left[:3, :3], np.eye(3))


def _write(path, text):
    path.write_text(text)
    return path


def test_velodyne_to_depth_by_hand():
    """P = [[100, 0, 50, 0], [0, 100, 20, 0], [0, 0, 1, 0]], velodyne axes as KITTI's."""
    P = np.array([[100.0, 0, 50, 0], [0, 100.0, 20, 0], [0, 0, 1.0, 0]])
    T = np.array([[0.0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, -0.27], [0, 0, 0, 1]])
    points = np.array(
        [
            [10.27, 0.0, 0.0, 0.5],  # camera (0, 0, 10) -> pixel (50, 20), depth 10
            [5.27, 0.0, 0.0, 0.5],  # same pixel, nearer: kept
            [10.27, -1.0, 0.5, 0.5],  # camera (1, -0.5, 10) -> pixel (60, 15)
            [-5.0, 0.0, 0.0, 0.5],  # behind the velodyne: dropped
            [0.1, 0.0, 0.0, 0.5],  # in front of the velodyne, behind the camera: dropped
            [10.27, 9.0, 0.0, 0.5],  # camera x = -9 -> u = -40: outside
        ],
        dtype=np.float32,
    )
    exact = velodyne_to_depth(
        points, P, np.eye(3), T, (40, 100), matlab_offset=False, depth="camera_z", duplicates="nearest"
    )
    expected = np.zeros((40, 100), dtype=np.float32)
    expected[20, 50] = 5.0
    expected[15, 60] = 10.0
    np.testing.assert_allclose(exact, expected, atol=2e-6)
    matlab = velodyne_to_depth(points, P, np.eye(3), T, (40, 100), depth="camera_z", duplicates="nearest")
    np.testing.assert_allclose(matlab[19, 49], 5.0, atol=2e-6)
    np.testing.assert_allclose(matlab[14, 59], 10.0, atol=2e-6)
    assert (matlab > 0).sum() == 2
    # forward distance (monodepth2's vel_depth=True): the velodyne x, 0.27 m more than camera z
    forward = velodyne_to_depth(points, P, np.eye(3), T, (40, 100), duplicates="nearest")
    np.testing.assert_allclose(forward[[19, 14], [49, 59]], [5.27, 10.27], atol=2e-6)
    # monodepth2 keeps the point behind the camera (velodyne x = 0.1 >= 0, camera z < 0): it
    # projects to pixel (50, 20) too and, being the smallest, wins there
    md2 = velodyne_to_depth(points, P, np.eye(3), T, (40, 100))
    np.testing.assert_allclose(md2[[19, 14], [49, 59]], [0.1, 10.27], atol=2e-6)
    assert (md2 > 0).sum() == 2


def test_velodyne_nearest_point_is_per_pixel_not_monodepth2_sub2ind():
    """Pixels (5, 99) and (6, 0) of a 100-wide image collide under monodepth2's
    ``row * (n - 1) + col - 1``; each must keep its own depth."""
    P = np.array([[100.0, 0, 0, 0], [0, 100.0, 0, 0], [0, 0, 1.0, 0]])
    T = np.array([[0.0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1]])

    def velo_point(u, v, z):  # camera (u z / 100, v z / 100, z) in velodyne axes
        return [z, -u * z / 100, -v * z / 100, 0.0]

    points = np.array([velo_point(99, 5, 10.0), velo_point(0, 6, 5.0)], dtype=np.float32)
    depth = velodyne_to_depth(points, P, np.eye(3), T, (10, 100), matlab_offset=False, duplicates="nearest")
    assert depth[5, 99] == pytest.approx(10.0, rel=1e-6)
    assert depth[6, 0] == pytest.approx(5.0, rel=1e-6)
    # monodepth2's rule (the default): the collision gives the first point's pixel the minimum
    md2 = velodyne_to_depth(points, P, np.eye(3), T, (10, 100), matlab_offset=False)
    assert md2[5, 99] == pytest.approx(5.0, rel=1e-6) and md2[6, 0] == pytest.approx(5.0, rel=1e-6)


def test_kitti_raw_layout_reads_images_depth_poses_and_splits(tmp_path):
    images = make_kitti_tree(tmp_path, frames=3)
    drive = tmp_path / DRIVE
    depth = np.array([[0, 256, 512], [1000, 65535, 0]], dtype=np.uint16)
    for k in range(3):
        _save(drive / "proj_depth" / "groundtruth" / "image_02" / f"{k:010d}.png", depth)
    poses = [np.hstack([np.eye(3), [[k + 1.0], [2.0], [3.0]]]) for k in range(3)]
    (drive / "poses.txt").write_text(
        "".join(" ".join(f"{v:e}" for v in p.ravel()) + "\n" for p in poses)
    )
    (tmp_path / "splits").mkdir()
    (tmp_path / "splits" / "train_files.txt").write_text(f"{DRIVE} 1 l\n{DRIVE} 2 r\n\n")

    layout = KittiRawLayout(tmp_path)
    assert layout.sequences() == [DRIVE] and layout.num_frames(DRIVE) == 3
    np.testing.assert_array_equal(layout.image(DRIVE, 2, "l"), images[2, 0])
    np.testing.assert_array_equal(layout.image(DRIVE, 2, "r"), images[2, 1])
    np.testing.assert_array_equal(layout.depth(DRIVE, 0), depth.astype(np.float32) / 256)
    assert layout.depth(DRIVE, 0).dtype == np.float32
    np.testing.assert_allclose(layout.pose(DRIVE, 1)[:3, 3], [2.0, 2.0, 3.0])
    np.testing.assert_array_equal(layout.pose(DRIVE, 1)[3], [0, 0, 0, 1])
    # the devkit's 1-based P_rect: the 0-based principal point is one pixel up-left
    np.testing.assert_allclose(
        layout.intrinsics(DRIVE, "r"), [[721.5377, 0, 608.5593], [0, 721.5377, 171.854], [0, 0, 1]]
    )
    np.testing.assert_allclose(
        KittiRawLayout(tmp_path, pixel_convention="zero_based").intrinsics(DRIVE)[:2, 2], [609.5593, 172.854]
    )
    assert layout.split("train") == [SplitEntry(DRIVE, 1, "l"), SplitEntry(DRIVE, 2, "r")]
    assert layout.stereo(DRIVE).baseline == pytest.approx(0.532725, abs=1e-6)
    # the benchmark has no annotation for some frames: None when the folder exists
    (drive / "proj_depth" / "groundtruth" / "image_02" / f"{2:010d}.png").unlink()
    assert layout.depth(DRIVE, 2) is None
    # open_layout: empty split_dir means the default, depth_source reaches the reader
    opened = open_layout("kitti_raw", str(tmp_path), split_dir="", depth_source="velodyne")
    assert opened.depth_source == "velodyne" and opened.split("train") == layout.split("train")


def test_kitti_raw_jpg_monocular_and_without_poses(tmp_path):
    make_kitti_tree(tmp_path, frames=2, ext=".jpg", right=False)
    layout = KittiRawLayout(tmp_path)
    path = tmp_path / DRIVE / "image_02" / "data" / "0000000001.jpg"  # monodepth2's --png off
    assert layout.image_path(DRIVE, 1) == path
    np.testing.assert_array_equal(
        layout.image(DRIVE, 1), np.asarray(Image.open(path).convert("RGB"))
    )
    assert layout.pose(DRIVE, 0) is None and layout.stereo(DRIVE) is None


def test_velodyne_depth_uses_s_rect_02_image_size(tmp_path):
    make_kitti_tree(tmp_path, frames=1)
    scan = tmp_path / DRIVE / "velodyne_points" / "data" / f"{0:010d}.bin"
    scan.parent.mkdir(parents=True)
    np.array([[10.0, 0.0, 0.0, 1.0], [-10.0, 0.0, 0.0, 1.0]], dtype=np.float32).tofile(scan)
    depth = KittiRawLayout(tmp_path, depth_source="velodyne", velodyne_depth="camera_z").depth(DRIVE, 0)
    assert depth.shape == (375, 1242) and (depth > 0).sum() == 1
    forward = KittiRawLayout(tmp_path, depth_source="velodyne").depth(DRIVE, 0)  # vel_depth: velodyne x
    assert forward.max() == 10.0 and ((forward > 0) == (depth > 0)).all()
    # camera 0 = R (10, 0, 0) + T; rectified z = row 3 of R_rect_00; plus P_rect_02[2, 3]
    cam0 = np.array(
        [
            7.533745e-03 * 10 - 4.069766e-03,
            1.480249e-02 * 10 - 7.631618e-02,
            9.998621e-01 * 10 - 2.717806e-01,
        ]
    )
    z = 7.402527e-03 * cam0[0] + 4.351614e-03 * cam0[1] + 9.999631e-01 * cam0[2] + 2.745884e-03
    assert depth.max() == pytest.approx(z, rel=1e-6)
    np.testing.assert_array_equal(load_velodyne_points(scan)[1], [-10.0, 0.0, 0.0, 1.0])


@pytest.mark.parametrize(
    "corrupt, call, names",
    [
        (
            lambda r: (r / "2011_09_26" / "calib_cam_to_cam.txt").unlink(),
            lambda layout: layout.intrinsics(DRIVE),
            "calib_cam_to_cam.txt",
        ),
        (
            lambda r: _write(r / "2011_09_26" / "calib_cam_to_cam.txt", "P_rect_02 1 2 3\n"),
            lambda layout: layout.intrinsics(DRIVE),
            "calib_cam_to_cam.txt",
        ),
        (
            lambda r: _write(r / "2011_09_26" / "calib_cam_to_cam.txt", "P_rect_02: 1 2 3\n"),
            lambda layout: layout.intrinsics(DRIVE),
            "P_rect_02",
        ),
        (
            lambda r: (r / DRIVE / "image_02" / "data" / f"{1:010d}.png").write_bytes(
                b"\x89PNG garbage"
            ),
            lambda layout: layout.image(DRIVE, 1),
            f"{1:010d}.png",
        ),
        (lambda r: None, lambda layout: layout.image(DRIVE, 7), f"{7:010d}.png"),
        (lambda r: None, lambda layout: layout.depth(DRIVE, 0), "proj_depth"),
        (
            lambda r: _write(r / DRIVE / "poses.txt", "1 2 3\n"),
            lambda layout: layout.pose(DRIVE, 0),
            "poses.txt",
        ),
        (
            lambda r: _write(r / "splits" / "test_files.txt", f"{DRIVE} x l\n"),
            lambda layout: layout.split("test"),
            "test_files.txt",
        ),
        (
            lambda r: _write(
                r / "splits" / "test_files.txt", "2011_09_26/2011_09_26_drive_0009_sync 1 l\n"
            ),
            lambda layout: layout.split("test"),
            "line 1",
        ),
        (
            lambda r: _write(r / "splits" / "test_files.txt", f"{DRIVE} 99 l\n"),
            lambda layout: layout.split("test"),
            "frame 99",
        ),
        (lambda r: None, lambda layout: layout.split("val"), "val_files.txt"),
    ],
)
def test_kitti_raw_bad_files_name_the_file(tmp_path, corrupt, call, names):
    make_kitti_tree(tmp_path, frames=3)
    (tmp_path / "splits").mkdir()
    corrupt(tmp_path)
    with pytest.raises(DataFormatError, match=names.replace(".", r"\.")):
        call(KittiRawLayout(tmp_path))


def test_truncated_velodyne_scan_and_8_bit_depth_are_rejected(tmp_path):
    make_kitti_tree(tmp_path, frames=1)
    scan = tmp_path / DRIVE / "velodyne_points" / "data" / f"{0:010d}.bin"
    scan.parent.mkdir(parents=True)
    scan.write_bytes(np.zeros(17, dtype=np.uint8).tobytes())
    with pytest.raises(DataFormatError, match=r"0000000000\.bin' is truncated"):
        KittiRawLayout(tmp_path, depth_source="velodyne").depth(DRIVE, 0)
    _save(
        tmp_path / DRIVE / "proj_depth" / "groundtruth" / "image_02" / f"{0:010d}.png",
        np.zeros((4, 4), np.uint8),
    )
    with pytest.raises(DataFormatError, match="not a single-channel 16-bit PNG"):
        KittiRawLayout(tmp_path).depth(DRIVE, 0)


def test_kitti_raw_root_without_drives(tmp_path):
    with pytest.raises(DataFormatError, match="holds no"):
        KittiRawLayout(tmp_path)
    with pytest.raises(DataFormatError, match="is missing"):
        KittiRawLayout(tmp_path / "nope")
    with pytest.raises(ValueError, match="depth_source"):
        KittiRawLayout(tmp_path, depth_source="lidar")


# ----------------------------------------------------------------------------------------
# KITTI 2015


def make_stereo2015_tree(root, width=10, calib=True):
    rng = np.random.default_rng(1)
    base = root / "training"
    images = rng.integers(0, 256, (2, 2, 4, width, 3), dtype=np.uint8)
    for i, image_id in enumerate(("000000", "000001")):
        for side, folder in enumerate(("image_2", "image_3")):
            _save(base / folder / f"{image_id}_10.png", images[i, side])
            _save(base / folder / f"{image_id}_11.png", images[i, side][::-1])
        disparity = np.zeros((4, width), dtype=np.uint16)
        disparity[1, 2] = 640  # 2.5 px
        disparity[2, 3] = 256  # 1 px
        _save(base / "disp_noc_0" / f"{image_id}_10.png", disparity)
        disparity[0, 0] = 512
        _save(base / "disp_occ_0" / f"{image_id}_10.png", disparity)
        if calib:
            _write_parent(base / "calib_cam_to_cam" / f"{image_id}.txt", CAM_TO_CAM)
    return images


def _write_parent(path, text):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


def test_kitti_stereo2015_reads_images_disparity_and_calibration(tmp_path):
    images = make_stereo2015_tree(tmp_path)
    layout = KittiStereo2015Layout(tmp_path)
    assert layout.sequences() == ["000000", "000001"] and layout.num_frames("000001") == 2
    np.testing.assert_array_equal(layout.image("000001", 0, "r"), images[1, 1])
    np.testing.assert_array_equal(layout.image("000001", 1, "l"), images[1, 0][::-1])
    baseline = (44.85728 + 339.5242) / 721.5377
    depth = layout.depth("000000", 0)
    assert depth[1, 2] == pytest.approx(721.5377 * baseline / 2.5, rel=1e-6)
    assert depth[2, 3] == pytest.approx(721.5377 * baseline, rel=1e-6)
    assert (depth > 0).sum() == 2  # noc
    assert (KittiStereo2015Layout(tmp_path, disparity="occ").depth("000000", 0) > 0).sum() == 3
    assert layout.depth("000000", 1) is None and layout.depth("000000", 0, "r") is None
    assert layout.split("test") == [SplitEntry("000000", 0, "l"), SplitEntry("000001", 0, "l")]
    _write_parent(tmp_path / "splits" / "val_files.txt", "000001 10 l\n000000 11 r\n")
    assert layout.split("val") == [SplitEntry("000001", 0, "l"), SplitEntry("000000", 1, "r")]


def test_kitti_stereo2015_falls_back_to_godards_focal_table(tmp_path):
    make_stereo2015_tree(tmp_path, width=1242, calib=False)
    layout = KittiStereo2015Layout(tmp_path)
    with warnings.catch_warnings(record=True):
        warnings.simplefilter("always")
        depth = layout.depth("000000", 0)
    assert depth[1, 2] == pytest.approx(721.5377 * 0.54 / 2.5, rel=1e-6)
    assert layout.stereo("000000").baseline == 0.54
    assert layout.intrinsics("000000")[0, 0] == 721.5377


def test_kitti_stereo2015_errors_name_the_file(tmp_path):
    make_stereo2015_tree(tmp_path, width=10, calib=False)
    with pytest.raises(DataFormatError, match=r"calib_cam_to_cam.000000\.txt' is missing"):
        KittiStereo2015Layout(tmp_path).intrinsics("000000")
    (tmp_path / "training" / "disp_noc_0" / "000001_10.png").unlink()
    with pytest.raises(DataFormatError, match=r"000001_10\.png"):
        KittiStereo2015Layout(tmp_path).disparity_map("000001")
    with pytest.raises(DataFormatError, match="image_2"):
        KittiStereo2015Layout(tmp_path / "training")


def test_kitti_stereo2015_evaluation_reports_d1_all_and_epe(tmp_path):
    """A constant 5 px prediction on the hand-made tree: noc GT (2.5 px, 1 px) gives errors
    2.5 (inlier) and 4 px (outlier); occ adds 2 px, error exactly 3 px (not > 3: inlier)."""
    from depthstream.config import EvalConfig
    from depthstream.evaluation.stereo import evaluate_kitti_stereo2015

    make_stereo2015_tree(tmp_path, width=10)
    cfg = EvalConfig(crop="none", max_depth=1000.0)  # this tree's GT depths are 150-400 m
    report = evaluate_kitti_stereo2015(lambda image: np.full(image.shape[:2], 0.5, np.float32), tmp_path, cfg)
    extra = report.extra
    assert extra["d1_all_noc"] == pytest.approx(50.0) and extra["d1_all_occ"] == pytest.approx(100.0 / 3)
    assert extra["epe_noc"] == pytest.approx(3.25) and extra["epe_occ"] == pytest.approx(9.5 / 3)
    assert extra["disparity_pixels_noc"] == 4 and extra["disparity_pixels_occ"] == 6  # 2 images
    assert "d1_all_noc: 50.0000" in report.markdown()
    from depthstream.evaluation.runner import write_report

    data = json.loads(write_report(report, tmp_path / "out").json_path.read_text())
    assert data["d1_all_occ"] == pytest.approx(100.0 / 3)


def test_cli_and_library_agree_on_the_kitti_2015_protocol(tmp_path):
    """`depthstream evaluate --format kitti_stereo2015` scores as STEREO_EVAL: no crop, every
    GT pixel, 1e-3..80 m clamp (the issue: the CLI used the Garg crop, the library none)."""
    from depthstream.cli import _evaluation_protocol, _parser
    from depthstream.evaluation.stereo import STEREO_EVAL

    make_stereo2015_tree(tmp_path, width=10)
    args = _parser().parse_args(
        ["evaluate", "x.pt", "--data", str(tmp_path), "--format", "kitti_stereo2015", "--no-median-scaling"]
    )
    _, cfg, entries, summary = _evaluation_protocol(args)
    for field in ("crop", "gt_mask", "min_depth", "max_depth", "median_scaling", "resize"):
        assert getattr(cfg, field) == getattr(STEREO_EVAL, field), field
    assert len(entries) == 2 and summary["name"] == "kitti_stereo2015" and summary["crop"] == "none"
