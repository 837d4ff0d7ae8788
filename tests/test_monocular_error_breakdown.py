"""benchmarks/monocular_error_breakdown.py: its group contributions add up to the abs_rel that
compute_depth_metrics (monodepth2's order: mask, median-scale, clip) gives, and its moving-car
masks come from the renders that wrote the tree."""

from __future__ import annotations

import numpy as np
import pytest

from bench_scripts import load_benchmark
from depthstream.evaluation.metrics import compute_depth_metrics, gt_valid_mask

bd = load_benchmark("monocular_error_breakdown.py")


def _frame(rng: np.random.Generator, h: int = 12, w: int = 20) -> tuple[np.ndarray, np.ndarray]:
    gt = rng.uniform(1.0, 120.0, (h, w)).astype(np.float32)
    gt[rng.random((h, w)) < 0.2] = 0.0  # sky / invalid
    pred = (gt * rng.uniform(0.3, 3.0, (h, w)) + 0.5).astype(np.float32)
    return pred, gt


def test_partitions_add_up_to_the_median_scaled_abs_rel_of_compute_depth_metrics():
    rng = np.random.default_rng(0)
    acc, reference = bd.Breakdown(), []
    for _ in range(3):
        pred, gt = _frame(rng)
        m = compute_depth_metrics(pred, gt, median_scaling=True, gt_mask="positive")
        mask = gt_valid_mask(gt, 1e-3, 80.0, "positive")
        rel, log_ratio = bd.pixel_errors(pred, gt, mask, m["scale_ratio"], 1e-3, 80.0)
        assert np.isclose(rel.mean(), m["abs_rel"], rtol=1e-6)
        edge = bd.border_mask(*gt.shape, 0.1)[mask]
        parts = {"band": bd.band_labels(gt[mask]), "region": [("border", edge), ("interior", ~edge)]}
        for groups in parts.values():  # a partition: every pixel in exactly one group
            assert (np.sum([g for _, g in groups], axis=0) == 1).all()
            terms = bd.group_terms(rel, log_ratio, groups)
            assert np.isclose(sum(t["contribution"] for t in terms.values()), m["abs_rel"], rtol=1e-6)
        acc.add(rel, log_ratio, parts)
        reference.append((m["abs_rel"], rel, gt[mask]))
    table = acc.table()
    assert np.isclose(table["abs_rel"], np.mean([r[0] for r in reference]))
    for part in ("band", "region"):
        assert np.isclose(sum(r["contribution"] for r in table[part].values()), table["abs_rel"])
        assert np.isclose(sum(r["share"] for r in table[part].values()), 1.0)
    pooled = np.concatenate([r[1] for r in reference])
    far = np.concatenate([r[2] for r in reference]) >= 40.0
    assert np.isclose(table["band"]["40+ m"]["abs_rel"], pooled[far].mean())  # the group's own mean


def test_log_ratio_says_which_group_is_predicted_too_far():
    gt = np.full((10, 10), 10.0, dtype=np.float32)
    pred = gt.copy()
    pred[:2] *= 3.0  # 20 % of the pixels: the median (and so the scale) is unchanged
    mask = gt > 0
    rel, log_ratio = bd.pixel_errors(pred, gt, mask, 1.0, 1e-3, 80.0)
    car = np.zeros((10, 10), dtype=bool)
    car[:2] = True
    terms = bd.group_terms(rel, log_ratio, [("car", car[mask]), ("static", ~car[mask])])
    assert np.isclose(terms["car"]["sum_log"] / terms["car"]["pixels"], np.log(3.0))
    assert terms["static"]["sum_log"] == 0.0 and terms["static"]["contribution"] == 0.0
    assert np.isclose(terms["car"]["contribution"], 0.2 * 2.0)  # 20 % of pixels at |3 - 1| / 1


def test_drive_index_reads_the_synth_drive_number():
    assert bd.drive_index("2011_09_26/2011_09_26_drive_0021_sync") == 20
    with pytest.raises(ValueError, match="not a rendered KITTI raw drive"):
        bd.drive_index("dataset1/keyframe1")


def test_moving_masks_are_rerendered_from_the_trees_seeds(tmp_path):
    from depthstream.data.formats import open_layout
    from depthstream.data.synth import synthesize

    synthesize(scene="driving", out=tmp_path, sequences=2, frames=3, height=24, width=64, seed=0,
               velodyne=False, gray=False)
    layout = open_layout("kitti_raw", tmp_path, depth_source="proj_depth")
    entry = layout.split("test")[0]
    gt = layout.depth(entry.sequence, entry.frame, entry.side)
    mask = bd.MovingMasks(seed=0, frames=3)(entry.sequence, entry.frame, gt)
    assert mask.shape == gt.shape and mask.dtype == bool
    with pytest.raises(ValueError, match="not the tree's GT"):
        bd.MovingMasks(seed=1, frames=3)(entry.sequence, entry.frame, gt)


def test_moving_masks_follow_the_trees_speed(tmp_path):
    from depthstream.data.formats import open_layout
    from depthstream.data.synth import synthesize

    synthesize(scene="driving", out=tmp_path, sequences=1, frames=3, height=24, width=64, seed=0,
               velodyne=False, gray=False, speed=0.5)
    layout = open_layout("kitti_raw", tmp_path, depth_source="proj_depth")
    entry = next(e for e in layout.split("test") if e.frame > 0)  # frame 0 is the same at any speed
    gt = layout.depth(entry.sequence, entry.frame, entry.side)
    assert bd.MovingMasks(seed=0, frames=3, speed=0.5)(entry.sequence, entry.frame, gt).shape == gt.shape
    with pytest.raises(ValueError, match="--speed"):
        bd.MovingMasks(seed=0, frames=3)(entry.sequence, entry.frame, gt)
