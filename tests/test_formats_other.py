"""SCARED and video readers on hand-made files in the real formats, and open_layout."""

from __future__ import annotations

import json
import pickle

import imageio.v2 as imageio
import numpy as np
import pytest
import tifffile
from PIL import Image

from depthstream.data.formats import DataFormatError, open_layout
from depthstream.data.formats.base import SplitEntry
from depthstream.data.formats.scared import ScaredLayout, read_opencv_yaml
from depthstream.data.formats.video import VideoLayout, parse_intrinsics

# endoscope_calibration.yaml as SCARED ships it (OpenCV FileStorage), values of dataset 1.
SCARED_YAML = """%YAML:1.0
---
R: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 9.9999955e-01, -8.1690e-04, 4.6797e-04, 8.1710e-04,
       9.9999958e-01, -4.2919e-04, -4.6762e-04, 4.2957e-04, 9.9999980e-01 ]
T: !!opencv-matrix
   rows: 3
   cols: 1
   dt: d
   data: [ -4.3409, -0.0233, 0.0551 ]
M1: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 1035.30, 0., 596.955, 0., 1035.08, 520.410, 0., 0., 1. ]
D1: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ -0.0054, 0.0120, -0.0004, -0.0001, 0. ]
M2: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 1035.17, 0., 688.362, 0., 1034.98, 521.566, 0., 0., 1. ]
D2: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ -0.0047, 0.0051, -0.0007, 0.0005, 0. ]
"""
KEYFRAME = "dataset1/keyframe1"


def _save(path, array):
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(array).save(path)


def make_scared_tree(root, frames=3, h=4, w=6, yaml_file=True, right=True):
    """AF-SfMLearner's tree: images from 1, scene_points / frame_data from 0.

    https://github.com/ShuweiShao/AF-SfMLearner ``datasets/scared_dataset.py``:
    ``SCAREDRAWDataset.get_image_path`` (``image_0{2,3}/data/{frame_index:010d}``) and
    ``get_depth`` (``image_0{2,3}/data/groundtruth/scene_points{frame_index - 1:06d}.tiff``).
    """
    rng = np.random.default_rng(2)
    kf = root / KEYFRAME
    data = kf / "image_02" / "data"
    images = rng.integers(0, 256, (frames, 2, h, w, 3), dtype=np.uint8)
    depth = rng.uniform(20, 120, (frames, h, w)).astype(np.float32)
    depth[:, 0, 0] = 0
    poses = []
    for k in range(frames):
        _save(data / f"{k + 1:010d}.png", images[k, 0])
        if right:
            _save(kf / "image_03" / "data" / f"{k + 1:010d}.png", images[k, 1])
        points = np.zeros((2 * h, w, 3), dtype=np.float32)
        points[:h, :, 0] = 1.5
        points[:h, :, 1] = -2.5
        points[:h, :, 2] = depth[k]
        points[h:, :, 2] = 999.0  # right view's rows: never read as depth
        (data / "groundtruth").mkdir(parents=True, exist_ok=True)
        tifffile.imwrite(
            data / "groundtruth" / f"scene_points{k:06d}.tiff", points, photometric="rgb"
        )
        angle = 0.1 * k
        T_cam_world = np.eye(4)
        T_cam_world[:3, :3] = [
            [np.cos(angle), -np.sin(angle), 0],
            [np.sin(angle), np.cos(angle), 0],
            [0, 0, 1],
        ]
        T_cam_world[:3, 3] = [k, 2.0 * k, 5.0]
        poses.append(np.linalg.inv(T_cam_world))
        frame_data = {
            "camera-pose": T_cam_world.tolist(),
            "camera-calibration": {
                "KL": [[900.0, 0, 3.0], [0, 901.0, 2.0], [0, 0, 1]],
                "KR": [[800.0, 0, 3], [0, 800, 2], [0, 0, 1]],
            },
        }
        (data / "frame_data").mkdir(exist_ok=True)
        (data / "frame_data" / f"frame_data{k:06d}.json").write_text(json.dumps(frame_data))
    if yaml_file:
        (kf / "endoscope_calibration.yaml").write_text(SCARED_YAML)
    return images, depth, np.stack(poses)


def test_opencv_yaml_parser_reads_scared_calibration(tmp_path):
    (tmp_path / "c.yaml").write_text(SCARED_YAML)
    calib = read_opencv_yaml(tmp_path / "c.yaml")
    np.testing.assert_array_equal(
        calib["M1"], [[1035.30, 0, 596.955], [0, 1035.08, 520.410], [0, 0, 1]]
    )
    assert calib["T"].shape == (3, 1) and calib["D1"].shape == (1, 5)
    assert calib["R"][1, 1] == 9.9999958e-01


def test_scared_layout_reads_images_depth_poses_and_calibration(tmp_path):
    images, depth, poses = make_scared_tree(tmp_path)
    layout = ScaredLayout(tmp_path)
    assert layout.sequences() == [KEYFRAME] and layout.num_frames(KEYFRAME) == 3
    for k in range(3):
        np.testing.assert_array_equal(layout.image(KEYFRAME, k), images[k, 0])
        np.testing.assert_array_equal(layout.image(KEYFRAME, k, "r"), images[k, 1])
        np.testing.assert_array_equal(layout.depth(KEYFRAME, k), depth[k])  # Z of the top rows
        np.testing.assert_allclose(layout.pose(KEYFRAME, k), poses[k], atol=1e-12)
    assert layout.frame_number(KEYFRAME, 0) == 1 and layout.scared_index(KEYFRAME, 0) == 0
    np.testing.assert_array_equal(
        layout.intrinsics(KEYFRAME), [[1035.30, 0, 596.955], [0, 1035.08, 520.410], [0, 0, 1]]
    )
    assert layout.intrinsics(KEYFRAME, "r")[0, 2] == 688.362
    rig = layout.stereo(KEYFRAME)
    np.testing.assert_allclose(rig.T_right_left[:3, 3], [-4.3409, -0.0233, 0.0551])
    assert rig.baseline == pytest.approx(np.sqrt(4.3409**2 + 0.0233**2 + 0.0551**2))
    assert layout.depth(KEYFRAME, 0, "r") is None


def test_scared_intrinsics_fall_back_to_frame_data_then_af_sfmlearner_k(tmp_path):
    make_scared_tree(tmp_path, yaml_file=False, w=10, h=8)
    layout = ScaredLayout(tmp_path)
    np.testing.assert_array_equal(
        layout.intrinsics(KEYFRAME), [[900.0, 0, 3.0], [0, 901.0, 2.0], [0, 0, 1]]
    )
    assert layout.intrinsics(KEYFRAME, "r")[0, 0] == 800.0
    assert layout.stereo(KEYFRAME) is None  # no yaml -> no rig
    for path in (tmp_path / KEYFRAME / "image_02" / "data" / "frame_data").iterdir():
        path.unlink()
    (tmp_path / KEYFRAME / "image_02" / "data" / "frame_data").rmdir()
    np.testing.assert_allclose(
        layout.intrinsics(KEYFRAME), [[0.82 * 10, 0, 5.0], [0, 1.02 * 8, 4.0], [0, 0, 1]]
    )
    assert layout.pose(KEYFRAME, 0) is None


def test_scared_split_maps_file_numbers_to_frames(tmp_path):
    make_scared_tree(tmp_path)
    (tmp_path / "splits").mkdir()
    (tmp_path / "splits" / "test_files.txt").write_text(f"{KEYFRAME}\t2\tl\n{KEYFRAME}      3\tl\n")
    assert ScaredLayout(tmp_path).split("test") == [
        SplitEntry(KEYFRAME, 1, "l"),
        SplitEntry(KEYFRAME, 2, "l"),
    ]
    (tmp_path / "splits" / "val_files.txt").write_text(f"{KEYFRAME}\t9\tl\n")
    with pytest.raises(DataFormatError, match=r"val_files\.txt' line 1 names image 0000000009"):
        ScaredLayout(tmp_path).split("val")


def test_scared_reads_the_raw_scared_tree_too(tmp_path):
    """Without AF-SfMLearner's folders, ``<keyframe>/data/scene_points`` and ``data/frame_data``."""
    _, depth, poses = make_scared_tree(tmp_path)
    kf = tmp_path / KEYFRAME
    (kf / "data").mkdir()
    (kf / "image_02" / "data" / "groundtruth").rename(kf / "data" / "scene_points")
    (kf / "image_02" / "data" / "frame_data").rename(kf / "data" / "frame_data")
    layout = ScaredLayout(tmp_path)
    np.testing.assert_array_equal(layout.depth(KEYFRAME, 2), depth[2])
    np.testing.assert_allclose(layout.pose(KEYFRAME, 2), poses[2], atol=1e-12)


def test_scared_without_ground_truth_has_no_depth(tmp_path):
    make_scared_tree(tmp_path)
    gt = tmp_path / KEYFRAME / "image_02" / "data" / "groundtruth"
    for path in gt.iterdir():
        path.unlink()
    gt.rmdir()
    assert ScaredLayout(tmp_path).depth(KEYFRAME, 0) is None


@pytest.mark.parametrize(
    "corrupt, call, names",
    [
        (
            lambda kf: (kf / "image_02/data/groundtruth/scene_points000001.tiff").write_bytes(
                b"II*\x00junk"
            ),
            lambda layout: layout.depth(KEYFRAME, 1),
            "scene_points000001.tiff",
        ),
        (
            lambda kf: (kf / "image_02/data/groundtruth/scene_points000001.tiff").unlink(),
            lambda layout: layout.depth(KEYFRAME, 1),
            "scene_points000001.tiff",
        ),
        (
            lambda kf: tifffile.imwrite(
                kf / "image_02/data/groundtruth/scene_points000001.tiff",
                np.zeros((2, 6), np.float32),
            ),
            lambda layout: layout.depth(KEYFRAME, 1),
            "has shape",
        ),
        (
            lambda kf: (kf / "image_02/data/frame_data/frame_data000002.json").write_text("{"),
            lambda layout: layout.pose(KEYFRAME, 2),
            "frame_data000002.json",
        ),
        (
            lambda kf: (kf / "image_02/data/frame_data/frame_data000002.json").write_text(
                '{"camera-pose": [1, 2]}'
            ),
            lambda layout: layout.pose(KEYFRAME, 2),
            "frame_data000002.json",
        ),
        (
            lambda kf: (kf / "endoscope_calibration.yaml").write_text("%YAML:1.0\nM1: [unclosed"),
            lambda layout: layout.intrinsics(KEYFRAME),
            "endoscope_calibration.yaml",
        ),
        (
            lambda kf: (kf / "endoscope_calibration.yaml").write_text("%YAML:1.0\n---\nR: 1\n"),
            lambda layout: layout.intrinsics(KEYFRAME),
            "no M1 matrix",
        ),
        (
            lambda kf: (kf / "image_02/data/0000000002.png").write_bytes(b"not a png"),
            lambda layout: layout.image(KEYFRAME, 1),
            "0000000002.png",
        ),
    ],
)
def test_scared_bad_files_name_the_file(tmp_path, corrupt, call, names):
    make_scared_tree(tmp_path)
    corrupt(tmp_path / KEYFRAME)
    with pytest.raises(DataFormatError, match=names.replace(".", r"\.")):
        call(ScaredLayout(tmp_path))


# ----------------------------------------------------------------------------------------
# video


def test_image_folder_is_one_sequence_in_natural_order(tmp_path):
    rng = np.random.default_rng(3)
    frames = rng.integers(0, 256, (11, 8, 12, 3), dtype=np.uint8)
    for k in range(11):
        _save(tmp_path / "clip" / f"frame{k}.png", frames[k])
    (tmp_path / "clip" / "notes.txt").write_text("not an image")
    layout = VideoLayout(tmp_path / "clip", (100.0, 101.0, 6.0, 4.0))
    assert layout.sequences() == ["clip"] and layout.num_frames("clip") == 11
    for k in (0, 2, 10):  # frame2 before frame10
        np.testing.assert_array_equal(layout.image("clip", k), frames[k])
    np.testing.assert_array_equal(layout.intrinsics("clip"), [[100, 0, 6], [0, 101, 4], [0, 0, 1]])
    assert (
        layout.depth("clip", 0) is None
        and layout.pose("clip", 0) is None
        and layout.stereo("clip") is None
    )
    assert layout.split("test") == [SplitEntry("clip", k, "l") for k in range(11)]


def test_video_file_frames_decode_in_order(tmp_path):
    h, w, n = 32, 96, 6
    frames = np.zeros((n, h, w, 3), dtype=np.uint8)
    for k in range(n):  # a bright bar moving right, distinct per frame
        frames[k, :, 10 + 12 * k : 22 + 12 * k] = 255
        frames[k, ..., 1] = 40 * k
    path = tmp_path / "clip.mp4"
    imageio.mimwrite(path, frames, fps=10, codec="libx264", quality=10, macro_block_size=16)
    layout = VideoLayout(path, np.array([[50.0, 0, 48], [0, 50, 16], [0, 0, 1]]))
    assert layout.num_frames("clip") == n
    decoded = [layout.image("clip", k).astype(np.float64) for k in (3, 0, 5)]  # random access
    for got, k in zip(decoded, (3, 0, 5), strict=True):
        errors = [np.abs(got - frames[j]).mean() for j in range(n)]
        assert int(np.argmin(errors)) == k and errors[k] < 8
    clone = pickle.loads(pickle.dumps(layout))  # DataLoader workers
    np.testing.assert_array_equal(clone.image("clip", 1), layout.image("clip", 1))


def test_intrinsics_from_text_file_and_bad_input(tmp_path):
    np.savetxt(tmp_path / "K.txt", [[50, 0, 10], [0, 51, 8], [0, 0, 1]])
    np.testing.assert_array_equal(parse_intrinsics(str(tmp_path / "K.txt"))[1], [0, 51, 8])
    (tmp_path / "bad.txt").write_text("1 2 3\n4 5 6\n")
    with pytest.raises(DataFormatError, match=r"bad\.txt' holds a 2x3 matrix"):
        parse_intrinsics(tmp_path / "bad.txt")
    with pytest.raises(DataFormatError, match=r"missing\.txt' is missing"):
        parse_intrinsics(tmp_path / "missing.txt")
    with pytest.raises(ValueError, match="positive"):
        parse_intrinsics((0.0, 50.0, 1.0, 1.0))
    with pytest.raises(ValueError, match="fx, fy, cx, cy"):
        parse_intrinsics((1.0, 2.0))
    (tmp_path / "broken.mp4").write_bytes(b"\x00" * 64)
    with pytest.raises(DataFormatError, match=r"broken\.mp4"):
        VideoLayout(tmp_path / "broken.mp4", (1, 1, 0, 0)).num_frames("broken")
    with pytest.raises(DataFormatError, match=r"nothing\.mp4' is missing"):
        VideoLayout(tmp_path / "nothing.mp4", (1, 1, 0, 0))


# ----------------------------------------------------------------------------------------
# open_layout


def test_open_layout_dispatches_and_validates(tmp_path):
    make_scared_tree(tmp_path / "s")
    scared = open_layout("scared", tmp_path / "s", split_dir=None, depth_source="proj_depth")
    assert isinstance(scared, ScaredLayout) and scared.split_dir == tmp_path / "s" / "splits"
    assert open_layout("scared", tmp_path / "s", split_dir=str(tmp_path)).split_dir == tmp_path
    _save(tmp_path / "v" / "0.png", np.zeros((2, 2, 3), np.uint8))
    video = open_layout(
        "video", tmp_path / "v", intrinsics=(1, 1, 0, 0), depth_source="velodyne", split_dir=""
    )
    assert video.num_frames("v") == 1
    with pytest.raises(ValueError, match="Unknown dataset format 'nyu'"):
        open_layout("nyu", tmp_path)
    with pytest.raises(TypeError):
        open_layout("scared", tmp_path / "s", colour=True)
