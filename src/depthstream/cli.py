"""``depthstream <command>``: parse arguments, build a config, call the library. No logic here.

User errors (a missing file, a bad config value, a corrupt dataset file) print one
sentence and exit with status 2; there is no traceback for them.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

EPILOGS = {
    "synth": """examples:
  depthstream synth --scene driving --out data/kitti_synth --sequences 3 --frames 40 --height 192 --width 640
  depthstream synth --scene driving --out data/kitti_synth --stereo2015      # also a KITTI 2015 stereo tree
  depthstream synth --scene driving --out data/cityscapes_synth --cityscapes # Cityscapes stereo snippets
  depthstream synth --scene endoscopy --out data/scared_synth --sequences 2 --frames 60 --height 256 --width 320""",
    "train": """examples:
  depthstream train --config configs/quickstart.yaml data.root=data/kitti_synth
  depthstream train --config configs/baseline_resnet18.yaml data.root=/data/kitti optim.lr=2e-4 train.epochs=10
  depthstream train --config configs/quickstart.yaml --resume          # continue from last.pt""",
    "evaluate": """examples:
  depthstream evaluate runs/quickstart/best.pt --data data/kitti_synth
  depthstream evaluate runs/x/best.pt --data /data/kitti --split-dir splits/eigen --depth-source velodyne --crop garg
  depthstream evaluate runs/x/best.pt --data /data/kitti --median-scaling    # self-supervised models
  depthstream evaluate runs/x/best.pt --data frames/ --format video --intrinsics 720,720,640,360 --ncc   # no ground truth""",
    "predict": """examples:
  depthstream predict runs/quickstart/best.pt frame.png
  depthstream predict runs/quickstart/best.pt frames/ --raw png16
  depthstream predict runs/quickstart/best.pt drive.mp4 --out drive_depth""",
    "quickstart": """examples:
  depthstream quickstart                      # render, train ~5 min on the CPU, evaluate, write a video
  depthstream quickstart --out /tmp/qs train.epochs=2""",
    "reconstruct": """examples:
  depthstream reconstruct runs/endo/best.pt --input clip.mp4 --intrinsics 1035,1035,640,512 --out recon
  depthstream reconstruct runs/endo/best.pt --data data/scared_synth --format scared --sequence dataset1/keyframe1
  depthstream reconstruct --data data/scared_synth --format scared --sequence dataset1/keyframe1 --gt-depth --gt-pose""",
    "export": """examples:
  depthstream export runs/quickstart/best.pt --out model.onnx     # recurrent models get explicit state inputs/outputs""",
    "benchmark": """examples:
  depthstream benchmark                       # ResNet-18 U-Net at 192x640: ms/frame per inference path
  depthstream benchmark --height 96 --width 320 --repeats 5""",
}


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="depthstream",
        description="Learn dense depth from monocular video and turn it into 3D.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="<command>")

    def add(name: str, help_text: str) -> argparse.ArgumentParser:
        return sub.add_parser(
            name, help=help_text, description=help_text, epilog=EPILOGS.get(name),
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )

    p = add("synth", "Render synthetic scenes into the real KITTI / SCARED on-disk layouts.")
    p.add_argument("--scene", choices=["driving", "endoscopy"], default="driving")
    p.add_argument("--out", required=True, help="output folder (the dataset root)")
    p.add_argument("--sequences", type=int, default=3)
    p.add_argument("--frames", type=int, default=40)
    p.add_argument("--height", type=int, default=192)
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cpu", help="cpu, cuda or auto")
    p.add_argument("--stereo2015", action="store_true", help="driving: also write a KITTI stereo 2015 tree")
    p.add_argument("--cityscapes", action="store_true",
                   help="driving: write Cityscapes stereo snippets (leftImg8bit, rightImg8bit, camera, disparity) instead of KITTI raw")
    p.add_argument("--no-velodyne", action="store_true", help="driving: skip the simulated LiDAR scans")

    p = add("train", "Train a model from a YAML config with key=value overrides.")
    p.add_argument("--config", help="YAML config file (see configs/)")
    p.add_argument("overrides", nargs="*", help="key=value overrides, e.g. optim.lr=2e-4")
    p.add_argument("--resume", action="store_true", help="continue from last.pt in train.out_dir")

    p = add("evaluate", "Evaluate a checkpoint with the Eigen depth metrics.")
    p.add_argument("checkpoint")
    p.add_argument("--data", required=True, help="dataset root")
    p.add_argument("--format", default="kitti_raw", choices=["kitti_raw", "kitti_stereo2015", "scared", "cityscapes", "video"])
    p.add_argument("--intrinsics", default=None,
                   help="--format video: fx,fy,cx,cy or a 3x3 text file (default: the training run's data.layout_args)")
    p.add_argument("--split", default="test")
    p.add_argument("--split-dir", default=None, help="folder with <split>_files.txt (default: <data>/splits)")
    p.add_argument("--depth-source", default="proj_depth", choices=["proj_depth", "velodyne", "dense"])
    p.add_argument("--crop", default=None, choices=["garg", "eigen", "none"], help="default: garg (KITTI), none (SCARED)")
    p.add_argument("--min-depth", type=float, default=1e-3)
    p.add_argument("--max-depth", type=float, default=None, help="default: 80 (KITTI, metres), 150 (SCARED, mm)")
    p.add_argument("--median-scaling", action="store_true", help="per-image median scaling (always on for SCARED, eq. 14)")
    p.add_argument("--online", action="store_true", help="run whole test sequences frame by frame (recurrent models)")
    p.add_argument("--post-process", action="store_true", help="Godard's flip averaging of the prediction")
    p.add_argument("--ncc", action="store_true", help="also NCC between target and synthesised frames (self-supervised models)")
    p.add_argument("--pose", action="store_true", help="also ATE / rotation error of the pose net on each test sequence")
    p.add_argument("--out", default=None, help="where to write metrics.json / metrics.md (default: beside the checkpoint)")
    p.add_argument("--device", default="auto")

    p = add("predict", "Predict depth for an image, a folder of images or a video.")
    p.add_argument("checkpoint")
    p.add_argument("input")
    p.add_argument("--out", default=None, help="output folder (default: <input>_depth beside the input)")
    p.add_argument("--raw", default="npy", choices=["npy", "png16"], help="raw depth format")
    p.add_argument("--fps", type=float, default=10.0, help="frame rate of a written video")
    p.add_argument("--post-process", action="store_true", help="Godard's flip averaging of the prediction")
    p.add_argument("--device", default="auto")

    p = add("reconstruct", "Fuse depth and poses of a video or dataset sequence into a TSDF mesh, point cloud and trajectory.")
    p.add_argument("checkpoint", nargs="?", help="trained model (omit with --gt-depth --gt-pose)")
    p.add_argument("--input", help="a video file or a folder of frames")
    p.add_argument("--intrinsics", help="fx,fy,cx,cy at the input resolution, or a 3x3 text file (with --input)")
    p.add_argument("--data", help="dataset root (instead of --input)")
    p.add_argument("--format", default="scared", choices=["kitti_raw", "scared"])
    p.add_argument("--sequence", help="sequence of the dataset, e.g. dataset1/keyframe1")
    p.add_argument("--gt-depth", action="store_true", help="use the dataset's ground-truth depth")
    p.add_argument("--gt-pose", action="store_true", help="use the dataset's ground-truth poses")
    p.add_argument("--out", default="reconstruction", help="output folder")
    p.add_argument("--stride", type=int, default=1, help="use every n-th frame")
    p.add_argument("--max-frames", type=int, default=0, help="stop after this many frames (0: all)")
    p.add_argument("--voxel-size", type=float, default=None, help="voxel size in the depth unit (default: extent/192)")
    p.add_argument("--max-depth", type=float, default=None, help="ignore depth beyond this")
    p.add_argument("--device", default="auto")

    p = add("export", "Export a checkpoint to ONNX (state as explicit inputs/outputs for recurrent models).")
    p.add_argument("checkpoint")
    p.add_argument("--out", required=True, help="the .onnx file to write")
    p.add_argument("--height", type=int, default=0, help="input height (default: the training size)")
    p.add_argument("--width", type=int, default=0, help="input width (default: the training size)")

    p = add("benchmark", "Time the depth network's inference paths on this machine.")
    p.add_argument("--height", type=int, default=192)
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--repeats", type=int, default=10)
    p.add_argument("--encoder", default="resnet18")

    p = add("quickstart", "The main job on built-in data: render, train, evaluate, write a depth video.")
    p.add_argument("--out", default="quickstart_out", help="where data, run and outputs go")
    p.add_argument("overrides", nargs="*", help="key=value overrides of configs/quickstart.yaml")
    return parser


def _synth(args: argparse.Namespace) -> None:
    from depthstream.data.synth import synthesize

    for name in ("sequences", "frames", "height", "width"):
        if getattr(args, name) <= 0:
            raise ValueError(f"--{name} must be a positive number.")
    if args.cityscapes and (args.stereo2015 or args.scene != "driving"):
        raise ValueError("--cityscapes writes driving scenes only, and not together with --stereo2015.")
    root = synthesize(
        scene=args.scene, out=args.out, sequences=args.sequences, frames=args.frames,
        height=args.height, width=args.width, seed=args.seed, device=args.device,
        layout="cityscapes" if args.cityscapes else ("kitti_stereo2015" if args.stereo2015 else None), velodyne=not args.no_velodyne, progress=True,
    )
    print(f"wrote {args.scene} dataset to {root}")


def _train(args: argparse.Namespace) -> None:
    from depthstream.config import load_config
    from depthstream.training.run import train_experiment

    cfg = load_config(args.config, args.overrides)
    run_dir = train_experiment(cfg, resume=args.resume)
    print(f"run written to {run_dir} (config.yaml, last.pt, best.pt, metrics.json, tb/)")


def _evaluate(args: argparse.Namespace) -> None:
    from depthstream.config import EvalConfig
    from depthstream.data.formats import open_layout
    from depthstream.evaluation.runner import evaluate_offline, evaluate_online, write_report
    from depthstream.inference.predictor import DepthPredictor

    predictor = DepthPredictor.from_checkpoint(args.checkpoint, device=args.device, post_process=args.post_process)
    layout = open_layout(args.format, args.data, depth_source=args.depth_source, split_dir=args.split_dir,
                         **_video_args(args))
    scared = args.format == "scared"
    cfg = EvalConfig(
        min_depth=args.min_depth,
        max_depth=args.max_depth if args.max_depth is not None else (150.0 if scared else 80.0),
        crop=args.crop or ("none" if scared else "garg"),
        median_scaling=args.median_scaling or scared,
        post_process=args.post_process,
        split=args.split,
    )
    entries = layout.split(args.split)
    out = Path(args.out) if args.out else Path(args.checkpoint).parent / f"eval_{args.split}"
    if entries and layout.depth(entries[0].sequence, entries[0].frame, entries[0].side) is None:
        if not (args.ncc or args.pose):
            raise ValueError(
                f"the dataset at '{args.data}' has no ground-truth depth to evaluate against; "
                "use --ncc (and --pose where it has poses) to score a self-supervised model without it."
            )
        print(f"no ground-truth depth in '{args.data}': depth metrics skipped")
        _self_supervised_metrics(args, predictor, layout, entries, out)
        return
    if predictor.output == "stereo_disparity":
        from depthstream.evaluation.stereo import evaluate_stereo

        # each image's own focal length and baseline turn the disparity into depth
        report = evaluate_stereo(predictor, layout, entries, cfg, post_process=args.post_process, progress=True)
    elif args.online or predictor.stateful:
        from depthstream.inference.streaming import Streamer

        streamer = Streamer(predictor.model, input_size=predictor.input_size, device=predictor.device, runner=predictor.runner)
        sequences = sorted({e.sequence for e in entries})
        frames: dict[str, set[int]] = {}
        for e in entries:
            frames.setdefault(e.sequence, set()).add(e.frame)
        report = evaluate_online(streamer.step, streamer.reset, layout, sequences, cfg, frames, progress=True)
    else:
        report = evaluate_offline(predictor.predict, layout, entries, cfg, progress=True)
    write_report(report, out)
    print(report.markdown())
    print(f"metrics written to {report.json_path} and {report.markdown_path}")
    if args.ncc or args.pose:
        _self_supervised_metrics(args, predictor, layout, entries, out)


def _video_args(args: argparse.Namespace) -> dict:
    """``intrinsics`` for ``--format video``: ``--intrinsics``, else the checkpoint's training data config."""
    if args.format != "video":
        return {}
    if args.intrinsics is not None:
        values = args.intrinsics
        return {"intrinsics": [float(v) for v in values.split(",")] if "," in values else values}
    from depthstream.training.checkpoint import load_checkpoint

    layout_args = (load_checkpoint(args.checkpoint).get("data_config") or {}).get("layout_args") or {}
    if "intrinsics" not in layout_args:
        raise ValueError("--format video needs --intrinsics fx,fy,cx,cy (or a 3x3 text file) at the video's resolution.")
    return {"intrinsics": layout_args["intrinsics"]}


def _self_supervised_metrics(args: argparse.Namespace, predictor, layout, entries, out: Path) -> None:
    """``--ncc`` / ``--pose``: NCC per sequence, ATE / rotation error and TUM files → ``self_supervised.json``."""
    import json

    from depthstream.evaluation.endoscopy import evaluate_ncc, evaluate_pose
    from depthstream.inference.pose import PosePredictor

    pose_fn = PosePredictor.from_checkpoint(args.checkpoint, device=args.device).relative_pose
    out.mkdir(parents=True, exist_ok=True)
    extra: dict = {}
    if args.ncc:
        extra["ncc"] = evaluate_ncc(predictor.predict, pose_fn, layout, entries)
        print("NCC per sequence: " + ", ".join(f"{k}: {v:.4f}" for k, v in extra["ncc"].items()))
    if args.pose:
        extra["pose"] = {}
        for sequence in sorted({e.sequence for e in entries}):
            pose = evaluate_pose(pose_fn, layout, sequence, out_dir=out)
            extra["pose"][sequence] = {"ate_mean": pose.ate_mean, "ate_std": pose.ate_std, "re_mean": pose.re_mean}
            print(f"{sequence}: ATE {pose.ate_mean:.4f} ± {pose.ate_std:.4f}, RE {pose.re_mean:.4f} rad")
    (out / "self_supervised.json").write_text(json.dumps(extra, indent=2))
    print(f"NCC / pose metrics and TUM trajectories written to {out}")


def _predict(args: argparse.Namespace) -> None:
    from depthstream.inference.predictor import DepthPredictor, predict_path

    predictor = DepthPredictor.from_checkpoint(args.checkpoint, device=args.device, post_process=args.post_process)
    outputs = predict_path(predictor, args.input, args.out, raw_format=args.raw, video_fps=args.fps)
    where = outputs.video or (outputs.colour[0].parent if outputs.colour else outputs.raw[0].parent)
    print(f"wrote {len(outputs.raw)} depth map(s): colour-mapped to {where}, raw ({args.raw}) to {outputs.raw[0].parent}")


def _reconstruct(args: argparse.Namespace) -> None:
    from depthstream.reconstruction.pipeline import reconstruct_from_layout

    if (args.input is None) == (args.data is None):
        raise ValueError("give either --input (a video or a folder of frames) or --data with --sequence.")
    gt_only = args.gt_depth and args.gt_pose
    if args.checkpoint is None and not gt_only:
        raise ValueError("a checkpoint is needed unless both --gt-depth and --gt-pose are given.")
    depth_fn = pose_fn = None
    if args.checkpoint is not None and not args.gt_depth:
        from depthstream.inference.predictor import DepthPredictor

        predictor = DepthPredictor.from_checkpoint(args.checkpoint, device=args.device)
        depth_fn = predictor.predict
    if args.checkpoint is not None and not args.gt_pose:
        from depthstream.inference.pose import PosePredictor

        pose_fn = PosePredictor.from_checkpoint(args.checkpoint, device=args.device).relative_pose
    if args.input is not None:
        if args.gt_depth or args.gt_pose:
            raise ValueError("--gt-depth and --gt-pose need a dataset (--data), not a video.")
        if args.intrinsics is None:
            raise ValueError("--intrinsics fx,fy,cx,cy (or a 3x3 text file) is needed with --input.")
        from depthstream.data.formats import open_layout

        intrinsics = args.intrinsics
        if "," in intrinsics:
            intrinsics = [float(v) for v in intrinsics.split(",")]
        layout = open_layout("video", args.input, intrinsics=intrinsics)
        sequence = layout.sequences()[0]
    else:
        from depthstream.data.formats import open_layout

        layout = open_layout(args.format, args.data)
        sequence = args.sequence or layout.sequences()[0]
    frame_range = (0, args.max_frames) if args.max_frames > 0 else None
    outputs = reconstruct_from_layout(
        layout, sequence, args.out, use_gt_depth=args.gt_depth, use_gt_pose=args.gt_pose,
        depth_fn=depth_fn, pose_fn=pose_fn, frame_range=frame_range, stride=args.stride,
        voxel_size=args.voxel_size, max_depth=args.max_depth, device=args.device,
    )
    print(
        f"fused {outputs.num_frames} frames of {sequence} ({outputs.num_faces} faces, voxel {outputs.voxel_size:.4g}); "
        f"wrote {outputs.mesh}, {outputs.point_cloud}, {outputs.trajectory}, {outputs.preview}"
    )


def _export(args: argparse.Namespace) -> None:
    from depthstream.inference.export import export_onnx
    from depthstream.inference.predictor import DepthPredictor

    predictor = DepthPredictor.from_checkpoint(args.checkpoint, device="cpu")
    height = args.height or predictor.input_size[0]
    width = args.width or predictor.input_size[1]
    path = export_onnx(predictor.model, args.out, height, width)
    print(f"wrote {path} (input 'image' 1x3x{height}x{width}; output 'depth')")


def _benchmark(args: argparse.Namespace) -> None:
    from depthstream.inference.speed import print_inference_table

    print_inference_table(height=args.height, width=args.width, repeats=args.repeats, encoder=args.encoder)


def _quickstart(args: argparse.Namespace) -> None:
    from depthstream.quickstart import run_quickstart

    run_quickstart(args.out, overrides=args.overrides)


COMMANDS = {
    "synth": _synth,
    "train": _train,
    "evaluate": _evaluate,
    "predict": _predict,
    "reconstruct": _reconstruct,
    "export": _export,
    "benchmark": _benchmark,
    "quickstart": _quickstart,
}


def _user_errors() -> tuple[type[BaseException], ...]:
    from depthstream.config import ConfigError
    from depthstream.data.formats.base import DataFormatError
    from depthstream.training.checkpoint import CheckpointError
    from depthstream.training.trainer import NonFiniteLossError

    return (ConfigError, DataFormatError, CheckpointError, NonFiniteLossError, FileNotFoundError, KeyError, ValueError)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``depthstream`` console script."""
    args = _parser().parse_args(argv)
    try:
        COMMANDS[args.command](args)
    except _user_errors() as err:
        if os.environ.get("DEPTHSTREAM_DEBUG"):
            raise
        message = err.args[0] if isinstance(err, KeyError) and err.args else str(err)
        print(f"depthstream {args.command}: error: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"depthstream {args.command}: interrupted; a training run resumes with --resume.", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
