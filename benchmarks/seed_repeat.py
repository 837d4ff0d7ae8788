"""Runs that repeat by seed: the quickstart config trained twice with one seed, and with more seeds.

Trains ``configs/quickstart.yaml`` (the ResNet-18 baseline) on a synthetic KITTI tree once
per entry of ``--seeds`` (a seed listed twice is trained twice), evaluates each ``best.pt``
on the held-out test drive with the quickstart's protocol (Eigen metrics, Garg crop, 80 m),
and prints one table: per run its seed, abs_rel, rmse, a1, the sum of the final weights, and
whether it is bit-identical to the first run of the same seed; then mean ± std over the
distinct seeds (the spread a reader should expect from the seed alone). Each run trains in
``<out>/run<i>_seed<seed>``: a rerun with the same ``--out`` reads a finished run back and
resumes a killed one (``--resume``, to the same weights), so a long table can be stopped.

    python benchmarks/seed_repeat.py --seeds 0,0,1,2 --out /tmp/seeds
    python benchmarks/seed_repeat.py --seeds 0,0,1,2 --sequences 5 --frames 40 --height 192 --width 640 \
        --overrides train.epochs=12 --threads 1   # the quickstart's own data and budget
        # (12-19 min of training per run on one thread of the shared 2-core machine at load 7-11)

The default size is small (4 drives of 16 frames rendered at 96x320, 4 epochs) so the whole
table takes minutes on 2 CPU cores; it shows repeatability and a seed spread at that budget,
not the quickstart's numbers.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
from pathlib import Path


def _train_and_score(data: Path, out: Path, seed: int, overrides: list[str]) -> dict:
    import torch

    from depthstream.config import EvalConfig, load_config
    from depthstream.data.formats import open_layout
    from depthstream.evaluation.runner import evaluate_offline
    from depthstream.inference.predictor import DepthPredictor
    from depthstream.quickstart import find_config
    from depthstream.training.run import train_experiment

    cfg = load_config(find_config("quickstart.yaml"), [
        f"data.root={data}", f"train.out_dir={out}", f"train.seed={seed}", "train.progress=false",
        "train.device=cpu", *overrides,
    ])
    resume = (out / "last.pt").is_file()  # a finished run is read back, a killed one resumes exactly
    run = train_experiment(cfg, resume=resume)
    seconds = sum(r.get("seconds", 0.0) for r in json.loads((run / "metrics.json").read_text()))
    weights = torch.load(run / "last.pt", weights_only=True)["model"]
    predictor = DepthPredictor.from_checkpoint(run / "best.pt", device="cpu")
    layout = open_layout(cfg.data.format, str(data), depth_source=cfg.data.depth_source)
    eval_cfg = EvalConfig(max_depth=cfg.eval.max_depth, min_depth=cfg.eval.min_depth, crop=cfg.eval.crop)
    mean = evaluate_offline(predictor.predict, layout, layout.split("test"), eval_cfg).accumulator.mean()
    return {"seed": seed, "seconds": seconds, "weights": weights,
            "weight_sum": float(sum(v.double().sum() for k, v in weights.items() if v.is_floating_point())),
            **{k: float(mean[k]) for k in ("abs_rel", "rmse", "a1")}}


def main() -> None:
    """Parse the arguments, render the data once, train and score every seed, print the table."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="0,0,1,2")
    p.add_argument("--out", default="seed_repeat_out")
    p.add_argument("--sequences", type=int, default=4)
    p.add_argument("--frames", type=int, default=16)
    p.add_argument("--height", type=int, default=96)
    p.add_argument("--width", type=int, default=320)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--overrides", nargs="*", default=["train.epochs=4"])
    args = p.parse_args()

    import torch

    from depthstream.data.synth import synthesize

    torch.set_num_threads(args.threads)
    out = Path(args.out)
    data = out / "data"
    if not (data / "splits" / "test_files.txt").is_file():
        synthesize("driving", data, sequences=args.sequences, frames=args.frames, height=args.height,
                   width=args.width, seed=0, progress=False, velodyne=False)
    runs, first = [], {}
    for i, seed in enumerate(int(s) for s in args.seeds.split(",")):
        r = _train_and_score(data, out / f"run{i}_seed{seed}", seed, args.overrides)
        ref = first.setdefault(seed, r)
        r["identical"] = "-" if ref is r else ("yes" if all(torch.equal(r["weights"][k], ref["weights"][k]) for k in ref["weights"]) else "NO")
        runs.append(r)
        print(f"run {i}: seed {seed}, abs_rel {r['abs_rel']:.6f}, identical to the seed's first run: {r['identical']}, "
              f"{r['seconds']:.0f} s training", flush=True)
    print(f"\nmachine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, "
          f"{args.threads} threads; data {args.sequences} x {args.frames} frames at {args.height}x{args.width}; "
          f"overrides {' '.join(args.overrides)}")
    print("\n| run | seed | abs_rel | rmse | a1 | weight sum | identical to the seed's first run | train s |")
    print("|---:|---:|---:|---:|---:|---:|:---:|---:|")
    for i, r in enumerate(runs):
        print(f"| {i} | {r['seed']} | {r['abs_rel']:.6f} | {r['rmse']:.4f} | {r['a1']:.4f} | {r['weight_sum']:.4f} "
              f"| {r['identical']} | {r['seconds']:.0f} |")
    distinct = list(first.values())
    if len(distinct) > 1:
        values = [r["abs_rel"] for r in distinct]
        print(f"\nover {len(distinct)} seeds: abs_rel {statistics.mean(values):.4f} ± {statistics.stdev(values):.4f} "
              f"(std), range {min(values):.4f} … {max(values):.4f}")
    print(f"load average at the end: {', '.join(f'{x:.1f}' for x in os.getloadavg())} "
          f"(above ~{os.cpu_count()} the seconds are contended; the metrics are not)")


if __name__ == "__main__":
    main()
