"""monodepth2's KITTI evaluation replayed on a rendered drive: the same ground truth, the same metrics.

The reference is nianticlabs/monodepth2 (https://github.com/nianticlabs/monodepth2). Each ``md2_*`` function below restates one of its
functions from the published source, named in its comment; none of them uses depthstream:

* ``kitti_utils.py``: ``read_calib_file``, ``load_velodyne_points``, ``sub2ind``,
  ``generate_depth_map``;
* ``export_gt_depth.py``: ``export_gt_depths_kitti`` (``eigen``: ``generate_depth_map(calib_dir,
  velo_filename, 2, True)``; ``eigen_benchmark``: the ``proj_depth`` PNG / 256);
* ``evaluate_depth.py``: ``evaluate`` (``cv2.resize`` of the predicted disparity to the GT size,
  ``1 / disp``, the ``eigen`` mask and Garg crop or the ``eigen_benchmark`` mask ``gt > 0``,
  median scaling with the ratios' median and std, the ``MIN_DEPTH`` / ``MAX_DEPTH`` clamp) and
  ``compute_errors``.

The drive is the renderer's (``render_sequence`` + ``simulate_velodyne`` + ``write_kitti_raw``),
with a scanner twice as dense as the default so that monodepth2's duplicate rule is exercised.
"""

from __future__ import annotations

import json
import os
from collections import Counter

import cv2
import numpy as np
import pytest
import torch
from PIL import Image

from depthstream.config import EvalConfig, load_config, to_dict
from depthstream.data.formats.kitti_raw import KittiRawLayout
from depthstream.data.synth.renderer import render_sequence
from depthstream.data.synth.velodyne import simulate_velodyne
from depthstream.data.synth.writers import holdout_splits, write_kitti_raw, write_split_files
from depthstream.evaluation.runner import PROTOCOLS, evaluate_offline

MIN_DEPTH, MAX_DEPTH = 1e-3, 80.0  # evaluate_depth.py: evaluate


# ---------------------------------------------------------------------------------------
# monodepth2, restated


def md2_read_calib_file(path):
    # kitti_utils.py: read_calib_file — "key: value" per line; a value made only of the
    # characters "0123456789.e+- " becomes a float array split on single spaces
    data = {}
    for line in open(path).read().splitlines():
        key, value = line.split(":", 1)
        data[key] = value = value.strip()
        if set(value) <= set("0123456789.e+- "):
            try:
                data[key] = np.array([float(v) for v in value.split(" ")])
            except ValueError:
                pass
    return data


def md2_load_velodyne_points(path):
    # kitti_utils.py: load_velodyne_points — float32 (N, 4), last column set to 1
    points = np.fromfile(path, dtype=np.float32).reshape(-1, 4)
    points[:, 3] = 1.0
    return points


def md2_sub2ind(shape, rows, cols):
    # kitti_utils.py: sub2ind — its linear index row * (n - 1) + col - 1 (n = columns)
    return rows * (shape[1] - 1) + cols - 1


def md2_generate_depth_map(calib_dir, velo_filename, cam=2, vel_depth=False):
    # kitti_utils.py: generate_depth_map
    cam2cam = md2_read_calib_file(os.path.join(calib_dir, "calib_cam_to_cam.txt"))
    velo2cam = md2_read_calib_file(os.path.join(calib_dir, "calib_velo_to_cam.txt"))
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = velo2cam["R"].reshape(3, 3), velo2cam["T"]
    height, width = cam2cam["S_rect_02"][::-1].astype(np.int32)  # image shape from S_rect_02
    R_rect = np.eye(4)
    R_rect[:3, :3] = cam2cam["R_rect_00"].reshape(3, 3)
    P = cam2cam[f"P_rect_0{cam}"].reshape(3, 4) @ R_rect @ T
    velo = md2_load_velodyne_points(velo_filename)
    velo = velo[velo[:, 0] >= 0]  # "remove all behind image plane (approximation)"
    pts = (P @ velo.T).T
    pts[:, :2] /= pts[:, 2:3]
    if vel_depth:
        pts[:, 2] = velo[:, 0]
    pts[:, :2] = np.round(pts[:, :2]) - 1  # "minus 1 to get the exact same value as KITTI matlab code"
    ok = (pts[:, 0] >= 0) & (pts[:, 1] >= 0) & (pts[:, 0] < width) & (pts[:, 1] < height)
    pts = pts[ok]
    depth = np.zeros((height, width))
    depth[pts[:, 1].astype(np.int32), pts[:, 0].astype(np.int32)] = pts[:, 2]
    inds = md2_sub2ind(depth.shape, pts[:, 1], pts[:, 0])
    for index in [i for i, count in Counter(inds).items() if count > 1]:
        same = np.where(inds == index)[0]  # the first point's pixel gets the group's minimum
        depth[int(pts[same[0], 1]), int(pts[same[0], 0])] = pts[same, 2].min()
    depth[depth < 0] = 0
    return depth


def md2_compute_errors(gt, pred):
    # evaluate_depth.py: compute_errors
    thresh = np.maximum(gt / pred, pred / gt)
    return (
        np.mean(np.abs(gt - pred) / gt),
        np.mean((gt - pred) ** 2 / gt),
        np.sqrt(np.mean((gt - pred) ** 2)),
        np.sqrt(np.mean((np.log(gt) - np.log(pred)) ** 2)),
        (thresh < 1.25).mean(),
        (thresh < 1.25**2).mean(),
        (thresh < 1.25**3).mean(),
    )


def md2_evaluate(gt_depths, pred_disps, eval_split, median_scaling):
    # evaluate_depth.py: evaluate, from "for i in range(pred_disps.shape[0])" to mean_errors
    errors, ratios = [], []
    for gt, disp in zip(gt_depths, pred_disps):
        h, w = gt.shape
        pred = 1 / cv2.resize(disp, (w, h))
        if eval_split == "eigen":
            mask = (gt > MIN_DEPTH) & (gt < MAX_DEPTH)
            crop = np.array([0.40810811 * h, 0.99189189 * h, 0.03594771 * w, 0.96405229 * w]).astype(np.int32)
            crop_mask = np.zeros(mask.shape)
            crop_mask[crop[0] : crop[1], crop[2] : crop[3]] = 1
            mask = mask & (crop_mask > 0)
        else:
            mask = gt > 0
        pred, gt = pred[mask], gt[mask]
        if median_scaling:
            ratio = np.median(gt) / np.median(pred)
            ratios.append(ratio)
            pred = pred * ratio
        pred = np.clip(pred, MIN_DEPTH, MAX_DEPTH)  # pred[pred < MIN] = MIN; pred[pred > MAX] = MAX
        errors.append(md2_compute_errors(gt, pred))
    return np.array(errors).mean(0), np.array(ratios)


def md2_export_gt(data_path, lines, split):
    # export_gt_depth.py: export_gt_depths_kitti
    out = []
    for line in lines:
        folder, frame_id, _ = line.split()
        if split == "eigen":
            calib_dir = os.path.join(data_path, folder.split("/")[0])
            velo = os.path.join(data_path, folder, "velodyne_points/data", f"{int(frame_id):010d}.bin")
            gt = md2_generate_depth_map(calib_dir, velo, 2, True)
        else:
            path = os.path.join(data_path, folder, "proj_depth/groundtruth/image_02", f"{int(frame_id):010d}.png")
            gt = np.array(Image.open(path)).astype(np.float32) / 256
        out.append(gt.astype(np.float32))
    return out


# ---------------------------------------------------------------------------------------
# a rendered drive


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    """One rendered drive of 4 frames at 64x192; LiDAR (0.15 deg steps, +-50 deg) on test frames 1, 2."""
    root = tmp_path_factory.mktemp("kitti_md2")
    seq = render_sequence("driving", 4, 64, 192, 5, progress=False)
    scans = [
        simulate_velodyne(seq, k, azimuth_step_deg=0.15, azimuth_range_deg=(-50, 50))
        if k in (1, 2) else np.zeros((0, 4), np.float32)
        for k in range(4)
    ]
    folder = write_kitti_raw(root, "2011_09_26", 1, seq, scans)
    name = f"2011_09_26/{folder.name}"
    # a test split of frames 1, 2 only (the protocol tests score no training frame)
    test = [e for e in holdout_splits([name], [4])["test"] if e.frame in (1, 2)]
    write_split_files(root / "splits", {"train": [], "val": [], "test": test})
    return root, seq


def test_lidar_ground_truth_equals_monodepth2_export(drive):
    root, _ = drive
    lines = (root / "splits" / "test_files.txt").read_text().splitlines()
    layout = KittiRawLayout(root, depth_source="velodyne")
    reference = md2_export_gt(str(root), lines, "eigen")
    collisions = 0
    for line, md2 in zip(lines, reference):
        folder, frame, _ = line.split()
        ours = layout.depth(folder, int(frame))
        assert ours.dtype == np.float32 and (md2 > 0).sum() > 1000
        np.testing.assert_array_equal(ours > 0, md2 > 0)  # the same valid pixels
        np.testing.assert_allclose(ours, md2, rtol=0, atol=1e-5)  # depths to 1e-5 m
        nearest = KittiRawLayout(root, depth_source="velodyne", velodyne_duplicates="nearest").depth(folder, int(frame))
        collisions += int((nearest != ours).sum())
    assert collisions > 0, "the scan must exercise monodepth2's sub2ind duplicate rule"
    # the benchmark split's ground truth is the proj_depth PNG itself
    benchmark = KittiRawLayout(root)
    for line, md2 in zip(lines, md2_export_gt(str(root), lines, "eigen_benchmark")):
        folder, frame, _ = line.split()
        np.testing.assert_array_equal(benchmark.depth(folder, int(frame)), md2)


def _predictions(root, lines, size=(32, 96), seed=0):
    """Network-resolution disparities: the rendered depth, shrunk, noisy and at 1/3 scale, with
    far (sky) and near pixels so that both clamps act."""
    rng = np.random.default_rng(seed)
    disps = []
    for line in lines:
        folder, frame, _ = line.split()
        dense = KittiRawLayout(root).depth(folder, int(frame))
        depth = cv2.resize(np.where(dense > 0, dense, 200.0), size[::-1], interpolation=cv2.INTER_AREA)
        depth = depth * rng.uniform(0.7, 1.4, depth.shape) / 3.0
        depth[0, :5] = 1e-4
        disps.append((1.0 / depth).astype(np.float32))
    return disps


@pytest.mark.parametrize("split", ["eigen", "eigen_benchmark"])
@pytest.mark.parametrize("median_scaling", [True, False])
def test_protocols_equal_monodepth2_evaluate(drive, split, median_scaling):
    root, _ = drive
    lines = (root / "splits" / "test_files.txt").read_text().splitlines()
    disps = _predictions(root, lines)
    expected, ratios = md2_evaluate(md2_export_gt(str(root), lines, split), disps, split, median_scaling)

    protocol = PROTOCOLS[split]
    layout = KittiRawLayout(root, depth_source=protocol["depth_source"])
    cfg = EvalConfig(crop=protocol["crop"], gt_mask=protocol["gt_mask"], median_scaling=median_scaling)
    depths = iter(1.0 / d for d in disps)  # the runner gets depth at the network's resolution
    report = evaluate_offline(lambda image: next(depths), layout, layout.split("test"), cfg)
    mean = report.accumulator.mean()
    keys = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")
    assert mean["count"] == len(lines) == 2 and report.skipped == 0
    assert mean["abs_rel"] == pytest.approx(expected[0], abs=1e-6)
    np.testing.assert_allclose([mean[k] for k in keys], expected, rtol=1e-5, atol=1e-6)
    if median_scaling:
        np.testing.assert_allclose(report.accumulator.scale_ratios(), ratios, rtol=1e-6)
        stats = report.accumulator.scale_ratio_stats()
        assert stats["std"] == pytest.approx(np.std(ratios / np.median(ratios)), abs=1e-6)  # md2: float32 ratios
    # the older variant (resizing depth) is a different number, 10x beyond the tolerance above
    depths = iter(1.0 / d for d in disps)
    cfg_depth = EvalConfig(crop=cfg.crop, gt_mask=cfg.gt_mask, median_scaling=median_scaling, resize="depth")
    other = evaluate_offline(lambda image: next(depths), layout, layout.split("test"), cfg_depth)
    assert abs(other.accumulator.mean()["abs_rel"] - expected[0]) > 1e-5


def test_renderer_lidar_lands_on_the_pixels_the_camera_saw(drive):
    """The writer's P_rect is 1-based (devkit), so the -1 convention puts each LiDAR point on
    the pixel whose ray hit it: camera-z LiDAR depth equals the rendered depth there."""
    root, seq = drive
    name = KittiRawLayout(root).sequences()[0]
    np.testing.assert_allclose(KittiRawLayout(root).intrinsics(name), seq.K, rtol=1e-12)
    for convention, bound in (("devkit", 0.01), ("zero_based", None)):
        lidar = KittiRawLayout(
            root, depth_source="velodyne", velodyne_depth="camera_z", velodyne_duplicates="nearest",
            pixel_convention=convention,
        ).depth(name, 1)
        both = (lidar > 0) & (seq.depth[1] > 0)
        rel = np.median(np.abs(lidar[both] - seq.depth[1][both]) / seq.depth[1][both])
        if bound is not None:
            assert rel < bound
            aligned = rel
    assert rel > 2 * aligned  # a one-pixel shift is clearly worse
    # the forward distance of this mount is the camera's z + 0.27 m (velodyne.KITTI_T_CAM_VELO)
    forward = KittiRawLayout(root, depth_source="velodyne", velodyne_duplicates="nearest").depth(name, 1)
    camera_z = KittiRawLayout(
        root, depth_source="velodyne", velodyne_depth="camera_z", velodyne_duplicates="nearest"
    ).depth(name, 1)
    np.testing.assert_allclose(forward[forward > 0] - camera_z[forward > 0], 0.27, atol=1e-4)


def _monocular_checkpoint(path):
    """An untrained ResNet-18 depth net saved as a ``monocular`` run's checkpoint (64x128 input)."""
    from depthstream.models.depth_net import build_depth_net

    cfg = load_config(None, ["objective.name=monocular", "data.height=64", "data.width=128"])
    net = build_depth_net(cfg.model)
    torch.save({"model": net.state_dict(), "model_config": to_dict(cfg.model), "config": to_dict(cfg),
                "input_size": [64, 128]}, path)
    return path


def test_cli_eigen_without_lidar_scans_is_one_sentence(drive, tmp_path, capsys):
    import shutil

    from depthstream.cli import main

    root = tmp_path / "tree"
    shutil.copytree(drive[0], root)
    for scans in root.glob("*/*_sync/velodyne_points"):
        shutil.rmtree(scans)
    ckpt = _monocular_checkpoint(tmp_path / "mono.pt")
    assert main(["evaluate", str(ckpt), "--data", str(root), "--out", str(tmp_path / "e"), "--device", "cpu"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "0000000001.bin' is missing" in err and "--protocol eigen_benchmark" in err
    # the benchmark protocol scores the proj_depth maps of the same tree
    assert main(["evaluate", str(ckpt), "--data", str(root), "--out", str(tmp_path / "b"), "--device", "cpu",
                 "--protocol", "eigen_benchmark"]) == 0
    written = json.loads((tmp_path / "b" / "metrics.json").read_text())
    assert written["protocol"]["gt_mask"] == "positive" and written["protocol"]["crop"] == "none"


def test_cli_evaluate_default_is_monodepth2_eigen_with_median_scaling(drive, tmp_path):
    """A monocular checkpoint: ``depthstream evaluate`` by default scores monodepth2's eigen
    protocol with median scaling, and its numbers equal the replay on the network's disparities."""
    from depthstream.cli import main
    from depthstream.inference.predictor import DepthPredictor, resize_to_network, to_tensor_image

    root, _ = drive
    ckpt = _monocular_checkpoint(tmp_path / "mono.pt")
    assert main(["evaluate", str(ckpt), "--data", str(root), "--out", str(tmp_path / "e"), "--device", "cpu"]) == 0
    written = json.loads((tmp_path / "e" / "metrics.json").read_text())
    assert written["protocol"]["name"] == "eigen" and written["protocol"]["median_scaling"] is True

    predictor = DepthPredictor.from_checkpoint(ckpt, device="cpu")
    layout = KittiRawLayout(root)
    lines = (root / "splits" / "test_files.txt").read_text().splitlines()
    disps = []
    for line in lines:
        folder, frame, _ = line.split()
        image = resize_to_network(to_tensor_image(layout.image(folder, int(frame))), (64, 128))[0]
        disps.append((1.0 / predictor.predict(image)).astype(np.float32))
    expected, ratios = md2_evaluate(md2_export_gt(str(root), lines, "eigen"), disps, "eigen", True)
    assert written["all"]["abs_rel"] == pytest.approx(expected[0], abs=1e-6)
    assert written["all"]["rmse"] == pytest.approx(expected[2], rel=1e-5)
    assert written["scale_ratio"]["median"] == pytest.approx(np.median(ratios), rel=1e-6)
    assert written["scale_ratio"]["std"] == pytest.approx(np.std(ratios / np.median(ratios)), abs=1e-6)
    # --no-median-scaling turns it off
    assert main(["evaluate", str(ckpt), "--data", str(root), "--out", str(tmp_path / "m"), "--device", "cpu",
                 "--no-median-scaling"]) == 0
    assert json.loads((tmp_path / "m" / "metrics.json").read_text())["scale_ratio"] is None
