"""A tiny run folder with every section a report shows (shared by test_report.py and test_plot.py).

Built from the library's own pieces on a 64x96 synthetic SCARED tree in a few seconds:
a per-epoch ``metrics.json`` in the trainer's format, an evaluation through
``evaluate_offline`` (per-frame records, worst frames and frame strip through the
``FrameCollector``, one trivial-baseline row), a pose evaluation through ``evaluate_pose``
(TUM files) and a ground-truth TSDF reconstruction.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

HISTORY = [
    {"epoch": 1, "train_loss": 0.31, "val_loss": 0.35, "val_abs_rel": 0.42, "lr": 1e-4, "seconds": 3.0},
    {"epoch": 2, "train_loss": 0.22, "val_loss": 0.27, "val_abs_rel": 0.30, "lr": 1e-4, "seconds": 3.0},
    {"epoch": 3, "train_loss": 0.18, "val_loss": 0.25, "val_abs_rel": 0.26, "lr": 1e-4, "seconds": 3.0},
]


def build_run(root: Path) -> Path:
    """Write ``root/run`` (metrics.json, eval_test/, recon/) and return it."""
    from depthstream.data.formats import open_layout
    from depthstream.data.synth import synthesize
    from depthstream.evaluation.endoscopy import evaluate_pose, scared_eval_config
    from depthstream.evaluation.runner import evaluate_offline, write_report
    from depthstream.evaluation.trajectory import relative_poses
    from depthstream.reconstruction.pipeline import reconstruct_from_layout
    from depthstream.report import FrameCollector

    data = synthesize(scene="endoscopy", out=root / "scared", sequences=2, frames=7, height=64, width=96,
                      seed=3, progress=False)
    layout = open_layout("scared", data)
    run = root / "run"
    run.mkdir()
    (run / "metrics.json").write_text(json.dumps(HISTORY, indent=2))

    entries = layout.split("test")
    sequence = entries[0].sequence

    def predict(image: np.ndarray) -> np.ndarray:  # brighter = nearer, a crude but non-constant guess
        return (60.0 - 0.15 * image.mean(axis=-1)).astype(np.float32)

    cfg = scared_eval_config()
    collector = FrameCollector(worst=2, strip=4)
    report = evaluate_offline(predict, layout, entries, cfg, on_frame=collector)
    ev = run / "eval_test"
    write_report(report, ev, protocol={"name": "SCARED (AF-SfMLearner)", "crop": cfg.crop,
                                       "min_depth": cfg.min_depth, "max_depth": cfg.max_depth,
                                       "median_scaling": True, "format": "scared", "split": "test"})
    collector.write(ev)
    metrics = json.loads((ev / "metrics.json").read_text())
    metrics["baselines"] = {"constant_median": {"all": {k: v * (1.0 if k == "count" else 1.5) for k, v in metrics["all"].items()}}}
    (ev / "metrics.json").write_text(json.dumps(metrics, indent=2))

    gt = np.stack([np.asarray(layout.pose(sequence, f)) for f in range(layout.num_frames(sequence))])
    rel = relative_poses(gt).numpy()
    rng = np.random.default_rng(0)
    steps = iter(range(len(rel)))

    def pose_fn(previous, current):  # the GT motion, translation scaled by 0.5, both jittered
        T = rel[next(steps)].copy()
        angle = rng.normal(0, 0.02)
        c, s_ = np.cos(angle), np.sin(angle)
        T[:3, :3] = T[:3, :3] @ np.array([[c, 0, s_], [0, 1, 0], [-s_, 0, c]])
        T[:3, 3] = 0.5 * T[:3, 3] + rng.normal(0, 0.05, 3)
        return T

    pose = evaluate_pose(pose_fn, layout, sequence, out_dir=ev)
    extra = {"pose": {sequence: pose.as_dict()}}
    (ev / "self_supervised.json").write_text(json.dumps(extra, indent=2))
    reconstruct_from_layout(layout, sequence, run / "recon", use_gt_depth=True, use_gt_pose=True, progress=False)
    return run
