"""The constant-depth row of docs/monocular.md: the training split's median GT depth
everywhere, scored on the validation and test drives of a rendered KITTI raw tree exactly
as ``depthstream evaluate CKPT --data ROOT --depth-source proj_depth`` scores a monocular
checkpoint (monodepth2's eigen_benchmark protocol: proj_depth GT, gt > 0, no crop, 80 m cap,
per-image median scaling). Prints one table with the machine and its load.

    python benchmarks/monocular_constant.py --data data/md2_20
"""

from __future__ import annotations

import argparse
import os
import platform
from pathlib import Path


def score_constant(root: Path, split_dir: Path | None = None, splits: tuple[str, ...] = ("val", "test")) -> dict:
    """``{"depth": training median, split: metrics}`` of the median-scaled constant predictor
    (``split_dir``: the folder of ``<split>_files.txt``, default ``root/splits``)."""
    from depthstream.config import EvalConfig
    from depthstream.data.formats import open_layout
    from depthstream.evaluation.baselines import constant_depth_fn, training_median_depth
    from depthstream.evaluation.runner import PROTOCOLS, evaluate_offline

    protocol = PROTOCOLS["eigen_benchmark"]
    layout = open_layout("kitti_raw", root, depth_source=protocol["depth_source"], split_dir=split_dir)
    out: dict = {}
    for split in splits:
        cfg = EvalConfig(crop=protocol["crop"], gt_mask=protocol["gt_mask"], median_scaling=True, split=split)
        if "depth" not in out:
            out["depth"] = training_median_depth(layout, layout.split("train"), cfg.min_depth, cfg.max_depth)
        report = evaluate_offline(constant_depth_fn(out["depth"]), layout, layout.split(split), cfg)
        out[split] = report.accumulator.mean()
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", required=True, type=Path, help="a `depthstream synth --scene driving` tree")
    parser.add_argument("--split-dir", type=Path, default=None, help="folder of <split>_files.txt (default: DATA/splits)")
    args = parser.parse_args(argv)
    split_dir = args.split_dir or args.data / "splits"
    if not (split_dir / "train_files.txt").is_file():
        parser.error(f"'{split_dir}' has no train_files.txt: give a rendered KITTI raw tree (or --split-dir).")
    result = score_constant(args.data, args.split_dir)
    print(f"constant depth {result['depth']:.2f} m (training median), median-scaled, eigen_benchmark protocol")
    print("| split | abs_rel | sq_rel | rmse | a1 |\n|---|---:|---:|---:|---:|")
    for split in ("val", "test"):
        m = result[split]
        print(f"| {split} | {m['abs_rel']:.3f} | {m['sq_rel']:.3f} | {m['rmse']:.2f} | {m['a1']:.3f} |")
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores; "
          f"load average {', '.join(f'{x:.1f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
