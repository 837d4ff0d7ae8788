"""Eigen metrics, the mask → scale → clip order, crops and per-image averaging.

References (each test names the function it follows):

* monodepth2, https://github.com/nianticlabs/monodepth2: ``evaluate_depth.py`` — ``compute_errors`` (the seven metrics) and
  ``evaluate`` (the ``eigen`` range mask with the Garg crop, the ``eigen_benchmark`` mask
  ``gt_depth > 0``, median scaling, the ``MIN_DEPTH`` / ``MAX_DEPTH`` clamp, the ratios' report);
* monodepth, https://github.com/mrharicot/monodepth: ``utils/evaluate_kitti.py`` (the Garg and
  the Eigen crop fractions);
* the KITTI 2015 scene-flow devkit (``cpp/evaluate_scene_flow.cpp``, from
  https://www.cvlibs.net/datasets/kitti/eval_scene_flow.php): D1-all.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from depthstream.evaluation import (
    MetricsAccumulator,
    NoValidDepthError,
    compute_depth_metrics,
    eigen_crop_mask,
    garg_crop_mask,
)

KEYS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")


def test_metrics_equal_hand_computed_values():
    # monodepth2 evaluate_depth.py: compute_errors — abs_rel = mean(|gt - pred| / gt), sq_rel =
    # mean((gt - pred)^2 / gt), rmse, rmse_log = sqrt(mean((log gt - log pred)^2)), a_k = mean(
    # max(gt / pred, pred / gt) < 1.25^k); evaluate: only gt in (MIN_DEPTH, MAX_DEPTH) is scored
    gt = np.array([[2.0, 4.0], [10.0, 0.0]])  # one invalid pixel
    pred = np.array([[2.2, 3.0], [20.0, 5.0]])
    m = compute_depth_metrics(pred, gt)
    # valid pairs (gt, pred): (2, 2.2), (4, 3), (10, 20)
    abs_rel = (0.2 / 2 + 1 / 4 + 10 / 10) / 3
    sq_rel = (0.04 / 2 + 1 / 4 + 100 / 10) / 3
    rmse = math.sqrt((0.04 + 1 + 100) / 3)
    rmse_log = math.sqrt((math.log(2 / 2.2) ** 2 + math.log(4 / 3) ** 2 + math.log(10 / 20) ** 2) / 3)
    # ratios max(gt/pred, pred/gt): 1.1, 1.333, 2.0
    expected = dict(abs_rel=abs_rel, sq_rel=sq_rel, rmse=rmse, rmse_log=rmse_log, a1=1 / 3, a2=2 / 3, a3=2 / 3)
    for k, v in expected.items():
        assert m[k] == pytest.approx(v, rel=1e-12), k
    assert m["valid_pixels"] == 3 and "scale_ratio" not in m
    # tensors give the same answer
    t = compute_depth_metrics(torch.tensor(pred)[None], torch.tensor(gt)[None])
    assert all(t[k] == pytest.approx(m[k]) for k in KEYS)


def test_median_scaling_makes_a_scaled_prediction_perfect():
    # monodepth2 evaluate_depth.py: evaluate — ratio = median(gt) / median(pred) over the mask
    rng = np.random.default_rng(0)
    gt = rng.uniform(1, 70, (20, 30))
    gt[rng.random(gt.shape) < 0.5] = 0
    m = compute_depth_metrics(gt / 3.7, gt, median_scaling=True)
    assert m["abs_rel"] == pytest.approx(0, abs=1e-12) and m["rmse"] == pytest.approx(0, abs=1e-10)
    assert m["a1"] == 1.0 and m["scale_ratio"] == pytest.approx(3.7)
    unscaled = compute_depth_metrics(gt / 3.7, gt)
    assert unscaled["abs_rel"] == pytest.approx(1 - 1 / 3.7)


def test_order_is_mask_by_gt_then_scale_then_clip():
    # monodepth2 evaluate_depth.py: evaluate — mask by the GT range, pred *= ratio, then
    # pred[pred < MIN_DEPTH] = MIN_DEPTH; pred[pred > MAX_DEPTH] = MAX_DEPTH
    gt = np.array([[10.0, 20.0, 30.0, 100.0]])  # 100 m is outside the GT range: masked
    pred = np.array([[1.0, 2.0, 50.0, 1.0]])
    m = compute_depth_metrics(pred, gt, max_depth=80.0, median_scaling=True)
    # ratio from GT-masked pixels: median(10, 20, 30) / median(1, 2, 50) = 10
    assert m["scale_ratio"] == pytest.approx(10.0)
    # then scale (10, 20, 500) and clip to 80: (10, 20, 80)
    exp_abs_rel = (0 + 0 + 50 / 30) / 3
    assert m["abs_rel"] == pytest.approx(exp_abs_rel)
    # clipping before scaling (clip (1, 2, 50) → unchanged, then × 10) leaves 500 m uncapped
    wrong_pred = np.clip(pred[0, :3], 1e-3, 80.0) * 10.0
    wrong_abs_rel = np.mean(np.abs(gt[0, :3] - wrong_pred) / gt[0, :3])
    assert wrong_abs_rel == pytest.approx((470 / 30) / 3)
    assert not math.isclose(m["abs_rel"], wrong_abs_rel)
    assert m["valid_pixels"] == 3


def test_clip_lower_bound_and_no_valid_pixel():
    gt = np.array([[5.0, 5.0]])
    m = compute_depth_metrics(np.array([[0.0, 5.0]]), gt, min_depth=1.0)
    assert m["abs_rel"] == pytest.approx((4 / 5) / 2)  # 0 clipped up to min_depth = 1
    with pytest.raises(NoValidDepthError, match="no ground-truth pixel"):
        compute_depth_metrics(np.ones((4, 4)), np.zeros((4, 4)))
    with pytest.raises(ValueError, match="resize the prediction"):
        compute_depth_metrics(np.ones((4, 5)), np.ones((4, 4)))


def test_crop_masks_select_the_documented_rows_and_columns():
    # monodepth utils/evaluate_kitti.py (and monodepth2 evaluate_depth.py: evaluate for Garg):
    # crop = np.array([top * h, bottom * h, left * w, right * w]).astype(np.int32),
    # Garg (0.40810811, 0.99189189, 0.03594771, 0.96405229), Eigen (0.3324324, 0.91351351,
    # 0.0359477, 0.96405229)
    h, w = 375, 1242
    g = garg_crop_mask(h, w)
    rows, cols = np.where(g.any(1))[0], np.where(g.any(0))[0]
    assert (rows[0], rows[-1] + 1) == (int(0.40810811 * h), int(0.99189189 * h)) == (153, 371)
    assert (cols[0], cols[-1] + 1) == (int(0.03594771 * w), int(0.96405229 * w)) == (44, 1197)
    assert g.sum() == (371 - 153) * (1197 - 44)
    e = eigen_crop_mask(h, w)
    rows, cols = np.where(e.any(1))[0], np.where(e.any(0))[0]
    assert (rows[0], rows[-1] + 1) == (int(0.3324324 * h), int(0.91351351 * h)) == (124, 342)
    assert (cols[0], cols[-1] + 1) == (44, 1197)
    # the crop restricts the evaluated pixels
    gt = np.full((h, w), 10.0)
    pred = gt.copy()
    pred[:100] = 20.0  # wrong only above the crop
    assert compute_depth_metrics(pred, gt, crop="garg")["abs_rel"] == 0.0
    assert compute_depth_metrics(pred, gt, crop=None)["abs_rel"] > 0.0


def test_accumulator_averages_per_image_and_per_sequence(tmp_path):
    acc = MetricsAccumulator()
    # image 1: 1 valid pixel, abs_rel 1.0; image 2: 100 valid pixels, abs_rel 0
    gt1, pred1 = np.array([[1.0]]), np.array([[2.0]])
    gt2 = np.full((10, 10), 4.0)
    acc.add(compute_depth_metrics(pred1, gt1, median_scaling=False), "a")
    acc.add(compute_depth_metrics(gt2, gt2), "a")
    acc.add(compute_depth_metrics(gt2 * 1.5, gt2), "b")
    mean = acc.mean()
    assert mean["abs_rel"] == pytest.approx((1.0 + 0.0 + 0.5) / 3)  # per image, not per pixel (~0.5)
    assert mean["count"] == 3
    seqs = acc.per_sequence()
    assert seqs["a"]["abs_rel"] == pytest.approx(0.5) and seqs["b"]["abs_rel"] == pytest.approx(0.5)
    assert seqs["a"]["a1"] == pytest.approx(0.5) and seqs["b"]["count"] == 1
    assert acc.scale_ratio_stats() is None
    acc.skip("b")
    data = json.loads(acc.to_json(tmp_path / "m.json").read_text())
    assert data["all"]["abs_rel"] == pytest.approx(mean["abs_rel"]) and data["skipped"] == 1


def test_scale_ratio_stats_follow_monodepth2():
    # monodepth2 evaluate_depth.py: evaluate — med = np.median(ratios); the report prints
    # " Scaling ratios | med: {:0.3f} | std: {:0.3f}" with np.std(ratios / med)
    acc = MetricsAccumulator()
    gt = np.full((3, 3), 10.0)
    for r in (2.0, 4.0, 5.0):
        acc.add(compute_depth_metrics(gt / r, gt, median_scaling=True), "s")
    stats = acc.scale_ratio_stats()
    ratios = np.array([2.0, 4.0, 5.0])
    assert stats["median"] == pytest.approx(4.0)
    assert stats["std"] == pytest.approx(np.std(ratios / 4.0))
    assert " Scaling ratios | med: 4.000 | std: " in acc.to_markdown()


def test_markdown_table_header_and_rows():
    acc = MetricsAccumulator()
    gt = np.full((2, 2), 10.0)
    acc.add(compute_depth_metrics(gt * 1.1, gt), "2011_09_26/x")
    acc.add(compute_depth_metrics(gt, gt), "2011_09_30/y")
    lines = acc.to_markdown().splitlines()
    assert lines[0] == "| sequence | abs_rel | sq_rel | rmse | rmse_log | a1 | a2 | a3 |"
    assert lines[2].startswith("| all | 0.050 |")
    assert lines[3].startswith("| 2011_09_26/x | 0.100 |") and lines[4].startswith("| 2011_09_30/y | 0.000 |")
    assert len(lines) == 5


def test_positive_gt_mask_keeps_far_ground_truth_and_clamps_the_prediction():
    """monodepth2's eigen_benchmark mask (evaluate_depth.py: ``mask = gt_depth > 0``)."""
    gt = np.array([[10.0, 100.0, 0.0]])
    pred = np.array([[10.0, 120.0, 5.0]])
    m = compute_depth_metrics(pred, gt, gt_mask="positive")
    # GT 100 m is scored, the prediction 120 m is clamped to 80 m: |100 - 80| / 100
    assert m["valid_pixels"] == 2 and m["abs_rel"] == pytest.approx((0 + 0.2) / 2)
    assert compute_depth_metrics(pred, gt)["valid_pixels"] == 1  # range mask drops GT >= 80 m


def test_resize_prediction_equals_monodepth2s_cv2_resize_of_the_disparity():
    """evaluate_depth.py: ``pred_disp = cv2.resize(pred_disp, (gt_width, gt_height)); pred_depth = 1 / pred_disp``."""
    cv2 = pytest.importorskip("cv2")
    from depthstream.evaluation.metrics import resize_prediction

    rng = np.random.default_rng(3)
    disp = rng.uniform(0.01, 1.0, (6, 20)).astype(np.float32)
    for shape in ((15, 47), (4, 9)):  # up and down
        expected = 1.0 / cv2.resize(disp, shape[::-1])
        np.testing.assert_allclose(resize_prediction(1.0 / disp, shape), expected, rtol=1e-5)  # cv2: float32 weights
        depth = resize_prediction(1.0 / disp, shape, mode="depth")
        np.testing.assert_allclose(depth, cv2.resize(1.0 / disp, shape[::-1]), rtol=1e-5)
        assert not np.allclose(depth, expected, rtol=1e-3)
    same = resize_prediction(1.0 / disp, disp.shape)
    np.testing.assert_allclose(same, 1.0 / disp)


def test_d1_all_and_epe_by_hand():
    """KITTI 2015 devkit (cpp/evaluate_scene_flow.cpp: ``disparityErrorsOutlier`` and the
    accumulation in ``eval``): outlier = error > 3 px AND error / gt > 5 %, over gt > 0,
    summed over images before dividing."""
    from depthstream.evaluation.metrics import DisparityAccumulator, disparity_error_counts

    gt = np.array([[10.0, 0.0, 50.0], [2.0, 100.0, 40.0]])
    pred = np.array([[13.5, 7.0, 52.0], [6.0, 104.0, 43.0]])
    counts = disparity_error_counts(gt, pred)
    # errors 3.5 (35 %: out), 2 (no), 4 (200 %: out), 4 (4 %: not out), 3 (not > 3 px: not out)
    assert counts == {"outliers": 2.0, "pixels": 5.0, "abs_error": 3.5 + 2 + 4 + 4 + 3}
    acc = DisparityAccumulator()
    acc.add(counts, "a")
    acc.add(disparity_error_counts(np.array([[20.0]]), np.array([[30.0]])), "b")
    summary = acc.summary()
    assert summary["d1_all"] == pytest.approx(100.0 * 3 / 6)  # pixel-weighted, not (40 + 100) / 2
    assert summary["epe"] == pytest.approx((16.5 + 10) / 6) and summary["pixels"] == 6
    with pytest.raises(ValueError, match="shapes differ"):
        disparity_error_counts(gt, pred[:, :2])


def test_median_scaling_default_follows_the_checkpoints_objective():
    from depthstream.evaluation.runner import median_scaling_default

    assert median_scaling_default({"config": {"objective": {"name": "monocular"}}})
    assert median_scaling_default({"config": {"objective": {"name": "endoscopic"}}})
    assert not median_scaling_default({"config": {"objective": {"name": "supervised"}}})
    assert not median_scaling_default({"config": {"objective": {"name": "stereo"}}})
    assert median_scaling_default({"config": {"objective": {"name": "supervised"}, "eval": {"median_scaling": True}}})
    assert not median_scaling_default({"model": {}})  # no config: metric
