"""Where a monocular checkpoint's held-out median-scaled abs_rel comes from (issue 17).

Every test frame is scored exactly as ``depthstream evaluate CKPT --data ROOT --depth-source
proj_depth`` scores it (monodepth2's eigen_benchmark protocol: proj_depth GT, gt > 0, no crop,
per-image median scaling, 80 m cap; ``evaluate_offline`` with the CLI's network-size
prediction), and each image's abs_rel ``mean_i |d̂_i − d_i| / d_i`` is split over a partition
of its valid pixels: the contribution of group ``g`` is ``Σ_{i∈g} |d̂_i − d_i| / d_i / N``, so
the contributions of one partition add up to the abs_rel. Partitions:

* ``band``: the GT depth band (0-5, 5-10, 10-20, 20-40, 40+ m);
* ``object``: pixels on moving cars vs the static scene (the renderer's ``moving`` mask,
  re-rendered from the drive's seed; the re-rendered depth must match the tree's GT);
* ``region``: the left / right image border (``--border`` of the width each) vs the interior;
* ``floor``: pixels whose raw prediction (before median scaling) is within 10 % of the depth
  net's ``min_depth`` (the bound of ``disp_to_depth``: the network cannot go nearer) vs the rest.

Each row also has the mean log ratio ``log(d̂ / d)`` (positive: predicted too far, the
monodepth2 "holes" of objects that move with the camera). The constant predictor (the training
median) is broken down the same way beside the model; the per-frame median-scaling ratio's
spread within a drive (scale drift, which per-image scaling removes from the metric) is printed.

    python benchmarks/monocular_error_breakdown.py runs/X/last.pt --data data/md2_23 --split-dir splits4
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
from collections.abc import Callable
from pathlib import Path

import numpy as np

BANDS = (0.0, 5.0, 10.0, 20.0, 40.0, float("inf"))


def pixel_errors(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray, ratio: float,
                 min_depth: float, max_depth: float) -> tuple[np.ndarray, np.ndarray]:
    """``(rel, log_ratio)`` on the ``mask`` pixels (``(N,)`` each): ``|d̂ − d| / d`` and
    ``log(d̂ / d)`` with ``d̂ = clip(ratio · pred, min_depth, max_depth)`` (monodepth2's order:
    mask, scale, clip), ``pred`` and ``gt`` ``(H, W)`` at the same size."""
    gt_v = gt[mask].astype(np.float64)
    pred_v = np.clip(pred[mask].astype(np.float64) * ratio, min_depth, max_depth)
    return np.abs(pred_v - gt_v) / gt_v, np.log(pred_v / gt_v)


def band_labels(gt_v: np.ndarray, bands: tuple[float, ...] = BANDS) -> list[tuple[str, np.ndarray]]:
    """The GT-depth partition: ``[(name, (N,) bool)]`` for each band ``[lo, hi)`` of ``bands``."""
    out = []
    for lo, hi in zip(bands[:-1], bands[1:], strict=True):
        name = f"{lo:g}-{hi:g} m" if np.isfinite(hi) else f"{lo:g}+ m"
        out.append((name, (gt_v >= lo) & (gt_v < hi)))
    return out


def border_mask(height: int, width: int, fraction: float) -> np.ndarray:
    """``(H, W)`` bool: the left and right ``fraction`` of the columns (at least one each)."""
    n = max(1, int(round(fraction * width)))
    out = np.zeros((height, width), dtype=bool)
    out[:, :n] = out[:, width - n :] = True
    return out


def group_terms(rel: np.ndarray, log_ratio: np.ndarray, groups: list[tuple[str, np.ndarray]]) -> dict:
    """Per group: ``pixels`` (its count), ``contribution`` (``Σ_g rel / N``, N all the
    image's scored pixels), ``sum_log`` (``Σ_g log ratio``); a partition's contributions sum
    to ``rel.mean()``, the image's abs_rel."""
    n = rel.size
    return {name: {"pixels": int(g.sum()), "contribution": float(rel[g].sum() / n),
                   "sum_log": float(log_ratio[g].sum())} for name, g in groups}


class Breakdown:
    """Accumulates :func:`group_terms` over images: the mean contribution per image (the
    split's abs_rel is the mean of the images'), and per group its pixel share, its own mean
    abs_rel and mean log ratio."""

    def __init__(self) -> None:
        self.images = 0
        self.total_pixels = 0
        self.abs_rel_sum = 0.0
        self.terms: dict[str, dict[str, dict[str, float]]] = {}

    def add(self, rel: np.ndarray, log_ratio: np.ndarray, partitions: dict[str, list]) -> None:
        """One image's pixel errors and its ``{partition: [(group, (N,) bool)]}``."""
        self.images += 1
        self.total_pixels += rel.size
        self.abs_rel_sum += float(rel.mean())
        for part, groups in partitions.items():
            acc = self.terms.setdefault(part, {})
            for name, t in group_terms(rel, log_ratio, groups).items():
                row = acc.setdefault(name, {"pixels": 0, "contribution": 0.0, "sum_log": 0.0, "sum_rel": 0.0})
                row["pixels"] += t["pixels"]
                row["contribution"] += t["contribution"]
                row["sum_log"] += t["sum_log"]
                row["sum_rel"] += t["contribution"] * rel.size

    def table(self) -> dict:
        """``{"abs_rel", "images", partition: {group: share, contribution, abs_rel, log_ratio}}``."""
        out: dict = {"abs_rel": self.abs_rel_sum / max(self.images, 1), "images": self.images}
        for part, groups in self.terms.items():
            out[part] = {
                name: {
                    "share": r["pixels"] / max(self.total_pixels, 1),
                    "contribution": r["contribution"] / max(self.images, 1),
                    "abs_rel": r["sum_rel"] / r["pixels"] if r["pixels"] else float("nan"),
                    "log_ratio": r["sum_log"] / r["pixels"] if r["pixels"] else float("nan"),
                }
                for name, r in groups.items()
            }
        return out


def drive_index(sequence: str) -> int:
    """0-based sequence index of a rendered KITTI raw drive ``<date>/<date>_drive_NNNN_sync``
    (``depthstream synth`` writes sequence ``i`` as drive ``i + 1``)."""
    match = re.search(r"_drive_(\d{4})_sync", sequence)
    if match is None:
        raise ValueError(f"'{sequence}' is not a rendered KITTI raw drive name (<date>_drive_NNNN_sync).")
    return int(match.group(1)) - 1


class MovingMasks:
    """The renderer's ``moving`` mask of a frame of a ``depthstream synth --scene driving``
    tree, re-rendered from ``sequence_seeds(seed, i + 1)[i]`` (the synth command's seeds) with the
    tree's ``speed`` (``synth --speed``; None: the default)."""

    def __init__(self, seed: int, frames: int, speed: float | None = None) -> None:
        self.seed, self.frames, self.speed, self._scenes, self._masks = seed, frames, speed, {}, {}

    def __call__(self, sequence: str, frame: int, gt: np.ndarray) -> np.ndarray:
        """``(H, W)`` bool at ``gt``'s size; refuses a render whose depth is not the GT's."""
        key = (sequence, frame, gt.shape)
        if key not in self._masks:
            self._masks[key] = self._render(sequence, frame, gt)
        return self._masks[key]

    def _render(self, sequence: str, frame: int, gt: np.ndarray) -> np.ndarray:
        from depthstream.data.synth import sequence_seeds
        from depthstream.data.synth.scenes import build_scene

        i = drive_index(sequence)
        if i not in self._scenes:
            self._scenes[i] = build_scene("driving", sequence_seeds(self.seed, i + 1)[i], self.frames,
                                          speed=self.speed)
        out = self._scenes[i].render(frame, "left", gt.shape[0], gt.shape[1], lighting=False)
        depth = out["depth"].cpu().numpy()
        ok = gt > 0
        if np.abs(np.where(ok, depth, 0) - gt)[ok].max(initial=0.0) > 0.01:
            raise ValueError(f"the re-rendered depth of {sequence} frame {frame} is not the tree's GT: "
                             "give the --seed, --frames and --speed the tree was rendered with.")
        return out["moving"].cpu().numpy().astype(bool)


def breakdown(predict: Callable[[np.ndarray], np.ndarray], root: Path, split_dir: Path | None,
              moving: MovingMasks | None, border: float, floor: float | None = None) -> tuple[dict, dict]:
    """``(table, scale ratios per drive)`` of ``predict`` on the test split (see the module);
    ``floor``: the depth net's ``min_depth`` (None: no ``floor`` partition)."""
    from depthstream.config import EvalConfig
    from depthstream.data.formats import open_layout
    from depthstream.evaluation.metrics import gt_valid_mask
    from depthstream.evaluation.runner import PROTOCOLS, evaluate_offline

    protocol = PROTOCOLS["eigen_benchmark"]
    layout = open_layout("kitti_raw", root, depth_source=protocol["depth_source"], split_dir=split_dir)
    cfg = EvalConfig(crop=protocol["crop"], gt_mask=protocol["gt_mask"], median_scaling=True, split="test")
    acc, ratios = Breakdown(), {}

    def on_frame(sequence, frame, image, pred, gt, metrics) -> None:
        mask = gt_valid_mask(gt, cfg.min_depth, cfg.max_depth, cfg.gt_mask)
        rel, log_ratio = pixel_errors(pred, gt, mask, metrics["scale_ratio"], cfg.min_depth, cfg.max_depth)
        edge = border_mask(*gt.shape, border)[mask]
        parts = {"band": band_labels(gt[mask]), "region": [("border", edge), ("interior", ~edge)]}
        if moving is not None:
            car = moving(sequence, frame, gt)[mask]
            parts["object"] = [("moving cars", car), ("static scene", ~car)]
        if floor is not None:
            low = pred[mask] < 1.1 * floor
            parts["floor"] = [("at min_depth", low), ("above", ~low)]
        acc.add(rel, log_ratio, parts)
        ratios.setdefault(sequence, []).append(float(metrics["scale_ratio"]))

    report = evaluate_offline(predict, layout, layout.split("test"), cfg, on_frame=on_frame)
    table = acc.table()
    table["evaluate_abs_rel"] = report.accumulator.mean()["abs_rel"]
    return table, ratios


def _markdown(model: dict, constant: dict) -> str:
    """One table: every partition's groups, the model's and the constant's columns."""
    lines = [f"abs_rel: model {model['abs_rel']:.3f}, constant {constant['abs_rel']:.3f} ({model['images']} frames)",
             "| partition | group | pixel share | model abs_rel | model contribution (%) | model log(d̂/d) "
             "| constant contribution |", "|---|---|---:|---:|---:|---:|---:|"]
    for part in ("band", "object", "region", "floor"):
        for name, r in model.get(part, {}).items():
            c = constant.get(part, {}).get(name, {"contribution": float("nan")})
            lines.append(f"| {part} | {name} | {r['share']:.3f} | {r['abs_rel']:.3f} | {r['contribution']:.3f} "
                         f"({100 * r['contribution'] / model['abs_rel']:.0f} %) | {r['log_ratio']:+.3f} "
                         f"| {c['contribution']:.3f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("--data", required=True, type=Path, help="a `depthstream synth --scene driving` tree")
    parser.add_argument("--split-dir", type=Path, default=None, help="folder of <split>_files.txt")
    parser.add_argument("--seed", type=int, default=0, help="the tree's synth --seed (moving-car masks)")
    parser.add_argument("--frames", type=int, default=32, help="the tree's synth --frames")
    parser.add_argument("--speed", type=float, default=None, help="the tree's synth --speed (default: synth's)")
    parser.add_argument("--no-moving", action="store_true", help="skip the moving-car partition")
    parser.add_argument("--border", type=float, default=0.1, help="border width, fraction of the image width")
    parser.add_argument("--out", type=Path, default=None, help="write the tables as JSON here")
    args = parser.parse_args(argv)
    from depthstream.cli import _at_network_size
    from depthstream.data.formats import open_layout
    from depthstream.evaluation.baselines import constant_depth_fn, training_median_depth
    from depthstream.inference.predictor import DepthPredictor

    predictor = DepthPredictor.from_checkpoint(args.checkpoint, device="cpu", backend="torch")
    moving = None if args.no_moving else MovingMasks(args.seed, args.frames, args.speed)
    model, ratios = breakdown(_at_network_size(predictor.predict, predictor.input_size), args.data,
                              args.split_dir, moving, args.border, floor=predictor.model.min_depth)
    layout = open_layout("kitti_raw", args.data, depth_source="proj_depth", split_dir=args.split_dir)
    depth = training_median_depth(layout, layout.split("train"), 1e-3, 80.0)  # monocular_constant.py's
    constant, _ = breakdown(constant_depth_fn(depth), args.data, args.split_dir, moving, args.border)
    print(_markdown(model, constant))
    print(f"evaluate's abs_rel (check): {model['evaluate_abs_rel']:.3f}; constant {depth:.2f} m")
    for seq, r in ratios.items():
        r = np.asarray(r)
        print(f"scale ratio {seq.split('/')[-1]}: median {np.median(r):.2f}, "
              f"std of log {np.std(np.log(r)):.3f} over {r.size} frames")
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores; "
          f"load average {', '.join(f'{x:.1f}' for x in os.getloadavg())}")
    if args.out:
        args.out.write_text(json.dumps({"model": model, "constant": constant, "scale_ratios": ratios}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
