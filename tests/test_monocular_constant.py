"""benchmarks/monocular_constant.py scores the constant-depth row of docs/monocular.md as
monodepth2's evaluate_depth.py scores a median-scaled prediction (eigen_benchmark: gt > 0,
no crop, 80 m cap)."""

from __future__ import annotations

import numpy as np

from bench_scripts import load_benchmark
from depthstream.data.formats import open_layout
from depthstream.data.synth import synthesize


def test_constant_row_is_monodepth2s_median_scaled_abs_rel_of_the_training_median(tmp_path):
    synthesize(scene="driving", out=tmp_path, sequences=3, frames=5, height=24, width=64, seed=0,
               velodyne=False, gray=False)
    result = load_benchmark("monocular_constant.py").score_constant(tmp_path)
    layout = open_layout("kitti_raw", tmp_path, depth_source="proj_depth")
    per_frame = []
    for entry in layout.split("test"):
        # monodepth2 evaluate_depth.py: pred *= median(gt) / median(pred), clamped to
        # [MIN_DEPTH, MAX_DEPTH]; compute_errors: abs_rel = mean(|gt - pred| / gt)
        gt = layout.depth(entry.sequence, entry.frame, entry.side)
        gt = gt[gt > 0]
        pred = np.full_like(gt, result["depth"])
        pred = np.clip(pred * np.median(gt) / np.median(pred), 1e-3, 80.0)
        per_frame.append(np.mean(np.abs(gt - pred) / gt))
    assert np.isclose(result["test"]["abs_rel"], np.mean(per_frame), rtol=1e-5), (result, per_frame)
    assert result["test"]["count"] == len(per_frame)
