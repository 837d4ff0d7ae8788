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
  depthstream evaluate runs/quickstart/best.pt --data data/kitti_synth       # monodepth2's eigen protocol (LiDAR GT)
  depthstream evaluate runs/x/best.pt --data /data/kitti --split-dir splits/eigen
  depthstream evaluate runs/x/best.pt --data /data/kitti --split-dir splits/eigen_benchmark --protocol eigen_benchmark
  depthstream evaluate runs/x/best.pt --data /data/kitti --gt camera-z --resize depth   # depthstream's older variant
  depthstream evaluate runs/stereo/best.pt --data data/k/kitti_stereo2015 --format kitti_stereo2015   # + D1-all, EPE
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
    "report": """examples:
  depthstream report runs/quickstart                      # run + its eval_test/ + any reconstruction below it
  depthstream report runs/x/eval_test --out eval.html     # one evaluation
  depthstream report recon --out recon.html               # a reconstruction: 3D view and camera path""",
    "plot": """examples:
  depthstream plot runs/quickstart                        # runs/quickstart/learning_curves.png
  depthstream plot runs/a runs/b --out ab.png             # several runs overlaid""",
    "benchmark": """examples:
  depthstream benchmark                       # ResNet-18 U-Net at 192x640: ms/frame per inference path
  depthstream benchmark --height 96 --width 320 --repeats 5""",
}


def _synth_arguments(p: argparse.ArgumentParser) -> None:
    """The arguments of ``depthstream synth``."""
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
    p.add_argument("--no-gray", action="store_true", help="driving: skip KITTI's grayscale cameras image_00 / image_01")
    p.add_argument("--speed", type=float, default=None, metavar="M_PER_FRAME",
                   help="driving: the drive's mean speed in m per frame (default 1.0; lower = a higher frame rate)")
    p.add_argument("--lowfreq-texture", type=float, default=None, metavar="CONTRAST",
                   help="driving: multiply every material by a low-frequency (metre-scale) pattern of this contrast (default none)")
    p.add_argument("--rotation-scale", type=float, default=None, metavar="FACTOR",
                   help="endoscopy: factor on the endoscope's turning per frame (default 1; 0.25 in configs/endo_recipe_cpu_r25.yaml)")


def _train_arguments(p: argparse.ArgumentParser) -> None:
    """The arguments of ``depthstream train``."""
    p.add_argument("--config", help="YAML config file (see configs/)")
    p.add_argument("overrides", nargs="*", help="key=value overrides, e.g. optim.lr=2e-4")
    p.add_argument("--resume", action="store_true", help="continue from last.pt in train.out_dir")
    p.add_argument("--report", action="store_true", help="also write <run>/report.html (learning curves)")


def _evaluate_arguments(p: argparse.ArgumentParser) -> None:
    """The arguments of ``depthstream evaluate``."""
    p.add_argument("checkpoint")
    p.add_argument("--data", required=True, help="dataset root")
    p.add_argument("--format", default="kitti_raw", choices=["kitti_raw", "kitti_stereo2015", "scared", "cityscapes", "video"])
    p.add_argument("--intrinsics", default=None,
                   help="--format video: fx,fy,cx,cy or a 3x3 text file (default: the training run's data.layout_args)")
    p.add_argument("--split", default="test")
    p.add_argument("--split-dir", default=None, help="folder with <split>_files.txt (default: <data>/splits)")
    p.add_argument("--protocol", default=None, choices=["eigen", "eigen_benchmark"],
                   help="kitti_raw: monodepth2's eval split; eigen: LiDAR GT (forward distance), Garg crop, "
                        "min < gt < max; eigen_benchmark: proj_depth GT, gt > 0, no crop "
                        "(default: eigen, or eigen_benchmark with --depth-source proj_depth / dense)")
    p.add_argument("--depth-source", default=None, choices=["proj_depth", "velodyne", "dense"],
                   help="kitti_raw ground truth (default: the protocol's)")
    p.add_argument("--gt", default="forward", choices=["forward", "camera-z"],
                   help="LiDAR GT depth: the scanner's forward distance (monodepth2's vel_depth) or the camera's z")
    p.add_argument("--lidar-duplicates", default="monodepth2", choices=["monodepth2", "nearest"],
                   help="points sharing a pixel: monodepth2's sub2ind rule, or each pixel's nearest point")
    p.add_argument("--gt-mask", default=None, choices=["range", "positive"],
                   help="scored GT pixels: min < gt < max, or gt > 0 (default: the protocol's; "
                        "gt > 0 for the stereo formats, range for SCARED)")
    p.add_argument("--resize", default="disparity", choices=["disparity", "depth"],
                   help="how the prediction is resized to the GT: its disparity, then inverted (monodepth2), or its depth")
    p.add_argument("--crop", default=None, choices=["garg", "eigen", "none"],
                   help="default: the protocol's for kitti_raw (eigen: garg), none for the other formats")
    p.add_argument("--min-depth", type=float, default=1e-3)
    p.add_argument("--max-depth", type=float, default=None, help="default: 80 (KITTI, metres), 150 (SCARED, mm)")
    p.add_argument("--median-scaling", action=argparse.BooleanOptionalAction, default=None,
                   help="per-image median scaling; default: on for checkpoints of scale-free objectives "
                        "(monocular, endoscopic) and always for SCARED (eq. 14)")
    p.add_argument("--online", action="store_true", help="run whole test sequences frame by frame (recurrent models)")
    p.add_argument("--post-process", action="store_true", help="Godard's flip averaging of the prediction")
    p.add_argument("--ncc", action="store_true", help="also NCC between target and synthesised frames (self-supervised models)")
    p.add_argument("--pose", action="store_true", help="also snippet ATE / RE and the whole-trajectory ATE of the pose net on each test sequence")
    p.add_argument("--pose-protocol", default="af_sfmlearner", choices=["af_sfmlearner", "first_camera_frame"],
                   help="snippet chaining: AF-SfMLearner's evaluate_pose.py (default) or each snippet's trajectory in its first camera")
    p.add_argument("--ncc-form", default="squared", choices=["squared", "signed"],
                   help="local NCC: eq. 13's squared form (default, sign-invariant) or the signed form")
    p.add_argument("--out", default=None, help="where to write metrics.json / metrics.md (default: beside the checkpoint)")
    p.add_argument("--device", default="auto")
    p.add_argument("--report", action="store_true", help="also write <out>/report.html (tables, plots, worst frames)")
    _backend_argument(p)


def _predict_arguments(p: argparse.ArgumentParser) -> None:
    """The arguments of ``depthstream predict``."""
    p.add_argument("checkpoint")
    p.add_argument("input")
    p.add_argument("--out", default=None, help="output folder (default: <input>_depth beside the input)")
    p.add_argument("--raw", default="npy", choices=["npy", "png16"], help="raw depth format")
    p.add_argument("--fps", type=float, default=10.0, help="frame rate of a written video")
    p.add_argument("--post-process", action="store_true", help="Godard's flip averaging of the prediction")
    p.add_argument("--device", default="auto")
    p.add_argument("--rerun", metavar="FILE.rrd", default=None,
                   help="also stream image, depth, colour-mapped depth, point cloud and camera pose into a Rerun recording")
    p.add_argument("--rerun-spawn", action="store_true", help="stream into a Rerun viewer started for it (instead of a file)")
    p.add_argument("--intrinsics", default=None,
                   help="fx,fy,cx,cy at the input resolution for --rerun's point cloud (default: monodepth2's KITTI 0.58 W, 1.92 H)")
    _backend_argument(p)


def _reconstruct_arguments(p: argparse.ArgumentParser) -> None:
    """The arguments of ``depthstream reconstruct``."""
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
    p.add_argument("--report", action="store_true", help="also write <out>/report.html (3D view, camera path)")
    _backend_argument(p)


def _backend_argument(p: argparse.ArgumentParser) -> None:
    """``--backend``: what runs the network (the commands that run one share it)."""
    p.add_argument("--backend", default="auto", choices=["auto", "torch", "onnxruntime", "openvino"],
                   help="what runs the network (default auto: OpenVINO on CPUs, bf16 where native; torch on CUDA)")


def _export_arguments(p: argparse.ArgumentParser) -> None:
    """The arguments of ``depthstream export``."""
    p.add_argument("checkpoint")
    p.add_argument("--out", required=True, help="the .onnx file to write")
    p.add_argument("--height", type=int, default=0, help="input height (default: the training size)")
    p.add_argument("--width", type=int, default=0, help="input width (default: the training size)")


def _report_arguments(p: argparse.ArgumentParser) -> None:
    """The arguments of ``depthstream report``."""
    p.add_argument("folder", help="a run folder (train.out_dir), an evaluation folder or a reconstruction folder")
    p.add_argument("--out", default=None, help="the HTML file to write (default: <folder>/report.html)")
    p.add_argument("--title", default=None, help="page title")


def _plot_arguments(p: argparse.ArgumentParser) -> None:
    """The arguments of ``depthstream plot``."""
    p.add_argument("runs", nargs="+", help="run folders (each with metrics.json); several are overlaid")
    p.add_argument("--out", default=None, help="the PNG (default: <run>/learning_curves.png; learning_curves.png for several runs)")
    p.add_argument("--metric", default="val_abs_rel", help="the validation field of the right panel")


def _benchmark_arguments(p: argparse.ArgumentParser) -> None:
    """The arguments of ``depthstream benchmark``."""
    p.add_argument("--height", type=int, default=192)
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--repeats", type=int, default=10)
    p.add_argument("--encoder", default="resnet18")


def _quickstart_arguments(p: argparse.ArgumentParser) -> None:
    """The arguments of ``depthstream quickstart``."""
    p.add_argument("--out", default="quickstart_out", help="where data, run and outputs go")
    p.add_argument("overrides", nargs="*", help="key=value overrides of configs/quickstart.yaml")


#: ``(sub-command, one-line help, the function that adds its arguments)``, in ``--help`` order
SUBCOMMANDS = (
    ("synth", "Render synthetic scenes into the real KITTI / SCARED on-disk layouts.", _synth_arguments),
    ("train", "Train a model from a YAML config with key=value overrides.", _train_arguments),
    ("evaluate", "Evaluate a checkpoint with the Eigen depth metrics.", _evaluate_arguments),
    ("predict", "Predict depth for an image, a folder of images or a video.", _predict_arguments),
    ("reconstruct", "Fuse depth and poses of a video or dataset sequence into a TSDF mesh, point cloud and trajectory.", _reconstruct_arguments),
    ("export", "Export a checkpoint to ONNX (state as explicit inputs/outputs for recurrent models).", _export_arguments),
    ("report", "Write one self-contained HTML report of a training run, evaluation or reconstruction folder.", _report_arguments),
    ("plot", "Draw learning curves (train / validation loss, validation metric per epoch) of runs as a PNG.", _plot_arguments),
    ("benchmark", "Time the depth network's inference paths on this machine.", _benchmark_arguments),
    ("quickstart", "The main job on built-in data: render, train, evaluate, write a depth video.", _quickstart_arguments),
)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="depthstream",
        description="Learn dense depth from monocular video and turn it into 3D.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="<command>")

    def add(name: str, help_text: str) -> argparse.ArgumentParser:
        p = sub.add_parser(
            name, help=help_text, description=help_text, epilog=EPILOGS.get(name),
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        p.add_argument("--quiet", action="store_true", help="no progress bars (results still go to stdout)")
        return p

    for name, help_text, arguments in SUBCOMMANDS:
        arguments(add(name, help_text))
    return parser


def _synth(args: argparse.Namespace) -> None:
    from depthstream.data.synth import synthesize

    for name in ("sequences", "frames", "height", "width"):
        if getattr(args, name) <= 0:
            raise ValueError(f"--{name} must be a positive number.")
    if args.speed is not None and not (args.speed > 0 and args.scene == "driving"):
        raise ValueError("--speed must be a positive number of metres per frame, for --scene driving.")
    if args.lowfreq_texture is not None and not (0 <= args.lowfreq_texture < 1 and args.scene == "driving"):
        raise ValueError("--lowfreq-texture must be a contrast in [0, 1), for --scene driving.")
    if args.rotation_scale is not None and not (args.rotation_scale >= 0 and args.scene == "endoscopy"):
        raise ValueError("--rotation-scale must be a number >= 0, for --scene endoscopy.")
    if args.cityscapes and (args.stereo2015 or args.scene != "driving"):
        raise ValueError("--cityscapes writes driving scenes only, and not together with --stereo2015.")
    root = synthesize(
        scene=args.scene, out=args.out, sequences=args.sequences, frames=args.frames,
        height=args.height, width=args.width, seed=args.seed, device=args.device,
        layout="cityscapes" if args.cityscapes else ("kitti_stereo2015" if args.stereo2015 else None), velodyne=not args.no_velodyne, progress=not args.quiet, gray=not args.no_gray,
        speed=args.speed, lowfreq_texture=args.lowfreq_texture, rotation_scale=args.rotation_scale,
    )
    print(f"wrote {args.scene} dataset to {root}")
    if not args.cityscapes:
        from depthstream.data.synth.writers import holdout_note

        note = holdout_note(args.sequences, args.frames)
        if note:
            print(note)


def _train(args: argparse.Namespace) -> None:
    from depthstream.config import load_config
    from depthstream.training.run import train_experiment

    cfg = load_config(args.config, args.overrides)
    if args.quiet:
        cfg.train.progress = False
    run_dir = train_experiment(cfg, resume=args.resume)
    print(f"run written to {run_dir} (config.yaml, last.pt, best.pt, metrics.json, tb/)")
    _report_hint(run_dir, args.report)


def _evaluation_protocol(args: argparse.Namespace):
    """``(layout, cfg, entries, protocol summary)`` of ``evaluate``'s options: monodepth2's
    ``--protocol`` for kitti_raw (``evaluation.runner.PROTOCOLS``), no crop for the other
    formats, median scaling as the checkpoint's objective asks unless told."""
    from depthstream.config import EvalConfig
    from depthstream.core.checkpoint import load_checkpoint
    from depthstream.data.formats import open_layout
    from depthstream.data.formats.scared import SCARED_MAX_DEPTH
    from depthstream.evaluation.runner import PROTOCOLS, median_scaling_default, protocol_summary

    kitti_raw, scared = args.format == "kitti_raw", args.format == "scared"
    if args.protocol is None:  # a proj_depth / dense source means monodepth2's benchmark split
        args.protocol = "eigen_benchmark" if args.depth_source in ("proj_depth", "dense") else "eigen"
    # SCARED: AF-SfMLearner's range mask; the stereo formats: monodepth's every GT pixel, no crop
    protocol = PROTOCOLS[args.protocol] if kitti_raw else {"crop": "none", "gt_mask": "range" if scared else "positive"}
    depth_source = args.depth_source or protocol.get("depth_source", "proj_depth")
    lidar = {"velodyne_depth": args.gt.replace("-", "_"), "velodyne_duplicates": args.lidar_duplicates}
    layout = open_layout(args.format, args.data, depth_source=depth_source, split_dir=args.split_dir,
                         **(lidar if kitti_raw else {}), **_video_args(args))
    median = args.median_scaling
    if median is None:
        median = median_scaling_default(load_checkpoint(args.checkpoint))
    cfg = EvalConfig(
        min_depth=args.min_depth,
        max_depth=args.max_depth if args.max_depth is not None else (SCARED_MAX_DEPTH if scared else 80.0),
        crop=args.crop or protocol["crop"],
        median_scaling=median or scared,
        post_process=args.post_process,
        split=args.split,
        gt_mask=args.gt_mask or protocol["gt_mask"],
        resize=args.resize,
    )
    entries = layout.split(args.split)
    if kitti_raw and depth_source == "velodyne" and entries:
        scan = layout.velodyne_path(entries[0].sequence, entries[0].frame)
        if not scan.is_file():
            raise ValueError(
                f"the LiDAR scan '{scan}' is missing: the {args.protocol} protocol scores projected velodyne "
                "scans; pass --protocol eigen_benchmark to score the proj_depth maps instead."
            )
    if kitti_raw:
        gt = f"velodyne {args.gt} ({args.lidar_duplicates} duplicates)" if depth_source == "velodyne" else depth_source
        return layout, cfg, entries, protocol_summary(cfg, args.protocol, gt=gt)
    name = "SCARED (AF-SfMLearner)" if scared else args.format
    return layout, cfg, entries, protocol_summary(cfg, name, gt="the layout's depth")


def _evaluate(args: argparse.Namespace) -> None:
    from depthstream.evaluation.runner import evaluate_offline, evaluate_online, write_report
    from depthstream.inference.predictor import DepthPredictor

    predictor = DepthPredictor.from_checkpoint(
        args.checkpoint, device=args.device, post_process=args.post_process, backend=args.backend
    )
    layout, cfg, entries, summary = _evaluation_protocol(args)
    from depthstream.data.formats import held_out_note

    if args.format == "video":  # one sequence, no split files: every frame is in every split
        print(f"'{args.data}' is one video without held-out frames: its scores are measured on every frame, "
              "including any it was trained on (not a test score).")
    else:
        split_note = held_out_note(layout, args.split)  # refuses a split that holds train / val frames
        if split_note:
            print(split_note)
    from depthstream.report import FrameCollector

    collector = FrameCollector()  # worst frames and a frame strip for the HTML report
    progress = not args.quiet
    out = Path(args.out) if args.out else Path(args.checkpoint).parent / f"eval_{args.split}"
    if entries and layout.depth(entries[0].sequence, entries[0].frame, entries[0].side) is None:
        if not (args.ncc or args.pose):
            raise ValueError(
                f"the dataset at '{args.data}' has no ground-truth depth to evaluate against; "
                "use --ncc (and --pose where it has poses) to score a self-supervised model without it."
            )
        print(f"no ground-truth depth in '{args.data}': depth metrics skipped")
        _self_supervised_metrics(args, predictor, layout, entries, out, progress)
        _report_hint(out, args.report)
        return
    if predictor.output == "stereo_disparity":
        from depthstream.evaluation.stereo import evaluate_stereo

        # each image's own focal length and baseline turn the disparity into depth
        report = evaluate_stereo(predictor, layout, entries, cfg, post_process=args.post_process, progress=progress,
                                on_frame=collector)
    elif args.online or predictor.stateful:
        from depthstream.inference.streaming import Streamer

        streamer = Streamer(predictor.model, input_size=predictor.input_size, device=predictor.device, runner=predictor.runner)
        sequences = sorted({e.sequence for e in entries})
        frames: dict[str, set[int]] = {}
        for e in entries:
            frames.setdefault(e.sequence, set()).add(e.frame)
        step = _at_network_size(streamer.step, predictor.input_size)
        report = evaluate_online(step, streamer.reset, layout, sequences, cfg, frames, progress=progress, on_frame=collector)
    else:
        predict = _at_network_size(predictor.predict, predictor.input_size)
        report = evaluate_offline(predict, layout, entries, cfg, progress=progress, on_frame=collector)
    stereo = predictor.output == "stereo_disparity"
    mode = "stereo" if stereo else ("online" if args.online or predictor.stateful else "offline")
    report.protocol = {**summary, "format": args.format, "split": cfg.split, "post_process": cfg.post_process, "mode": mode}
    write_report(report, out)
    collector.write(out)
    print(report.markdown())
    print(f"metrics written to {report.json_path} and {report.markdown_path}")
    if args.ncc or args.pose:
        _self_supervised_metrics(args, predictor, layout, entries, out, progress)
    _report_hint(out, args.report)


def _report_hint(folder: Path, write: bool) -> None:
    """Write ``<folder>/report.html`` (``--report``) or print the command that writes it."""
    if os.environ.get("RANK", "0") != "0":  # under torchrun only rank 0 writes (and says so)
        return
    if write:
        from depthstream.report import write_html_report

        print(f"report written to {write_html_report(folder)}")
    else:
        print(f"HTML report: depthstream report {folder}")


def _at_network_size(predict, size: tuple[int, int]):
    """``predict`` fed the image already resized to the network's ``size`` (the predictor's own
    ``resize_to_network``), so it returns depth at the network's resolution and the evaluation
    runner resizes it to the ground truth as its protocol says (monodepth2: the disparity)."""
    from depthstream.inference.predictor import resize_to_network, to_tensor_image

    return lambda image: predict(resize_to_network(to_tensor_image(image), size)[0])


def _video_args(args: argparse.Namespace) -> dict:
    """``intrinsics`` for ``--format video``: ``--intrinsics``, else the checkpoint's training data config."""
    if args.format != "video":
        return {}
    if args.intrinsics is not None:
        values = args.intrinsics
        return {"intrinsics": [float(v) for v in values.split(",")] if "," in values else values}
    from depthstream.core.checkpoint import load_checkpoint

    layout_args = (load_checkpoint(args.checkpoint).get("data_config") or {}).get("layout_args") or {}
    if "intrinsics" not in layout_args:
        raise ValueError("--format video needs --intrinsics fx,fy,cx,cy (or a 3x3 text file) at the video's resolution.")
    return {"intrinsics": layout_args["intrinsics"]}


def _self_supervised_metrics(args: argparse.Namespace, predictor, layout, entries, out: Path, progress: bool) -> None:
    """``--ncc`` / ``--pose``: NCC per sequence, ATE / rotation error and TUM files → ``self_supervised.json``."""
    import json

    from depthstream.evaluation.endoscopy import evaluate_ncc, evaluate_pose
    from depthstream.inference.pose import PosePredictor

    pose_fn = PosePredictor.from_checkpoint(args.checkpoint, device=args.device).relative_pose
    out.mkdir(parents=True, exist_ok=True)
    extra: dict = {"held_out": args.format != "video"}  # a video is scored on the frames it trained on
    if args.ncc:
        extra["ncc"] = evaluate_ncc(predictor.predict, pose_fn, layout, entries, form=args.ncc_form, progress=progress)
        extra["ncc_form"] = args.ncc_form
        print(f"NCC ({args.ncc_form} local 9x9) per sequence: " + ", ".join(f"{k}: {v:.4f}" for k, v in extra["ncc"].items()))
    if args.pose:
        extra["pose"] = {}
        for sequence in sorted({e.sequence for e in entries}):
            pose = evaluate_pose(pose_fn, layout, sequence, out_dir=out, protocol=args.pose_protocol, progress=progress)
            extra["pose"][sequence] = pose.as_dict()
            print(pose.summary())
    (out / "self_supervised.json").write_text(json.dumps(extra, indent=2))
    print(f"NCC / pose metrics and TUM trajectories written to {out}")


def _predict(args: argparse.Namespace) -> None:
    from depthstream.inference.files import predict_path
    from depthstream.inference.predictor import DepthPredictor

    rerun = args.rerun or args.rerun_spawn
    if rerun:  # check the Rerun options before any model is loaded
        from depthstream.inference.rerun_stream import parse_intrinsics

        if args.rerun and args.rerun_spawn:
            raise ValueError("give --rerun FILE.rrd or --rerun-spawn, not both.")
        if args.rerun and not args.rerun.endswith(".rrd"):
            raise ValueError(f"--rerun writes a Rerun recording: give a .rrd file, got '{args.rerun}'.")
        intrinsics = parse_intrinsics(args.intrinsics) if args.intrinsics else None
    predictor = DepthPredictor.from_checkpoint(
        args.checkpoint, device=args.device, post_process=args.post_process, backend=args.backend
    )
    logger = _rerun_logger(args, intrinsics) if rerun else None
    try:
        outputs = predict_path(predictor, args.input, args.out, raw_format=args.raw, video_fps=args.fps,
                               progress=not args.quiet, on_frame=logger)
    finally:
        if logger is not None:
            logger.close()
    if logger is not None:
        print(f"streamed {logger.frames} frame(s) to Rerun ({'viewer' if args.rerun_spawn else args.rerun})")
    where = outputs.video or (outputs.colour[0].parent if outputs.colour else outputs.raw[0].parent)
    print(f"wrote {len(outputs.raw)} depth map(s): colour-mapped to {where}, raw ({args.raw}) to {outputs.raw[0].parent}")


def _rerun_logger(args: argparse.Namespace, intrinsics):
    """The Rerun logger of ``predict --rerun`` / ``--rerun-spawn``, with the pose network when the checkpoint has one."""
    from depthstream.inference.rerun_stream import RerunLogger

    pose_fn = None
    try:
        from depthstream.inference.pose import PosePredictor

        pose_fn = PosePredictor.from_checkpoint(args.checkpoint, device=args.device).relative_pose
    except ValueError as err:
        print(f"Rerun: camera pose fixed at the first camera ({err})", file=sys.stderr)
    return RerunLogger("spawn" if args.rerun_spawn else args.rerun, intrinsics=intrinsics, pose_fn=pose_fn)


def _reconstruct(args: argparse.Namespace) -> None:
    from depthstream.reconstruction.pipeline import ReconstructionOptions, reconstruct_from_layout

    if (args.input is None) == (args.data is None):
        raise ValueError("give either --input (a video or a folder of frames) or --data with --sequence.")
    gt_only = args.gt_depth and args.gt_pose
    if args.checkpoint is None and not gt_only:
        raise ValueError("a checkpoint is needed unless both --gt-depth and --gt-pose are given.")
    depth_fn = pose_fn = None
    if args.checkpoint is not None and not args.gt_depth:
        from depthstream.inference.predictor import DepthPredictor

        predictor = DepthPredictor.from_checkpoint(args.checkpoint, device=args.device, backend=args.backend)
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
        options=ReconstructionOptions(
            voxel_size=args.voxel_size, max_depth=args.max_depth, device=args.device, progress=not args.quiet
        ),
    )
    print(
        f"fused {outputs.num_frames} frames of {sequence} ({outputs.num_faces} faces, voxel {outputs.voxel_size:.4g}); "
        f"wrote {outputs.mesh}, {outputs.point_cloud}, {outputs.trajectory}, {outputs.preview}"
    )
    _report_hint(Path(args.out), args.report)


def _export(args: argparse.Namespace) -> None:
    from depthstream.inference.export import export_onnx
    from depthstream.inference.predictor import DepthPredictor

    predictor = DepthPredictor.from_checkpoint(args.checkpoint, device="cpu")
    height = args.height or predictor.input_size[0]
    width = args.width or predictor.input_size[1]
    path = export_onnx(predictor.model, args.out, height, width)
    print(f"wrote {path} (input 'image' 1x3x{height}x{width}; output 'depth')")


def _report(args: argparse.Namespace) -> None:
    from depthstream.report import write_html_report

    print(f"report written to {write_html_report(args.folder, args.out, title=args.title)}")


def _plot(args: argparse.Namespace) -> None:
    from depthstream.viz.curves import load_history, plot_learning_curves

    runs = {}
    for run in args.runs:
        label = Path(run).resolve().name if Path(run).is_dir() else Path(run).resolve().parent.name
        runs[label if label not in runs else str(run)] = load_history(run)
    if args.out:
        out = Path(args.out)
    elif len(args.runs) == 1:
        out = (Path(args.runs[0]) if Path(args.runs[0]).is_dir() else Path(args.runs[0]).parent) / "learning_curves.png"
    else:
        out = Path("learning_curves.png")
    print(f"learning curves written to {plot_learning_curves(runs, out, metric=args.metric)}")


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
    "report": _report,
    "plot": _plot,
}


def _user_errors() -> tuple[type[BaseException], ...]:
    from depthstream.config import ConfigError
    from depthstream.core.checkpoint import CheckpointError
    from depthstream.data.formats.base import DataFormatError
    from depthstream.training.trainer import NonFiniteLossError

    return (ConfigError, DataFormatError, CheckpointError, NonFiniteLossError, FileNotFoundError, KeyError, ValueError)


def _log_to_stderr() -> None:
    """depthstream's INFO log lines (e.g. the inference backend's first-call cost) go to stderr, once."""
    import logging

    logger = logging.getLogger("depthstream")
    if not logger.handlers:
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("depthstream: %(message)s"))
        logger.addHandler(handler)
        logger.setLevel(logging.INFO)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``depthstream`` console script."""
    args = _parser().parse_args(argv)
    _log_to_stderr()
    quiet_before = os.environ.get("TQDM_DISABLE")
    if getattr(args, "quiet", False):
        os.environ["TQDM_DISABLE"] = "1"  # tqdm reads it as the default of disable=; covers every bar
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
    finally:
        if getattr(args, "quiet", False):  # main() may run in-process (tests): leave the environment as found
            if quiet_before is None:
                os.environ.pop("TQDM_DISABLE", None)
            else:
                os.environ["TQDM_DISABLE"] = quiet_before
    return 0


if __name__ == "__main__":
    sys.exit(main())
