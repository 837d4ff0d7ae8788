"""How much each choice of the KITTI depth protocol moves the numbers, on one KITTI raw tree.

Scores the same predictions under monodepth2's two protocols (``eigen``: LiDAR GT as its
``export_gt_depth.py`` builds it, Garg crop, ``1e-3 < gt < 80``; ``eigen_benchmark``:
``proj_depth`` GT, ``gt > 0``, no crop; both resize the disparity and clamp the prediction)
and under the named departures one at a time: camera-z LiDAR depth, resizing depth instead
of disparity, each pixel's nearest LiDAR point, the range mask on dense GT, and depthstream's
variant before these protocols (proj_depth GT, range mask, Garg crop, depth resized).

Predictions come from ``--checkpoint`` (at the network's resolution, as ``depthstream
evaluate`` feeds the runner), or without one from a stand-in that needs no training: the
tree's dense depth shrunk to ``--size`` with multiplicative noise (``--noise``), so the table
shows the protocol's effect on a good-but-imperfect predictor.

Usage::

    depthstream synth --scene driving --out data/k --sequences 3 --frames 10 --height 96 --width 320
    python benchmarks/eigen_protocols.py --data data/k
    python benchmarks/eigen_protocols.py --data data/k --checkpoint runs/x/best.pt
"""

from __future__ import annotations

import argparse
import os
import platform

import numpy as np
import torch
import torch.nn.functional as F

from depthstream.config import EvalConfig
from depthstream.data.formats.kitti_raw import KittiRawLayout
from depthstream.evaluation.runner import evaluate_offline

# name -> (layout options, EvalConfig fields)
VARIANTS: list[tuple[str, dict, dict]] = [
    ("eigen (monodepth2, default)", {"depth_source": "velodyne"}, {"crop": "garg", "gt_mask": "range"}),
    ("eigen, --gt camera-z", {"depth_source": "velodyne", "velodyne_depth": "camera_z"}, {"crop": "garg", "gt_mask": "range"}),
    ("eigen, --resize depth", {"depth_source": "velodyne"}, {"crop": "garg", "gt_mask": "range", "resize": "depth"}),
    ("eigen, --lidar-duplicates nearest", {"depth_source": "velodyne", "velodyne_duplicates": "nearest"}, {"crop": "garg", "gt_mask": "range"}),
    ("eigen_benchmark (monodepth2)", {"depth_source": "proj_depth"}, {"crop": "none", "gt_mask": "positive"}),
    ("eigen_benchmark, --gt-mask range", {"depth_source": "proj_depth"}, {"crop": "none", "gt_mask": "range"}),
    ("before: proj_depth, range, Garg, depth resize", {"depth_source": "proj_depth"}, {"crop": "garg", "gt_mask": "range", "resize": "depth"}),
]


def stand_in_predictions(root: str, size: tuple[int, int], noise: float, seed: int) -> list[np.ndarray]:
    """Network-resolution depth from the dense GT: area-shrunk to ``size``, sky at 200 m, times
    ``U(1 - noise, 1 + noise)``."""
    layout, rng = KittiRawLayout(root), np.random.default_rng(seed)
    out = []
    for e in layout.split("test"):
        dense = layout.depth(e.sequence, e.frame, e.side)
        x = torch.from_numpy(np.where(dense > 0, dense, 200.0)).float()[None, None]
        small = F.interpolate(x, size=size, mode="area")[0, 0].numpy()
        out.append(small * rng.uniform(1 - noise, 1 + noise, small.shape).astype(np.float32))
    return out


def checkpoint_predictions(root: str, checkpoint: str) -> list[np.ndarray]:
    """``DepthPredictor`` depth at the network's resolution for every test entry."""
    from depthstream.inference.predictor import DepthPredictor, resize_to_network, to_tensor_image

    predictor, layout = DepthPredictor.from_checkpoint(checkpoint), KittiRawLayout(root)
    return [
        predictor.predict(resize_to_network(to_tensor_image(layout.image(e.sequence, e.frame, e.side)), predictor.input_size)[0])
        for e in layout.split("test")
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", required=True, help="KITTI raw root with velodyne scans and splits/test_files.txt")
    parser.add_argument("--checkpoint", default=None)
    parser.add_argument("--size", default="48,160", help="stand-in prediction size h,w")
    parser.add_argument("--noise", type=float, default=0.2)
    parser.add_argument("--median-scaling", action="store_true")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    size = tuple(int(v) for v in args.size.split(","))
    preds = checkpoint_predictions(args.data, args.checkpoint) if args.checkpoint else stand_in_predictions(args.data, size, args.noise, args.seed)
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, load average "
          f"{' '.join(f'{v:.2f}' for v in os.getloadavg())}, torch {torch.__version__}")
    print(f"predictions: {args.checkpoint or f'dense GT shrunk to {size[0]}x{size[1]}, noise ±{args.noise:.0%}'}; "
          f"median scaling {'on' if args.median_scaling else 'off'}\n")
    print("| protocol | images | abs_rel | sq_rel | rmse | a1 |")
    print("|---|---:|---:|---:|---:|---:|")
    for name, layout_options, fields in VARIANTS:
        layout = KittiRawLayout(args.data, **layout_options)
        cfg = EvalConfig(median_scaling=args.median_scaling, **fields)
        predict = lambda image, it=iter(preds): next(it)  # noqa: E731 - the entries' predictions in order
        m = evaluate_offline(predict, layout, layout.split("test"), cfg).accumulator.mean()
        print(f"| {name} | {m['count']:.0f} | {m['abs_rel']:.4f} | {m['sq_rel']:.4f} | {m['rmse']:.3f} | {m['a1']:.4f} |")


if __name__ == "__main__":
    main()
