"""The main job on built-in data (``depthstream quickstart`` / ``make quickstart``).

1. render a small synthetic driving set in the KITTI raw layout;
2. train the per-frame ResNet-18 baseline on the CPU for a few minutes
   (``configs/quickstart.yaml``);
3. evaluate it on the held-out test sequence with the Eigen metrics;
4. write a depth video of that sequence;
5. print the metrics table and where everything was written.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

QUICKSTART_DATA = {"sequences": 5, "frames": 40, "height": 192, "width": 640, "seed": 0}


def find_config(name: str) -> Path:
    """``configs/<name>`` from the working directory, else from the source checkout."""
    for base in (Path.cwd(), Path(__file__).resolve().parents[2]):
        path = base / "configs" / name
        if path.is_file():
            return path
    raise FileNotFoundError(f"config 'configs/{name}' was not found in {Path.cwd()} or the depthstream checkout.")


def run_quickstart(out: str | Path = "quickstart_out", overrides: list[str] | tuple[str, ...] = ()) -> dict:
    """Run the five steps above under ``out``; returns the paths and the test metrics."""
    from depthstream.config import EvalConfig, load_config
    from depthstream.data.formats import open_layout
    from depthstream.data.synth import synthesize
    from depthstream.evaluation.baselines import beats, constant_depth_fn, training_median_depth
    from depthstream.evaluation.runner import evaluate_offline, write_report
    from depthstream.inference.predictor import DepthPredictor
    from depthstream.training.run import train_experiment
    from depthstream.viz import colorize_depth, side_by_side, write_video

    out = Path(out)
    data_root = out / "data"
    run_dir = out / "run"
    cfg = load_config(
        find_config("quickstart.yaml"),
        [f"data.root={data_root}", f"train.out_dir={run_dir}", *overrides],
    )
    t0 = time.time()
    if not (data_root / "splits" / "test_files.txt").is_file():
        print(f"[1/4] rendering {QUICKSTART_DATA['sequences']} synthetic driving sequences into {data_root}", file=sys.stderr)
        synthesize(scene="driving", out=data_root, progress=True, **QUICKSTART_DATA)
    else:
        print(f"[1/4] reusing the synthetic driving data in {data_root}", file=sys.stderr)

    print(f"[2/4] training the ResNet-18 baseline ({cfg.train.epochs} epochs at {cfg.data.height}x{cfg.data.width}) into {run_dir}", file=sys.stderr)
    resume = (run_dir / "last.pt").is_file()
    if resume:
        print("      (found last.pt: resuming)", file=sys.stderr)
    train_experiment(cfg, resume=resume)
    best = run_dir / "best.pt"

    print("[3/4] evaluating on the held-out test sequence", file=sys.stderr)
    predictor = DepthPredictor.from_checkpoint(best)
    layout = open_layout(cfg.data.format, str(data_root), depth_source=cfg.data.depth_source)
    eval_cfg = EvalConfig(max_depth=cfg.eval.max_depth, min_depth=cfg.eval.min_depth, crop=cfg.eval.crop)
    entries = layout.split("test")
    report = write_report(evaluate_offline(predictor.predict, layout, entries, eval_cfg, progress=True), out / "eval")
    constant = training_median_depth(layout, layout.split("train"), eval_cfg.min_depth, eval_cfg.max_depth)
    baseline = evaluate_offline(constant_depth_fn(constant), layout, entries, eval_cfg).accumulator.mean()

    print("[4/4] writing a depth video of the test sequence", file=sys.stderr)
    sequence = entries[0].sequence
    frames = [
        side_by_side([rgb := layout.image(sequence, i), colorize_depth(predictor.predict(rgb))])
        for i in range(layout.num_frames(sequence))
    ]
    video = out / "test_depth.mp4"
    write_video(frames, video, fps=10)
    preview = out / "test_depth_preview.png"
    from PIL import Image

    Image.fromarray(frames[len(frames) // 2]).save(preview)

    print()
    print(report.markdown())
    verdict = "beats" if beats(report.accumulator.mean()["abs_rel"], baseline["abs_rel"]) else "does NOT beat"
    print(f"trivial baseline, a constant {constant:.2f} m (the training frames' median GT): abs_rel "
          f"{baseline['abs_rel']:.3f}, rmse {baseline['rmse']:.3f}, a1 {baseline['a1']:.3f}; the model {verdict} it")
    print()
    print(f"finished in {time.time() - t0:.0f} s")
    print(f"  data:        {data_root}")
    print(f"  run:         {run_dir} (best.pt, last.pt, config.yaml, metrics.json, tb/)")
    print(f"  metrics:     {report.json_path}, {report.markdown_path}")
    print(f"  depth video: {video}")
    print(f"  preview:     {preview}")
    print(f"  the same model under monodepth2's eigen protocol (LiDAR GT, disparity resize): depthstream evaluate {best} --data {data_root}")
    return {"run_dir": run_dir, "video": video, "metrics": report.accumulator.mean(), "preview": preview,
            "baseline_metrics": baseline}
