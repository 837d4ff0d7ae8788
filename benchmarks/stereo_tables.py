"""Tables 1, 2 and D.1-D.5 of "Unsupervised Monocular Depth Estimation Using Atrous Convolutions".

Trains every row's config (``configs/stereo/<row>.yaml``) on the same synthetic stereo data
with the same budget and prints the tables with the paper's columns: the seven Eigen
metrics on the KITTI stereo 2015 layout (disparity GT -> depth with each image's focal
length and baseline, 80 m cap, no crop; :func:`depthstream.evaluation.stereo.evaluate_kitti_stereo2015`),
KITTI 2015's own D1-all (% of GT pixels with disparity error > 3 px and > 5 %, over
``disp_occ_0`` and ``disp_noc_0``, pixel-weighted as the devkit; not in the paper) and the
end-point error (EPE, mean |d_gt - d| in px over the same pixels),
parameters (M, beside the paper's), peak training memory and runtime per epoch. A last
table scores every trained model on dense ground truth (the KITTI raw test split with
``depth_source=dense``: the role Virtual KITTI plays in section 4.6).

Data: ``synthesize("driving", layout="kitti_stereo2015")`` renders ``--sequences`` stereo
sequences of ``--frames`` frames at ``--height`` x ``--width`` into ``<out>/data`` (reused when
the same sizes were rendered there): the last sequence is test (its frame pairs form the KITTI
2015 tree ``<out>/data/kitti_stereo2015``), the one before validation, the rest training.

Budget: ``--epochs`` epochs over the training split at batch ``--batch-size``; the learning
rate follows the paper's rule ``1e-4 x batch / 8`` and its schedule shape (constant for the
first 60 % of the epochs, then halved every 20 %). Rows that are the same experiment (Table
D.1 = Table 1; D.3's 1-1-1-1 = D.2's output stride 32, 1-1-1-1; D.5's 1-1-1-1 = D.2's output
stride 16, 1-1-1-1; Table 2 = those models, evaluated with flip post-processing) are trained
once. Table 2's Cityscapes pretraining is not run here (one dataset budget on this CPU; the
recipe with `--format cityscapes` is in docs/stereo.md).

Trivial baseline: every table starts with the constant-depth predictor (the training split's
median GT depth everywhere, no scaling: :mod:`depthstream.evaluation.baselines`), scored by the
same evaluation; a trained row whose Abs.Rel. does not beat it is marked ``(≤ constant)``.

Columns: ``mem`` is ``torch.cuda.max_memory_allocated`` on a GPU; on the CPU the growth of
the training process's peak resident set (``resource.getrusage(RUSAGE_SELF).ru_maxrss``,
each row in its own process) from just before the model is built to the end of training:
weights, gradients, Adam state, activations and data. ``s/epoch`` is the mean wall time of
the trainer's epochs (without validation). Each row runs in a fresh subprocess; finished rows
are cached in ``<out>/results/<row>-<hash of the experiment>.json`` (``--fresh`` retrains) and checkpoints are
deleted after evaluation unless ``--keep-checkpoints``.

Usage::

    python benchmarks/stereo_tables.py --quick                  # pipeline check (~20 min on 2 cores)
    python benchmarks/stereo_tables.py --out runs/stereo_tables  # 128x256, 8 x 24 frames, 6 epochs
    python benchmarks/stereo_tables.py --tables t1,d3 --height 256 --width 512 --epochs 50 --batch-size 16 --device cuda
"""

from __future__ import annotations

import argparse
import hashlib
import json
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import write_tables  # noqa: E402  (sibling module)

REPO = Path(__file__).resolve().parents[1]
CONFIGS = REPO / "configs" / "stereo"
METRICS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")
#: the KITTI 2015 devkit's numbers beside the depth metrics (``EvaluationReport.extra``)
D1_KEYS = ("d1_all_occ", "d1_all_noc", "epe_occ", "epe_noc")
METRIC_HEADS = ("Abs.Rel.", "Sq.Rel.", "RMSE", "Log RMSE", "δ<1.25", "δ<1.25²", "δ<1.25³")

# table key -> (title, label columns, rows as (config stem, label values), post-process?)
TABLES: dict[str, tuple[str, tuple[str, ...], list[tuple[str, tuple[str, ...]]], bool]] = {
    "t1": (
        "Table 1: baseline [15] at output strides 64, 32, 16, 8",
        ("Stride",),
        [(f"t1_godard_os{s}", (str(s),)) for s in (64, 32, 16, 8)],
        False,
    ),
    "t2": (
        "Table 2: final models (flip post-processing; no Cityscapes pretraining here)",
        ("Model", "Output-stride", "ASPP"),
        [
            ("t2_godard_os64", ("Godard", "64", "-")),
            ("t2_godard_os16", ("Godard", "16", "-")),
            ("t2_ours_a", ("Ours (A)", "16", "1-1-1-1")),
            ("t2_ours_b", ("Ours (B)", "16", "1")),
        ],
        True,
    ),
    "d1": (
        "Table D.1: output stride 8, 16, 32 and 64",
        ("Output-stride",),
        [(f"d1_os{s}", (str(s),)) for s in (8, 16, 32, 64)],
        False,
    ),
    "d2": (
        "Table D.2: ASPP rates at output stride 16 and 32",
        ("Output-stride", "ASPP"),
        [
            (f"d2_os{s}_aspp_{r}", (str(s), r))
            for s in (16, 32)
            for r in ("1-1-1-1", "1-2-3-4", "1-3-5-7")
        ],
        False,
    ),
    "d3": (
        "Table D.3: number of ASPP modules (output stride 32)",
        ("Output-stride", "ASPP"),
        [(f"d3_os32_aspp_{'-'.join(['1'] * n)}", ("32", "-".join(["1"] * n))) for n in range(1, 8)],
        False,
    ),
    "d4": (
        "Table D.4: ASPP after the first ResNet block",
        ("Output-stride", "ASPP"),
        [(f"d4_block1_aspp_{r}", ("32", r)) for r in ("1-1-1-1", "1-6-12-18")],
        False,
    ),
    "d5": (
        "Table D.5: atrous rates inside the ResNet blocks",
        ("Output-stride", "Atrous rates"),
        [
            ("d5_os16_rates_1-1-1-1", ("16", "1-1-1-1")),
            ("d5_os16_rates_1-2-1-2", ("16", "1-2-1-2")),
            ("d5_os64_rates_1-1-1-2", ("64", "1-1-1-2")),
            ("d5_os64_rates_1-2-1-2", ("64", "1-2-1-2")),
        ],
        False,
    ),
}

# the paper's parameter counts (M) and abs rel per row, for comparison
PAPER = {
    "t1_godard_os64": (58.4, 0.1120),
    "t1_godard_os32": (58.4, 0.1048),
    "t1_godard_os16": (58.4, 0.1041),
    "t1_godard_os8": (58.4, 0.1068),
    "t2_godard_os64": (58.4, 0.0970),
    "t2_godard_os16": (58.4, 0.0955),
    "t2_ours_a": (58.4, 0.0927),
    "t2_ours_b": (44.1, 0.0944),
    "d1_os8": (58.4, 0.1068),
    "d1_os16": (58.4, 0.1041),
    "d1_os32": (58.4, 0.1048),
    "d1_os64": (58.4, 0.1120),
    "d2_os16_aspp_1-1-1-1": (58.4, 0.1007),
    "d2_os16_aspp_1-2-3-4": (58.4, 0.1038),
    "d2_os16_aspp_1-3-5-7": (58.4, 0.1058),
    "d2_os32_aspp_1-1-1-1": (58.4, 0.1021),
    "d2_os32_aspp_1-2-3-4": (58.4, 0.1037),
    "d2_os32_aspp_1-3-5-7": (58.4, 0.1055),
    "d3_os32_aspp_1": (44.1, 0.1036),
    "d3_os32_aspp_1-1": (48.9, 0.1027),
    "d3_os32_aspp_1-1-1": (53.6, 0.1020),
    "d3_os32_aspp_1-1-1-1": (58.4, 0.1021),
    "d3_os32_aspp_1-1-1-1-1": (63.3, 0.1014),
    "d3_os32_aspp_1-1-1-1-1-1": (68.0, 0.1024),
    "d3_os32_aspp_1-1-1-1-1-1-1": (72.8, 0.1025),
    "d4_block1_aspp_1-1-1-1": (60.7, 0.1065),
    "d4_block1_aspp_1-6-12-18": (60.7, 0.1108),
    "d5_os16_rates_1-1-1-1": (58.4, 0.1007),
    "d5_os16_rates_1-2-1-2": (58.4, 0.1028),
    "d5_os64_rates_1-1-1-2": (58.4, 0.1110),
    "d5_os64_rates_1-2-1-2": (58.4, 0.1135),
}


# ----------------------------------------------------------------------------- the worker


def run_worker(spec_path: Path) -> None:
    """Train one experiment and evaluate it; writes ``spec["result"]`` (JSON). Runs in its own process."""
    spec = json.loads(spec_path.read_text())
    import torch

    from depthstream.config import load_config
    from depthstream.evaluation.stereo import STEREO_EVAL, evaluate_dense, evaluate_kitti_stereo2015
    from depthstream.inference.predictor import DepthPredictor
    from depthstream.models.depth_net import build_depth_net
    from depthstream.training.run import train_experiment

    cfg = load_config(spec["config"], spec["overrides"])
    with torch.device("meta"):
        params = sum(p.numel() for p in build_depth_net(cfg.model).parameters())
    cuda = torch.cuda.is_available() and spec["device"] != "cpu"
    if cuda:
        torch.cuda.reset_peak_memory_stats()
    rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
    t0 = time.time()
    run = train_experiment(cfg)
    train_seconds = time.time() - t0
    if cuda:
        memory, memory_kind = torch.cuda.max_memory_allocated(), "cuda max_memory_allocated"
    else:
        memory = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss_before) * 1024
        memory_kind = "peak RSS growth"
    history = json.loads((run / "metrics.json").read_text())
    seconds = [h["seconds"] for h in history]
    predictor = DepthPredictor.from_checkpoint(
        run / "best.pt", device=spec["device"], precision="fp32"
    )
    data = Path(spec["data_root"])
    evaluations = {}
    for post in spec["post_process"]:
        kitti = evaluate_kitti_stereo2015(
            predictor, data / "kitti_stereo2015", STEREO_EVAL, post_process=post
        )
        dense = evaluate_dense(predictor, data, STEREO_EVAL, post_process=post)
        evaluations[str(post)] = {
            "kitti2015": kitti.accumulator.mean(),
            "kitti2015_d1": kitti.extra,  # D1-all (occ, noc) and EPE, the KITTI 2015 devkit's
            "kitti2015_images": len(kitti.accumulator),
            "dense": dense.accumulator.mean(),
            "dense_images": len(dense.accumulator),
        }
    result = {
        "config": spec["config"],
        "params": params,
        "memory_bytes": memory,
        "memory_kind": memory_kind,
        "seconds_per_epoch": sum(seconds) / len(seconds),
        "epochs": len(seconds),
        "train_seconds": train_seconds,
        "final_train_loss": history[-1].get("train_loss"),
        "evaluations": evaluations,
    }
    Path(spec["result"]).write_text(json.dumps(result, indent=2))
    if not spec["keep_checkpoints"]:
        for name in ("best.pt", "last.pt"):
            (run / name).unlink(missing_ok=True)


# ----------------------------------------------------------------------------- the driver


def training_key(config: Path, overrides: list[str]) -> str:
    """What makes two rows the same experiment: the config without name, run folder and eval."""
    from depthstream.config import load_config, to_dict

    values = to_dict(load_config(config, overrides))
    values.pop("name")
    values.pop("eval")
    values["train"].pop("out_dir")
    return json.dumps(values, sort_keys=True)


def prepare_data(args: argparse.Namespace, root: Path) -> dict[str, Any]:
    """Render (or reuse) the synthetic stereo data; returns its description."""
    from depthstream.data.formats import open_layout
    from depthstream.data.synth import synthesize

    stamp = {
        "sequences": args.sequences,
        "frames": args.frames,
        "height": args.height,
        "width": args.width,
        "seed": args.seed,
    }
    stamp_path = root / "stamp.json"
    if not (stamp_path.is_file() and json.loads(stamp_path.read_text()) == stamp):
        if root.exists():
            shutil.rmtree(root)
        t0 = time.time()
        synthesize(
            "driving",
            root,
            args.sequences,
            args.frames,
            args.height,
            args.width,
            args.seed,
            layout="kitti_stereo2015",
            velodyne=False,
            progress=True,
        )
        print(f"rendered the data in {time.time() - t0:.0f} s")
        stamp_path.write_text(json.dumps(stamp))
    layout = open_layout("kitti_raw", root, depth_source="dense")
    kitti = open_layout("kitti_stereo2015", root / "kitti_stereo2015")
    return {
        **stamp,
        "train": len(layout.split("train")),
        "val": len(layout.split("val")),
        "test": len(layout.split("test")),
        "kitti2015": len(kitti.sequences()),
    }


def row_overrides(args: argparse.Namespace, data_root: Path, run_dir: Path) -> list[str]:
    """The same budget for every row (see the module docstring)."""
    epochs = args.epochs
    return [
        f"data.root={data_root}",
        f"data.height={args.height}",
        f"data.width={args.width}",
        "data.depth_source=proj_depth",
        f"data.num_workers={args.workers}",
        f"train.epochs={epochs}",
        f"train.batch_size={args.batch_size}",
        f"optim.lr={args.lr if args.lr else 1e-4 * args.batch_size / 8}",
        f"optim.step_start={max(1, round(0.6 * epochs))}",
        f"optim.step_size={max(1, round(0.2 * epochs))}",
        f"train.device={args.device}",
        "train.progress=false",
        f"train.seed={args.seed}",
        f"train.out_dir={run_dir}",
        "train.checkpoint_every=0",
        f"train.max_steps_per_epoch={args.steps}",
    ] + list(args.set)


def constant_baseline(data_root: Path) -> dict[str, Any]:
    """The constant-depth baseline: the training split's median GT depth, scored like the rows."""
    from depthstream.data.formats import open_layout
    from depthstream.evaluation.baselines import training_median_depth
    from depthstream.evaluation.stereo import STEREO_EVAL, evaluate_dense, evaluate_kitti_stereo2015

    raw = open_layout("kitti_raw", data_root, depth_source="dense")
    depth = training_median_depth(raw, raw.split("train"), STEREO_EVAL.min_depth, STEREO_EVAL.max_depth)
    sequence = raw.split("train")[0].sequence
    fx, baseline = float(raw.intrinsics(sequence)[0, 0]), float(raw.stereo(sequence).baseline)
    width = raw.image(sequence, 0).shape[1]
    fraction = fx * baseline / (depth * width)  # the same calibration as every synthetic drive

    def disparity(image: Any) -> Any:
        import numpy as np

        return np.full(image.shape[:2], fraction * image.shape[1] / width, dtype=np.float32)

    kitti = evaluate_kitti_stereo2015(disparity, data_root / "kitti_stereo2015", STEREO_EVAL, post_process=False)
    dense = evaluate_dense(disparity, data_root, STEREO_EVAL, post_process=False)
    return {"depth": depth, "kitti2015": kitti.accumulator.mean(), "kitti2015_d1": kitti.extra or {},
            "dense": dense.accumulator.mean()}


def fmt(value: float | None, digits: int = 4) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def render_tables(
    results: dict[str, dict], selected: list[str], memory_kind: str, baseline: dict | None = None
) -> str:
    """Markdown of the selected tables (and the dense-GT table) from the rows' results, each
    headed by the constant-depth ``baseline`` (:func:`constant_baseline`) when given."""
    out = []

    def abs_rel_cell(value: float | None, reference: float | None) -> str:
        cell = fmt(value)
        if value is not None and reference is not None and not value < reference:
            cell += " (≤ constant)"
        return cell

    mem_head = "Memory (GB, GPU)" if "cuda" in memory_kind else "Memory (GB, RSS)"
    for key in selected:
        title, labels, rows, post = TABLES[key]
        heads = [
            *labels,
            *METRIC_HEADS,
            "D1-all occ (%)",
            "D1-all noc (%)",
            "EPE occ (px)",
            "EPE noc (px)",
            "Params (M)",
            "Paper params (M)",
            "Paper Abs.Rel.",
            mem_head,
            "s/epoch",
        ]
        out += [f"### {title}", "", "| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]
        reference = None
        if baseline is not None:
            b = baseline["kitti2015"]
            reference = b.get("abs_rel")
            name = f"constant depth {baseline['depth']:.1f} m (training median)"
            out.append("| " + " | ".join([name] + [""] * (len(labels) - 1)
                                         + [fmt(b.get(k), 3 if k in ("rmse",) else 4) for k in METRICS]
                                         + [fmt(baseline["kitti2015_d1"].get(k), 2) for k in D1_KEYS]
                                         + ["0", "", "", "", ""]) + " |")
        for stem, label in rows:
            r = results.get(stem)
            if r is None:
                out.append("| " + " | ".join([*label] + ["n/a"] * (len(heads) - len(label))) + " |")
                continue
            m = r["evaluations"][str(post)]["kitti2015"]
            d1 = r["evaluations"][str(post)].get("kitti2015_d1") or {}  # "-" for rows cached before D1
            paper_params, paper_abs_rel = PAPER[stem]
            cells = [
                *label,
                abs_rel_cell(m.get("abs_rel"), reference),
                *(fmt(m.get(k), 3 if k in ("rmse",) else 4) for k in METRICS[1:]),
                *(fmt(d1.get(k), 2) for k in D1_KEYS),
                f"{r['params'] / 1e6:.1f}",
                f"{paper_params:.1f}",
                f"{paper_abs_rel:.4f}",
                f"{r['memory_bytes'] / 1e9:.2f}",
                f"{r['seconds_per_epoch']:.1f}",
            ]
            out.append("| " + " | ".join(cells) + " |")
        out.append("")
    heads = ["Row", "post-processed", *METRIC_HEADS]
    out += [
        "### Dense synthetic ground truth (the role of Virtual KITTI, section 4.6)",
        "",
        "| " + " | ".join(heads) + " |",
        "|" + "---|" * len(heads),
    ]
    seen = set()
    dense_reference = None
    if baseline is not None:
        dense_reference = baseline["dense"].get("abs_rel")
        out.append("| " + " | ".join(["constant depth (training median)", "no",
                                      *(fmt(baseline["dense"].get(k)) for k in METRICS)]) + " |")
    for key in selected:
        for stem, _ in TABLES[key][2]:
            r = results.get(stem)
            post = TABLES[key][3]
            if r is None or (r["config"], post) in seen:
                continue
            seen.add((r["config"], post))
            m = r["evaluations"][str(post)]["dense"]
            out.append(
                "| "
                + " | ".join([stem, "yes" if post else "no", abs_rel_cell(m.get("abs_rel"), dense_reference),
                              *(fmt(m.get(k)) for k in METRICS[1:])])
                + " |"
            )
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--quick",
        action="store_true",
        help="pipeline check: 3 sequences x 6 frames at 128x128, one step of batch 2 per row "
        "(the numbers mean nothing)",
    )
    parser.add_argument(
        "--out", default=str(REPO / "runs" / "stereo_tables"), help="work and output folder"
    )
    parser.add_argument(
        "--height",
        type=int,
        default=128,
        help="training/data height; >= 128 so output stride 64 leaves a 2-row map (default 128)",
    )
    parser.add_argument(
        "--width", type=int, default=None, help="training/data width (default 256; --quick: 128)"
    )
    parser.add_argument(
        "--tables", default=",".join(TABLES), help=f"comma-separated subset of {','.join(TABLES)}"
    )
    parser.add_argument(
        "--sequences", type=int, default=8, help="synthetic sequences (last: test, one before: val)"
    )
    parser.add_argument("--frames", type=int, default=24, help="frames per sequence")
    parser.add_argument("--epochs", type=int, default=6)
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument(
        "--steps", type=int, default=0, help="at most this many steps per epoch (0: whole epochs)"
    )
    parser.add_argument(
        "--lr",
        type=float,
        default=0.0,
        help="learning rate (default: the paper's 1e-4 x batch / 8)",
    )
    parser.add_argument("--workers", type=int, default=0, help="data loader workers")
    parser.add_argument("--device", default="auto", help="auto, cpu or cuda")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="extra config override (repeatable)",
    )
    parser.add_argument(
        "--fresh", action="store_true", help="retrain rows whose results are cached"
    )
    parser.add_argument("--keep-checkpoints", action="store_true")
    parser.add_argument(
        "--cached-only",
        action="store_true",
        help="train nothing: print the tables from the cached rows (the others show n/a)",
    )
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        run_worker(Path(args.worker))
        return 0
    if args.quick:
        args.sequences, args.frames, args.epochs, args.batch_size, args.steps = 3, 6, 1, 2, 1
    if args.width is None:
        args.width = 128 if args.quick else 256
    selected = [t.strip() for t in args.tables.split(",") if t.strip()]
    unknown = [t for t in selected if t not in TABLES]
    if unknown:
        parser.error(f"unknown table(s) {', '.join(unknown)}; choose from {', '.join(TABLES)}.")
    if args.height < 128 or args.height % 64 or args.width % 64:
        parser.error(
            "--height must be >= 128 and height and width multiples of 64 (output stride 64)."
        )

    import torch

    from depthstream.inference.speed import machine_description

    device = (
        "cuda"
        if args.device == "auto" and torch.cuda.is_available()
        else ("cpu" if args.device == "auto" else args.device)
    )
    args.device = device
    out = Path(args.out)
    (out / "results").mkdir(parents=True, exist_ok=True)
    started = time.time()
    data = prepare_data(args, out / "data")

    # one training per distinct experiment, evaluated with every post-processing flag it needs
    experiments: dict[str, dict[str, Any]] = {}
    stem_to_key: dict[str, str] = {}
    for key in selected:
        for stem, _ in TABLES[key][2]:
            config = CONFIGS / f"{stem}.yaml"
            overrides = row_overrides(args, out / "data", out / "runs" / stem)
            tkey = training_key(config, overrides)
            exp = experiments.setdefault(
                tkey, {"stem": stem, "config": config, "overrides": overrides, "post": set()}
            )
            exp["post"].add(TABLES[key][3])
            stem_to_key[stem] = tkey

    results: dict[str, dict] = {}
    for n, (tkey, exp) in enumerate(experiments.items(), start=1):
        # cached by experiment (not by row name): a table subset reuses what another run trained
        digest = hashlib.sha1(tkey.encode()).hexdigest()[:12]
        result_path = out / "results" / f"{exp['stem']}-{digest}.json"
        if not result_path.is_file():
            result_path = next(iter((out / "results").glob(f"*-{digest}.json")), result_path)
        cached = (
            json.loads(result_path.read_text())
            if result_path.is_file() and not args.fresh
            else None
        )
        missing = cached is None or any(str(p) not in cached["evaluations"] for p in exp["post"])
        if missing and args.cached_only:
            print(f"[{n}/{len(experiments)}] {exp['stem']}: no cached result (n/a)", flush=True)
            continue
        if missing:
            spec = {
                "config": str(exp["config"]),
                "overrides": exp["overrides"],
                "data_root": str(out / "data"),
                "post_process": sorted(exp["post"]),
                "device": device,
                "result": str(result_path),
                "keep_checkpoints": args.keep_checkpoints,
            }
            spec_path = result_path.with_suffix(".spec.json")
            spec_path.write_text(json.dumps(spec, indent=2))
            t0 = time.time()
            print(f"[{n}/{len(experiments)}] training {exp['stem']} ...", flush=True)
            subprocess.run(
                [sys.executable, __file__, "--worker", str(spec_path)], check=True, cwd=REPO
            )
            cached = json.loads(result_path.read_text())
            print(
                f"    done in {time.time() - t0:.0f} s (train {cached['train_seconds']:.0f} s)",
                flush=True,
            )
        exp["result"] = cached
    for stem, tkey in stem_to_key.items():
        if "result" in experiments[tkey]:
            results[stem] = experiments[tkey]["result"]

    memory_kind = next(iter(results.values()))["memory_kind"] if results else ""
    steps = data["train"] // args.batch_size
    steps = min(steps, args.steps) if args.steps else steps
    header = [
        "## Stereo tables (atrous-convolution paper) as measured here",
        "",
        "```",
        machine_description(torch.device(device)),
        "```",
        "",
        f"Data: synthetic driving stereo, {data['sequences']} sequences x {data['frames']} frames at "
        f"{data['height']}x{data['width']} (train {data['train']}, val {data['val']} pairs; test: "
        f"{data['kitti2015']} KITTI-2015-layout images, {data['test']} dense-GT frames).",
        f"Budget per row: {args.epochs} epoch(s) x {steps} steps at batch {args.batch_size}, "
        f"lr {args.lr or 1e-4 * args.batch_size / 8:g}, device {device}; memory = {memory_kind}. "
        f"Distinct trainings: {len(experiments)} ({len({r['config'] for r in results.values()})} with results). "
        + ("Rendered from cached rows (--cached-only)." if args.cached_only
           else f"Total wall time: {time.time() - started:.0f} s."),
        "Protocol of every table (`STEREO_EVAL`): the KITTI 2015 layout's `disp_noc_0` turned into depth "
        "with each image's focal length and baseline, every pixel with GT (gt > 0), prediction clamped to "
        "1e-3..80 m, no crop, no median scaling; D1-all and EPE over `disp_occ_0` / `disp_noc_0` summed over "
        "the images as the KITTI 2015 devkit does. The dense table: the same on the test drive's dense "
        "`proj_depth`.",
        "",
    ]
    baseline = constant_baseline(out / "data")
    text = "\n".join(header) + "\n" + render_tables(results, selected, memory_kind, baseline)
    print(text)
    write_tables(out, "stereo_tables", text, {"data": data, "baseline": baseline, "results": results})
    return 0


if __name__ == "__main__":
    sys.exit(main())
