"""Writers -> readers round trips, velodyne simulation, monodepth2 / AF-SfMLearner compatibility.

The sequences here are rendered by hand (no dependency on the renderer): a camera rig
looking at an analytic scene of planes — a ground plane, a tilted wall and a square patch
in front of it — whose ``intersect`` is exact ray-plane intersection.
"""

from __future__ import annotations

import importlib.util
import json
import os
import sys
import types
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import tifffile
import torch
from PIL import Image

from depthstream.data.formats import held_out_note, open_layout
from depthstream.data.formats.base import DataFormatError, SplitEntry
from depthstream.data.formats.cityscapes import CityscapesLayout
from depthstream.data.formats.kitti_raw import KittiRawLayout, read_kitti_calib
from depthstream.data.formats.kitti_stereo2015 import KittiStereo2015Layout
from depthstream.data.formats.scared import ScaredLayout
from depthstream.data.synth import sequence_seeds, synthesize
from depthstream.data.synth.velodyne import KITTI_T_CAM_VELO, beam_directions, simulate_velodyne
from depthstream.data.synth.writers import (
    encode_png_uint16,
    holdout_note,
    holdout_splits,
    kitti_cam_to_cam,
    left_right_visible,
    write_cityscapes,
    write_kitti_raw,
    write_kitti_stereo2015,
    write_scared,
    write_split_files,
)
from test_kitti_eigen_protocol import md2_generate_depth_map, md2_read_calib_file

# ----------------------------------------------------------------------------------------
# A hand-made "renderer": planes, optionally bounded, intersected exactly.


@dataclass
class Plane:
    normal: tuple[float, float, float]
    offset: float  # points X with normal . X = offset
    bounds: tuple[float, float, float, float] | None = None  # x_min, x_max, y_min, y_max of the hit


class PlaneScene:
    """``intersect(origins, directions, frame) -> t`` (inf on a miss), like the renderer's."""

    def __init__(self, planes: list[Plane]) -> None:
        self.planes = planes

    def intersect(
        self, origins: torch.Tensor, directions: torch.Tensor, frame: int
    ) -> torch.Tensor:
        o = origins.double()
        d = directions.double()
        best = torch.full(o.shape[:1], float("inf"), dtype=torch.float64)
        for plane in self.planes:
            n = torch.tensor(plane.normal, dtype=torch.float64)
            denom = d @ n
            t = (plane.offset - o @ n) / torch.where(
                denom.abs() > 1e-12, denom, torch.full_like(denom, 1e-12)
            )
            ok = (denom.abs() > 1e-12) & (t > 1e-9)
            if plane.bounds is not None:
                hit = o + t[:, None] * d
                x0, x1, y0, y1 = plane.bounds
                ok &= (hit[:, 0] >= x0) & (hit[:, 0] <= x1) & (hit[:, 1] >= y0) & (hit[:, 1] <= y1)
            best = torch.where(ok & (t < best), t, best)
        return best.to(origins.dtype)


@dataclass
class HandRendered:
    """The fields of the renderer's ``RenderedSequence`` that the writers use."""

    scene: str
    rgb: np.ndarray
    depth: np.ndarray
    rgb_right: np.ndarray | None
    depth_right: np.ndarray | None
    K: np.ndarray
    poses: np.ndarray
    baseline: float | None
    unit: str
    scene_model: object


def render_view(
    scene: PlaneScene, T_world_cam: np.ndarray, K: np.ndarray, h: int, w: int, frame: int
):
    """``(rgb (H, W, 3) uint8, z-depth (H, W) float32)`` of one camera, by ray casting."""
    v, u = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    pix = np.stack([u.ravel(), v.ravel(), np.ones(h * w)], axis=0).astype(np.float64)
    rays = np.linalg.inv(K) @ pix  # z = 1
    norms = np.linalg.norm(rays, axis=0)
    dirs = (T_world_cam[:3, :3] @ (rays / norms)).T
    origins = np.broadcast_to(T_world_cam[:3, 3], dirs.shape)
    t = scene.intersect(
        torch.from_numpy(np.ascontiguousarray(origins)), torch.from_numpy(dirs), frame
    ).numpy()
    hit = np.isfinite(t)
    depth = np.where(hit, t / norms, 0.0).reshape(h, w)
    points = origins + np.where(hit, t, 0.0)[:, None] * dirs
    pattern = (
        np.floor(points[:, 0] * 2) + np.floor(points[:, 1] * 2) + np.floor(points[:, 2] * 2)
    ) % 2
    shade = 60 + 120 * pattern + 30 * np.sin(points[:, 0] * 3.1) + 30 * np.cos(points[:, 2] * 1.7)
    rgb = np.stack([shade, 0.8 * shade + 20, 255 - shade], axis=1)
    rgb = np.where(hit[:, None], rgb, [[120, 170, 250]])
    return np.clip(rgb, 0, 255).astype(np.uint8).reshape(h, w, 3), depth.astype(np.float32)


def street_scene() -> PlaneScene:
    """Ground 1.65 m below the camera start, a tilted wall (with sky above) and a patch."""
    return PlaneScene(
        [
            Plane((0.0, 1.0, 0.0), 1.65),
            Plane((-0.3, 0.0, 1.0), 20.0, bounds=(-100, 100, -4.0, 1.65)),
            Plane((0.0, 0.0, 1.0), 8.0, bounds=(-1.0, 1.0, -1.0, 1.0)),
        ]
    )


def make_sequence(
    h: int = 32,
    w: int = 96,
    frames: int = 4,
    f: float = 50.0,
    baseline: float | None = 0.54,
    scene: PlaneScene | None = None,
    moving: bool = True,
) -> HandRendered:
    """A stereo sequence moving forward 0.5 m per frame (first pose is not identity)."""
    scene = scene or street_scene()
    K = np.array([[f, 0.0, (w - 1) / 2], [0.0, f, (h - 1) / 2], [0.0, 0.0, 1.0]])
    poses, rgb, depth, rgb_r, depth_r = [], [], [], [], []
    for k in range(frames):
        yaw = np.deg2rad(1.5 * k) if moving else 0.0
        T = np.eye(4)
        T[:3, :3] = [[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]]
        T[:3, 3] = (0.3, -0.1, 0.5 * k) if moving else (0.0, 0.0, 0.5 * k)
        poses.append(T)
        image, d = render_view(scene, T, K, h, w, k)
        rgb.append(image)
        depth.append(d)
        if baseline is not None:
            T_left_right = np.eye(4)
            T_left_right[0, 3] = baseline
            image_r, d_r = render_view(scene, T @ T_left_right, K, h, w, k)
            rgb_r.append(image_r)
            depth_r.append(d_r)
    stereo = baseline is not None
    return HandRendered(
        scene="driving",
        rgb=np.stack(rgb),
        depth=np.stack(depth),
        rgb_right=np.stack(rgb_r) if stereo else None,
        depth_right=np.stack(depth_r) if stereo else None,
        K=K,
        poses=np.stack(poses),
        baseline=baseline,
        unit="m",
        scene_model=scene,
    )


@pytest.fixture(scope="module")
def seq() -> HandRendered:
    return make_sequence()


# ----------------------------------------------------------------------------------------
# KITTI raw


def test_kitti_raw_round_trip(tmp_path, seq):
    write_kitti_raw(tmp_path, "2011_09_26", 1, seq)
    layout = KittiRawLayout(tmp_path)
    name = "2011_09_26/2011_09_26_drive_0001_sync"
    assert layout.sequences() == [name]
    assert layout.num_frames(name) == len(seq.rgb)
    for k in range(len(seq.rgb)):
        np.testing.assert_array_equal(layout.image(name, k, "l"), seq.rgb[k])
        np.testing.assert_array_equal(layout.image(name, k, "r"), seq.rgb_right[k])
        for side, truth in (("l", seq.depth[k]), ("r", seq.depth_right[k])):
            depth = layout.depth(name, k, side)
            valid = truth > 0
            assert (depth[~valid] == 0).all() and (depth[valid] > 0).all()
            assert np.abs(depth[valid] - truth[valid]).max() <= 0.5 / 256 + 1e-6
        np.testing.assert_allclose(layout.pose(name, k), seq.poses[k], atol=1e-11)
    assert (seq.depth == 0).any(), "the sky must exercise invalid depth"
    np.testing.assert_allclose(layout.intrinsics(name, "l"), seq.K, rtol=1e-12)
    np.testing.assert_allclose(layout.intrinsics(name, "r"), seq.K, rtol=1e-12)
    rig = layout.stereo(name)
    assert rig.baseline == pytest.approx(0.54, rel=1e-12)
    expected = np.eye(4)
    expected[0, 3] = -0.54
    np.testing.assert_allclose(rig.T_right_left, expected, atol=1e-12)


def test_kitti_calibration_parsed_back_equals_written(tmp_path, seq):
    write_kitti_raw(tmp_path, "2011_09_26", 1, seq)
    parsed = read_kitti_calib(tmp_path / "2011_09_26" / "calib_cam_to_cam.txt")
    written = kitti_cam_to_cam(seq.K, seq.rgb.shape[1:3], 0.54)
    assert set(parsed) == set(written)
    for key, value in written.items():
        if isinstance(value, str):
            assert parsed[key] == value
        else:
            np.testing.assert_allclose(parsed[key], np.ravel(value), rtol=1e-12, atol=1e-300)
    np.testing.assert_allclose(
        parsed["P_rect_03"].reshape(3, 4)[0, 3], -seq.K[0, 0] * 0.54, rtol=1e-12
    )
    velo = read_kitti_calib(tmp_path / "2011_09_26" / "calib_velo_to_cam.txt")
    np.testing.assert_allclose(velo["R"].reshape(3, 3), KITTI_T_CAM_VELO[:3, :3])
    np.testing.assert_allclose(velo["T"], KITTI_T_CAM_VELO[:3, 3])


def test_second_drive_with_other_intrinsics_is_refused(tmp_path, seq):
    write_kitti_raw(tmp_path, "2011_09_26", 1, seq)
    other = make_sequence(frames=1, f=60.0)
    with pytest.raises(ValueError, match="calib_cam_to_cam.txt"):
        write_kitti_raw(tmp_path, "2011_09_26", 2, other)


def test_depth_png_encoding_rounds_and_marks_invalid():
    depth = np.array([[1.0, 1.0 + 1 / 512 + 1e-9, 0.0], [-3.0, np.nan, 300.0]])
    np.testing.assert_array_equal(encode_png_uint16(depth), [[256, 257, 0], [0, 0, 0]])


# ----------------------------------------------------------------------------------------
# velodyne


def test_beam_directions_cover_the_hdl64_field_of_view():
    d = beam_directions(num_beams=64, azimuth_step_deg=0.5, azimuth_range_deg=(-180, 180))
    assert d.shape == (64 * 720, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    elevation = np.rad2deg(np.arcsin(d[:, 2]))
    assert elevation.max() == pytest.approx(2.0) and elevation.min() == pytest.approx(-24.8)
    assert np.unique(np.round(elevation, 6)).size == 64
    # azimuth 0 is forward (+x), positive azimuth to the left (+y)
    forward = d[np.argmin(np.abs(elevation - 2.0))]
    assert forward[1] == pytest.approx(np.sin(np.deg2rad(-180)) * np.cos(np.deg2rad(2)), abs=1e-9)


def test_simulated_scan_hits_the_planes_at_the_right_range():
    seq = make_sequence(frames=1, baseline=None, moving=False)
    scan = simulate_velodyne(seq, 0, azimuth_step_deg=1.0)
    assert scan.dtype == np.float32 and scan.shape[1] == 4
    # every point lies on one of the planes, expressed in the world frame
    T_world_velo = seq.poses[0] @ KITTI_T_CAM_VELO
    world = scan[:, :3].astype(np.float64) @ T_world_velo[:3, :3].T + T_world_velo[:3, 3]
    residuals = np.min(
        np.stack([np.abs(world @ np.array(p.normal) - p.offset) for p in seq.scene_model.planes]),
        axis=0,
    )
    assert residuals.max() < 1e-3
    ranges = np.linalg.norm(scan[:, :3], axis=1)
    assert ranges.max() <= 120.0
    # the lowest beam (-24.8 deg) hits the ground 1.73 m below the scanner at 1.73 / tan(24.8 deg)
    elevation = np.rad2deg(np.arcsin(scan[:, 2] / ranges))
    lowest = scan[np.abs(elevation + 24.8) < 0.01]
    assert len(lowest) == 180  # the whole forward half-sweep of that beam, 1 deg steps
    np.testing.assert_allclose(lowest[:, 2], -1.73, atol=1e-4)
    np.testing.assert_allclose(
        np.hypot(lowest[:, 0], lowest[:, 1]), 1.73 / np.tan(np.deg2rad(24.8)), rtol=1e-4
    )


def test_projected_velodyne_agrees_with_dense_depth(tmp_path):
    """The writer's P_rect is in the devkit's 1-based convention, so the default (``round(u) - 1``)
    projection puts each point on the pixel whose ray hit it."""
    seq = make_sequence(h=64, w=192, frames=2, f=100.0)
    scans = [simulate_velodyne(seq, k) for k in range(2)]
    write_kitti_raw(tmp_path, "2011_09_26", 1, seq, scans)
    name = "2011_09_26/2011_09_26_drive_0001_sync"
    lidar = {"depth_source": "velodyne", "velodyne_depth": "camera_z", "velodyne_duplicates": "nearest"}
    devkit = KittiRawLayout(tmp_path, **lidar)
    zero_based = KittiRawLayout(tmp_path, pixel_convention="zero_based", **lidar)
    for k in range(2):
        sparse = devkit.depth(name, k)
        hit = (sparse > 0) & (seq.depth[k] > 0)
        assert hit.sum() > 500
        rel = np.abs(sparse[hit] - seq.depth[k][hit]) / seq.depth[k][hit]
        assert np.median(rel) < 0.01
        # reading the 1-based P_rect as 0-based moves every point one pixel down-right
        shifted = zero_based.depth(name, k)
        np.testing.assert_array_equal(shifted[1:, 1:], sparse[:-1, :-1])
        np.testing.assert_array_equal(devkit.depth(name, k, "l"), sparse)


# ----------------------------------------------------------------------------------------
# monodepth2 compatibility: its path construction (datasets/kitti_dataset.py) and its
# calibration / velodyne code, restated with their sources in test_kitti_eigen_protocol.py.


def test_tree_is_what_monodepth2_reads(tmp_path):
    seq = make_sequence(h=64, w=192, frames=3, f=100.0)
    scans = [simulate_velodyne(seq, k) for k in range(3)]
    drive = write_kitti_raw(tmp_path, "2011_09_26", 1, seq, scans)
    folder = f"2011_09_26/{drive.name}"
    write_split_files(
        tmp_path / "splits", {"test": [SplitEntry(folder, 1, "l"), SplitEntry(folder, 1, "r")]}
    )
    ours = KittiRawLayout(tmp_path, depth_source="velodyne", velodyne_depth="camera_z")
    side_map = {"2": 2, "3": 3, "l": 2, "r": 3}
    data_path = str(tmp_path)
    for line in (tmp_path / "splits" / "test_files.txt").read_text().splitlines():
        folder_, frame_index, side = line.split()
        frame_index = int(frame_index)
        image_path = os.path.join(
            data_path,
            folder_,
            f"image_0{side_map[side]}/data",
            "{:010d}{}".format(frame_index, ".png"),
        )
        image = np.asarray(Image.open(image_path).convert("RGB"))
        np.testing.assert_array_equal(
            image, (seq.rgb if side == "l" else seq.rgb_right)[frame_index]
        )
        depth_path = os.path.join(
            data_path,
            folder_,
            f"proj_depth/groundtruth/image_0{side_map[side]}",
            f"{frame_index:010d}.png",
        )
        md2_depth = np.array(Image.open(depth_path)).astype(np.float32) / 256
        np.testing.assert_array_equal(
            md2_depth, KittiRawLayout(tmp_path).depth(folder_, frame_index, side)
        )
        calib_path = os.path.join(data_path, folder_.split("/")[0])
        velo_filename = os.path.join(
            data_path, folder_, f"velodyne_points/data/{frame_index:010d}.bin"
        )
        assert os.path.isfile(velo_filename)  # monodepth2's check_depth
        md2 = md2_generate_depth_map(calib_path, velo_filename, side_map[side])  # vel_depth=False
        mine = ours.depth(folder_, frame_index, side)
        np.testing.assert_array_equal(md2 > 0, mine > 0)
        np.testing.assert_allclose(mine, md2, rtol=0, atol=1e-5)
    # Godard's get_focal_length_baseline on our calibration
    cam2cam = md2_read_calib_file(tmp_path / "2011_09_26" / "calib_cam_to_cam.txt")
    P2, P3 = cam2cam["P_rect_02"].reshape(3, 4), cam2cam["P_rect_03"].reshape(3, 4)
    assert P3[0, 3] / -P3[0, 0] - P2[0, 3] / -P2[0, 0] == pytest.approx(seq.baseline)


# ----------------------------------------------------------------------------------------
# KITTI stereo 2015


def test_left_right_visibility_marks_the_occluded_band():
    """Background at 20 m (disparity 2 px), a patch at 8 m (5 px): the 3 background pixels
    left of the patch are hidden from the right camera, and the 2 leftmost columns leave it."""
    scene = PlaneScene([Plane((0, 0, 1), 20.0), Plane((0, 0, 1), 8.0, bounds=(-1, 1, -1, 1))])
    seq = make_sequence(frames=2, f=50.0, baseline=0.8, scene=scene, moving=False)
    fx, b = seq.K[0, 0], seq.baseline
    visible = left_right_visible(fx * b / seq.depth[0], fx * b / seq.depth_right[0])
    expected = np.ones((32, 96), dtype=bool)
    expected[:, :2] = False
    expected[10:22, 39:42] = False
    np.testing.assert_array_equal(visible, expected)


def test_kitti_stereo2015_round_trip(tmp_path):
    scene = PlaneScene([Plane((0, 0, 1), 20.0), Plane((0, 0, 1), 8.0, bounds=(-1, 1, -1, 1))])
    seq = make_sequence(frames=2, f=50.0, baseline=0.8, scene=scene, moving=False)
    write_kitti_stereo2015(tmp_path, 7, seq, frame=0)
    noc = KittiStereo2015Layout(tmp_path)
    occ = KittiStereo2015Layout(tmp_path, disparity="occ")
    assert noc.sequences() == ["000007"] and noc.num_frames("000007") == 2
    for k in (0, 1):
        np.testing.assert_array_equal(noc.image("000007", k, "l"), seq.rgb[k])
        np.testing.assert_array_equal(noc.image("000007", k, "r"), seq.rgb_right[k])
    np.testing.assert_allclose(noc.intrinsics("000007"), seq.K, rtol=1e-12)
    assert noc.stereo("000007").baseline == pytest.approx(0.8, rel=1e-12)
    depth_occ = occ.depth("000007", 0)
    np.testing.assert_allclose(depth_occ, seq.depth[0], rtol=1e-6)
    depth_noc = noc.depth("000007", 0)
    assert (depth_noc[10:22, 39:42] == 0).all() and (depth_noc[:, :2] == 0).all()
    assert (depth_noc > 0).sum() == 32 * 96 - 32 * 2 - 12 * 3
    assert noc.depth("000007", 1) is None and noc.pose("000007", 0) is None


# ----------------------------------------------------------------------------------------
# Cityscapes


def test_cityscapes_round_trip(tmp_path):
    scene = PlaneScene([Plane((0, 0, 1), 20.0), Plane((0, 0, 1), 8.0, bounds=(-1, 1, -1, 1))])
    seq = make_sequence(frames=3, f=50.0, baseline=0.8, scene=scene, moving=False)
    write_cityscapes(tmp_path, "train", "aachen", 4, seq)
    write_cityscapes(tmp_path, "val", "lindau", 1, seq)
    layout = open_layout("cityscapes", tmp_path)
    assert isinstance(layout, CityscapesLayout)
    assert layout.sequences() == ["train/aachen/aachen_000004", "val/lindau/lindau_000001"]
    name = "train/aachen/aachen_000004"
    assert layout.num_frames(name) == 3
    assert layout.image_path(name, 2, "r").name == "aachen_000004_000002_rightImg8bit.png"
    for f in range(3):
        np.testing.assert_array_equal(layout.image(name, f, "l"), seq.rgb[f])
        np.testing.assert_array_equal(layout.image(name, f, "r"), seq.rgb_right[f])
    np.testing.assert_allclose(layout.intrinsics(name), seq.K, rtol=1e-12)
    rig = layout.stereo(name)
    assert rig.baseline == pytest.approx(0.8) and rig.T_right_left[0, 3] == pytest.approx(-0.8)
    # Cityscapes' disparity encoding p = 256 d + 1 rounds d to 1/256 px; depth = fx B / d
    true_disparity = 50.0 * 0.8 / seq.depth[1]
    np.testing.assert_allclose(layout.disparity_map(name, 1), true_disparity, atol=0.5 / 256 + 1e-6)
    np.testing.assert_allclose(layout.depth(name, 1), seq.depth[1], rtol=0.5 / 256 / true_disparity.min() + 1e-6)
    assert layout.depth(name, 0, "r") is None and layout.pose(name, 0) is None
    assert layout.split("val") == [SplitEntry("val/lindau/lindau_000001", f, "l") for f in range(3)]
    (tmp_path / "camera" / "train" / "aachen" / "aachen_000004_000000_camera.json").write_text("{}")
    with pytest.raises(DataFormatError, match="aachen_000004_000000_camera.json"):
        CityscapesLayout(tmp_path).intrinsics(name)
    with pytest.raises(DataFormatError, match="leftImg8bit_sequence"):
        CityscapesLayout(tmp_path, images="sequence")


# ----------------------------------------------------------------------------------------
# SCARED


def test_scared_round_trip_and_af_sfmlearner_paths(tmp_path, seq):
    endo = HandRendered(
        **{
            **seq.__dict__,
            "depth": seq.depth * 1000,
            "depth_right": seq.depth_right * 1000,
            "poses": _mm(seq.poses),
            "baseline": 4.2,
            "unit": "mm",
            "scene": "endoscopy",
        }
    )
    write_scared(tmp_path, 1, 1, endo)
    layout = ScaredLayout(tmp_path)
    name = "dataset1/keyframe1"
    assert layout.sequences() == [name] and layout.num_frames(name) == len(seq.rgb)
    assert (tmp_path / name / "image_02" / "data" / "0000000001.png").is_file()
    for k in range(len(seq.rgb)):
        np.testing.assert_array_equal(layout.image(name, k), endo.rgb[k])
        np.testing.assert_array_equal(layout.image(name, k, "r"), endo.rgb_right[k])
        np.testing.assert_allclose(layout.depth(name, k), endo.depth[k], rtol=1e-6)
        np.testing.assert_allclose(layout.pose(name, k), endo.poses[k], rtol=1e-9, atol=1e-6)
    np.testing.assert_allclose(layout.intrinsics(name), endo.K)
    rig = layout.stereo(name)
    assert rig.baseline == pytest.approx(4.2)
    np.testing.assert_allclose(rig.T_right_left[:3, 3], [-4.2, 0, 0])

    # AF-SfMLearner: image path, scene_points{n-1} read as cv2 would (BGR -> [:, :, 0] is Z),
    # and export_gt_pose's relative motion pose[n] @ inv(pose[n-1]).
    splits = {"test": [SplitEntry(name, 1, "l"), SplitEntry(name, 2, "l")]}
    write_split_files(tmp_path / "splits", splits, frame_offset=1, separator="\t")
    assert layout.split("test") == splits["test"]
    for line in (tmp_path / "splits" / "test_files.txt").read_text().splitlines():
        folder, frame_id, _ = line.split()
        frame_id = int(frame_id)
        image_path = os.path.join(
            tmp_path, folder, f"image_0{2}/data", "{:010d}{}".format(frame_id, ".png")
        )
        np.testing.assert_array_equal(
            np.asarray(Image.open(image_path).convert("RGB")), endo.rgb[frame_id - 1]
        )
        gt_path = os.path.join(
            tmp_path,
            folder,
            "image_02/data/groundtruth",
            f"scene_points{frame_id - 1:06d}.tiff",
        )
        bgr = tifffile.imread(gt_path)[:, :, ::-1]
        np.testing.assert_allclose(
            bgr[:, :, 0][0:1024, :][: endo.depth.shape[1]], endo.depth[frame_id - 1], rtol=1e-6
        )

        pose_dir = os.path.join(tmp_path, folder, "image_02/data/frame_data")
        data_0 = json.loads(Path(pose_dir, f"frame_data{frame_id - 1:06d}.json").read_text())
        data_1 = json.loads(Path(pose_dir, f"frame_data{frame_id:06d}.json").read_text())
        T = np.array(data_1["camera-pose"]) @ np.linalg.pinv(np.array(data_0["camera-pose"]))
        expected = np.linalg.inv(endo.poses[frame_id]) @ endo.poses[frame_id - 1]  # T_{c(t+1) c(t)}
        np.testing.assert_allclose(T, expected, atol=1e-6)


def _mm(poses: np.ndarray) -> np.ndarray:
    out = poses.copy()
    out[:, :3, 3] *= 1000.0
    return out


# ----------------------------------------------------------------------------------------
# splits and synthesize


def test_holdout_splits_hold_out_whole_sequences():
    names = [f"s{i}" for i in range(4)]
    splits = holdout_splits(names, [5, 5, 5, 5])
    assert {e.sequence for e in splits["test"]} == {"s3"}
    assert {e.sequence for e in splits["val"]} == {"s2"}
    assert {e.sequence for e in splits["train"]} == {"s0", "s1"}
    assert [e.frame for e in splits["test"]] == [1, 2, 3]
    assert holdout_note(4, 5) is None
    # too short to split: the splits share frames, and the note says so
    two = holdout_splits(["a", "b"], [3, 3])
    assert {e.sequence for e in two["train"]} == {"a"} and {e.sequence for e in two["test"]} == {
        "b"
    }
    assert two["val"] == two["test"]
    assert "val and test are the same frames" in holdout_note(2, 3)
    one = holdout_splits(["a"], [2])
    assert one["train"] == one["test"] == [SplitEntry("a", 0), SplitEntry("a", 1)]
    assert "train, val and test are the same frames" in holdout_note(1, 2)


def _frames(entries):
    return [e.frame for e in entries]


def test_fewer_than_three_sequences_split_by_frame_range():
    # two sequences: the first trains, the second's halves are val and test
    two = holdout_splits(["a", "b"], [7, 10])
    assert {e.sequence for e in two["train"]} == {"a"} and _frames(two["train"]) == [1, 2, 3, 4, 5]
    assert {e.sequence for e in two["val"] + two["test"]} == {"b"}
    assert _frames(two["val"]) == [1, 2, 3] and _frames(two["test"]) == [6, 7, 8]
    assert holdout_note(2, 10) == (
        "With 2 sequences, val and test are frame ranges of the second sequence "
        "(val frames 0-4, test frames 5-9), not held-out sequences."
    )
    # one sequence of 20 frames: train 0-11, val 12-15, test 16-19; every entry's
    # neighbours t-1 and t+1 lie in its own range, so no split sees another's images
    one = holdout_splits(["a"], [20])
    ranges = {"train": range(0, 12), "val": range(12, 16), "test": range(16, 20)}
    for name, frames in ranges.items():
        assert _frames(one[name]) == list(frames)[1:-1], name
    assert "val frames 12-15, test frames 16-19" in holdout_note(1, 20)


class _SplitLayout:
    """A layout with only split files: ``{name: entries}``; a missing one raises."""

    def __init__(self, splits):
        self.splits = splits

    def split(self, name):
        if name not in self.splits:
            raise DataFormatError(f"Split file '{name}_files.txt' is missing.")
        return self.splits[name]


def test_held_out_note_refuses_shared_frames_and_states_frame_ranges():
    whole = holdout_splits(["a", "b", "c"], [5, 5, 5])
    assert held_out_note(_SplitLayout(whole), "test") is None
    ranged = holdout_splits(["a"], [20])
    note = held_out_note(_SplitLayout(ranged), "test")
    assert note == (
        "The test split is split by frame range, not by sequence: it shares sequences with "
        "train (a) and val (a), but no frames."
    )
    shared = holdout_splits(["a", "b"], [3, 3])  # val == test
    with pytest.raises(ValueError, match=r"test split shares 1 of its 1 frames with the val split"):
        held_out_note(_SplitLayout(shared), "test")
    # a missing split file is not a leak; the other side of a stereo pair is the same frame
    only_test = {"test": [SplitEntry("a", 1, "l")], "train": [SplitEntry("a", 1, "r")]}
    with pytest.raises(ValueError, match="train split"):
        held_out_note(_SplitLayout(only_test), "test")
    assert held_out_note(_SplitLayout({"test": only_test["test"]}), "test") is None


def test_split_files_round_trip_through_the_kitti_reader(tmp_path, seq):
    write_kitti_raw(tmp_path, "2011_09_26", 1, seq)
    name = "2011_09_26/2011_09_26_drive_0001_sync"
    splits = holdout_splits([name], [len(seq.rgb)], sides=("l", "r"))
    write_split_files(tmp_path / "splits", splits)
    layout = KittiRawLayout(tmp_path)
    for split, entries in splits.items():
        assert layout.split(split) == entries
    assert (tmp_path / "splits" / "train_files.txt").read_text().splitlines()[0] == f"{name} 1 l"


def _fake_renderer(monkeypatch, calls):
    def render_sequence(scene, num_frames, height, width, seed, device="cpu", progress=False):
        calls.append(seed)
        rng = np.random.default_rng(seed)
        out = make_sequence(h=height, w=width, frames=num_frames, f=40.0)
        out.rgb = rng.integers(0, 256, out.rgb.shape, dtype=np.uint8)
        if scene == "endoscopy":
            out.scene, out.unit, out.baseline = "endoscopy", "mm", None
            out.rgb_right = out.depth_right = None
        return out

    module = types.ModuleType("depthstream.data.synth.renderer")
    module.render_sequence = render_sequence
    monkeypatch.setitem(sys.modules, "depthstream.data.synth.renderer", module)


def test_synthesize_driving_writes_readable_kitti_and_stereo_trees(tmp_path, monkeypatch):
    calls: list[int] = []
    _fake_renderer(monkeypatch, calls)
    out = synthesize(
        "driving", tmp_path / "d", 3, 4, 24, 64, seed=5, layout="kitti_stereo2015", progress=False
    )
    assert calls == sequence_seeds(5, 3) and len(set(calls)) == 3
    layout = open_layout("kitti_raw", str(out), split_dir="", depth_source="velodyne")
    names = layout.sequences()
    assert names == [f"2011_09_26/2011_09_26_drive_000{i}_sync" for i in (1, 2, 3)]
    assert {e.sequence for e in layout.split("test")} == {names[2]}
    assert {e.sequence for e in layout.split("val")} == {names[1]}
    assert [e.frame for e in layout.split("train")] == [1, 2]
    assert (layout.depth(names[0], 0) > 0).sum() > 20  # velodyne scans were written
    stereo = open_layout("kitti_stereo2015", out / "kitti_stereo2015")
    assert stereo.sequences() == [
        "000000",
        "000001",
    ]  # frame pairs (0, 1), (2, 3) of the test drive
    np.testing.assert_array_equal(stereo.image("000001", 1), layout.image(names[2], 3))


def test_synthesize_cityscapes_trains_a_stereo_dataset(tmp_path, monkeypatch):
    from depthstream.config import load_config
    from depthstream.data.sequences import build_dataset

    _fake_renderer(monkeypatch, [])
    out = synthesize("driving", tmp_path / "c", 3, 4, 32, 64, seed=5, layout="cityscapes", progress=False)
    layout = CityscapesLayout(out)
    assert layout.sequences() == ["test/synthville/synthville_000003", "train/synthville/synthville_000001",
                                  "val/synthville/synthville_000002"]
    assert not (out / "2011_09_26").exists()  # Cityscapes instead of KITTI raw
    cfg = load_config(None, [f"data.root={out}", "data.format=cityscapes", "data.stereo=true",
                             "data.height=32", "data.width=64", "data.augment.enabled=false"])
    train = build_dataset(cfg.data, "train", train=True)
    assert len(train) == 2  # frames 1 and 2 of the training snippet (split file)
    sample = train[0]
    np.testing.assert_array_equal(
        (sample["image_right"].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8),
        layout.image("train/synthville/synthville_000001", 1, "r"),
    )
    assert float(sample["baseline"]) == pytest.approx(layout.stereo("train/synthville/synthville_000001").baseline)


def test_synthesize_endoscopy_writes_scared(tmp_path, monkeypatch):
    calls: list[int] = []
    _fake_renderer(monkeypatch, calls)
    out = synthesize("endoscopy", tmp_path / "e", 2, 3, 24, 64, seed=1, progress=False)
    layout = open_layout("scared", out, depth_source="proj_depth")
    assert layout.sequences() == ["dataset1/keyframe1", "dataset2/keyframe1"]
    assert layout.split("test") == [SplitEntry("dataset2/keyframe1", 1, "l")]
    assert "dataset2/keyframe1\t2\tl" in (out / "splits" / "test_files.txt").read_text()
    assert layout.stereo("dataset1/keyframe1") is None
    with pytest.raises(ValueError, match="scared"):
        synthesize(
            "endoscopy", tmp_path / "x", 1, 3, 24, 64, seed=1, layout="kitti_raw", progress=False
        )


@pytest.mark.skipif(
    importlib.util.find_spec("depthstream.data.synth.renderer") is None,
    reason="the renderer is not written yet",
)
def test_synthesize_with_the_real_renderer(tmp_path):
    out = synthesize("driving", tmp_path, 1, 1, 64, 192, seed=0, progress=False)
    layout = KittiRawLayout(out, depth_source="velodyne", velodyne_depth="camera_z")
    name = layout.sequences()[0]
    dense = KittiRawLayout(out).depth(name, 0)
    sparse = layout.depth(name, 0)
    hit = (sparse > 0) & (dense > 0)
    assert hit.sum() > 1000
    assert np.median(np.abs(sparse[hit] - dense[hit]) / dense[hit]) < 0.01
