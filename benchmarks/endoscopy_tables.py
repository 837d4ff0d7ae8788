"""Tables 2-7 of the endoscopic paper (Zhang et al. 2023) on the built-in synthetic endoscopy data.

Trains the rows of the ablation (Table 5: ``configs/endo_id1.yaml`` .. ``endo_id4.yaml``; ID 4
is the full model, ``configs/endo_full.yaml``, checked to be the same experiment) on one
synthetic SCARED-layout set with the same budget, then evaluates each on the held-out test
sequences the paper's ways (:mod:`depthstream.evaluation.endoscopy`):

* depth (Tables 3 and 5): Abs Rel, Sq Rel, RMSE, RMSE log, δ < 1.25 with per-frame median
  scaling (eq. 14), 150 mm cap, no crop (mm);
* NCC per test sequence (Tables 2 and 6): each test frame against the previous frame warped
  into it with the predicted depth and pose (local 9x9 NCC; 1 = identical);
* pose (Tables 4 and 7), AF-SfMLearner's protocol (``evaluate_pose.py``: the pose of frame k
  in frame k+1, chained over 5-frame snippets): snippet ATE after first-position and scale
  alignment (mm) and snippet RE (rad), mean and std over the snippets of all test sequences,
  and the whole-trajectory ATE (Sim(3)-aligned RMSE, evo's ``--align --correct_scale``; mean
  over the test sequences); TUM trajectories are written under ``<out>/eval/<row>/``.

Trivial baselines (:mod:`depthstream.evaluation.baselines`) head every table: the constant
depth (the training frames' median GT depth; with per-frame median scaling its value does
not matter) with the identity motion, and the same depth with the constant-velocity guess
(the training sequences' mean relative pose). A trained row that does not beat the better
baseline in a column is marked ``(≤ baseline)``.

Data: ``synthesize("endoscopy", ...)`` renders ``--sequences`` sequences of ``--frames`` frames
at ``--height`` x ``--width`` into ``<out>/data`` (reused when the same sizes were rendered
there); this script writes its own splits to ``<out>/data/table_splits``: the last
``--test-sequences`` sequences for test, the one before for validation (best checkpoint by
val abs_rel), the rest for training; every frame with both neighbours is an entry.

Budget: ``--epochs`` epochs of at most ``--steps`` steps (0: whole epochs), batch ``--batch``,
the configs' optimiser (Adam 1e-4, betas (0.9, 0.99); the x0.1 step after epoch 10 applies
only to longer runs), no ImageNet weights. ``--set key=value`` adds config overrides to
every row. Finished rows are cached in ``<out>/results/<row>.json`` (``--fresh`` retrains);
checkpoints are deleted after evaluation unless ``--keep-checkpoints``.

Usage::

    python benchmarks/endoscopy_tables.py --quick                  # smoke run on 64x64 data
    python benchmarks/endoscopy_tables.py --out runs/endo_tables   # 128x160, 6 x 30 frames, 6 epochs
    python benchmarks/endoscopy_tables.py --height 256 --width 320 --epochs 20 --device cuda
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as bench  # noqa: E402  (sibling module: what the table benchmarks share)
from depthstream.config import ExperimentConfig, load_config, to_dict  # noqa: E402
from depthstream.core.device import select_device  # noqa: E402
from depthstream.data.formats.base import SplitEntry
from depthstream.data.formats.scared import ScaredLayout
from depthstream.evaluation.baselines import (
    beats,
    constant_depth_fn,
    constant_pose_fn,
    identity_pose_fn,
    mean_relative_motion,
    training_median_depth,
)
from depthstream.evaluation.endoscopy import (
    SCARED_MAX_DEPTH,
    SCARED_MIN_DEPTH,
    PoseReport,
    evaluate_depth_scared,
    evaluate_ncc,
    evaluate_pose,
)
from depthstream.inference.pose import PosePredictor
from depthstream.inference.predictor import DepthPredictor
from depthstream.inference.speed import machine_description
from depthstream.training.run import train_experiment

CONFIGS = Path(__file__).resolve().parents[1] / "configs"

# (config stem, Table 5 ID, attention module, inter-layer loss, the paper's Table 5 Abs Rel and δ)
ROWS: list[tuple[str, int, bool, bool, float, float]] = [
    ("endo_id1", 1, False, False, 0.109, 0.841),
    ("endo_id2", 2, True, False, 0.109, 0.867),
    ("endo_id3", 3, False, True, 0.087, 0.928),
    ("endo_id4", 4, True, True, 0.051, 0.986),
]
FULL = "endo_full"
DEPTH_COLUMNS = [("abs_rel", "Abs Rel ↓"), ("sq_rel", "Sq Rel ↓"), ("rmse", "RMSE ↓"),
                 ("rmse_log", "RMSE log ↓"), ("a1", "δ<1.25 ↑")]
QUICK = {"sequences": 4, "frames": 6, "height": 64, "width": 64, "epochs": 1, "steps": 2, "batch": 2,
         "test_sequences": 1}


def render_data(root: Path, sequences: int, frames: int, height: int, width: int, seed: int) -> dict:
    """Render the synthetic endoscopy set into ``root`` once; a later call with the same sizes reuses it."""
    return bench.render_once(root, "tables_data.json", "endoscopy", sequences, frames, height, width, seed)


def write_splits(layout: ScaredLayout, split_dir: Path, test_sequences: int) -> dict[str, list[SplitEntry]]:
    """Last ``test_sequences`` sequences test, the one before val, the rest train (frames 1 .. F-2)."""
    from depthstream.data.synth.writers import write_split_files

    names = layout.sequences()
    if len(names) < test_sequences + 2:
        raise ValueError(f"need at least {test_sequences + 2} sequences for train, val and "
                         f"{test_sequences} test sequence(s), got {len(names)}.")
    groups = {"train": names[: -test_sequences - 1], "val": [names[-test_sequences - 1]],
              "test": names[-test_sequences:]}
    splits = {
        split: [SplitEntry(s, f) for s in seqs for f in range(1, layout.num_frames(s) - 1)]
        for split, seqs in groups.items()
    }
    write_split_files(split_dir, splits, frame_offset=1, separator="\t")  # SCARED files number from 1
    return splits


def experiment_key(cfg: ExperimentConfig) -> dict:
    """The config without its name and output folder: equal keys are the same experiment."""
    values = to_dict(cfg)
    values.pop("name")
    values["train"].pop("out_dir")
    return values


def pooled(reports: list[PoseReport]) -> dict[str, float]:
    """Mean and population std over the snippets of several sequences (``F - 2`` snippets each)."""
    weights = [max(r.num_frames - 2, 0) for r in reports]
    total = sum(weights)
    out = {}
    for name in ("ate", "re"):
        means = [getattr(r, f"{name}_mean") for r in reports]
        stds = [getattr(r, f"{name}_std") for r in reports]
        mean = sum(w * m for w, m in zip(weights, means, strict=True)) / total
        second = sum(w * (s * s + m * m) for w, m, s in zip(weights, means, stds, strict=True)) / total
        out[f"{name}_mean"], out[f"{name}_std"] = mean, math.sqrt(max(second - mean * mean, 0.0))
    # the whole-trajectory ATE (Sim(3)-aligned RMSE) is one number per sequence: their mean
    out["trajectory_ate"] = sum(r.trajectory_ate for r in reports) / len(reports)
    return out


def evaluate_row(checkpoint: Path, layout: ScaredLayout, test: list[SplitEntry], out_dir: Path, device: str) -> dict:
    """Depth, NCC and pose of one trained row on the test entries."""
    depth = DepthPredictor.from_checkpoint(checkpoint, device=device)
    pose = PosePredictor.from_checkpoint(checkpoint, device=device)
    report = evaluate_depth_scared(depth.predict, layout, test)
    ncc = evaluate_ncc(depth.predict, pose.relative_pose, layout, test)
    sequences = list(dict.fromkeys(e.sequence for e in test))
    poses = [evaluate_pose(pose.relative_pose, layout, s, out_dir=out_dir) for s in sequences]
    return {
        "depth": report.accumulator.mean(),
        "ncc": ncc,
        "pose": pooled(poses),
        "pose_per_sequence": {p.sequence: {k: getattr(p, k) for k in ("ate_mean", "ate_std", "re_mean", "re_std",
                                                                       "trajectory_ate", "protocol")}
                              for p in poses},
        "trajectories": {p.sequence: {k: str(v) for k, v in p.paths.items()} for p in poses},
    }


def evaluate_baselines(layout: ScaredLayout, splits: dict[str, list[SplitEntry]]) -> list[dict]:
    """The constant-depth predictor with the identity and the constant-velocity pose guesses."""
    depth_value = training_median_depth(layout, splits["train"], SCARED_MIN_DEPTH, SCARED_MAX_DEPTH)
    predict = constant_depth_fn(depth_value)
    train_sequences = list(dict.fromkeys(e.sequence for e in splits["train"]))
    guesses = [("identity motion", identity_pose_fn()),
               ("constant velocity", constant_pose_fn(mean_relative_motion(layout, train_sequences)))]
    report = evaluate_depth_scared(predict, layout, splits["test"])
    sequences = list(dict.fromkeys(e.sequence for e in splits["test"]))
    records = []
    for name, pose_fn in guesses:
        poses = [evaluate_pose(pose_fn, layout, s) for s in sequences]
        records.append({"row": f"baseline: constant depth {depth_value:.1f} mm + {name}", "baseline": True,
                        "eval": {"depth": report.accumulator.mean(),
                                 "ncc": evaluate_ncc(predict, pose_fn, layout, splits["test"]),
                                 "pose": pooled(poses)},
                        "train_seconds": 0.0})
    return records


def _mark(value: float, baselines: list[float], lower_is_better: bool = True, digits: int = 4) -> str:
    """``value`` formatted, with ``(≤ baseline)`` when it does not beat the best baseline."""
    if not baselines:
        return f"{value:.{digits}f}"
    best = min(baselines) if lower_is_better else max(baselines)
    return f"{value:.{digits}f}" + ("" if beats(value, best, lower_is_better) else " (≤ baseline)")


def format_tables(records: list[dict], header: str) -> str:
    """The depth (Tables 3/5), NCC (Tables 2/6) and pose (Tables 4/7) tables as markdown."""
    ids = {stem: (i, att, inter, p_abs, p_a1) for stem, i, att, inter, p_abs, p_a1 in ROWS}
    tick = {True: "✓", False: ""}
    lines = [header, "", "**Depth** (Tables 3, 5; median scaling per frame, 150 mm cap, mm):", "",
             "| ID | Attention | Inter-layer loss | " + " | ".join(h for _, h in DEPTH_COLUMNS)
             + " | paper Abs Rel | paper δ | train s |",
             "|---|:---:|:---:|" + "---:|" * (len(DEPTH_COLUMNS) + 3)]
    base = [r for r in records if r.get("baseline")]
    records = [r for r in records if not r.get("baseline")]
    higher = {"a1"}
    for rec in base:
        m = rec["eval"]["depth"]
        lines.append(f"| {rec['row']} | | | " + " | ".join(f"{m[k]:.3f}" for k, _ in DEPTH_COLUMNS) + " | | | 0 |")
        break  # both baselines share the depth predictor
    for rec in records:
        i, att, inter, p_abs, p_a1 = ids[rec["row"]]
        m = rec["eval"]["depth"]
        cells = [_mark(m[k], [b["eval"]["depth"][k] for b in base], k not in higher, 3) for k, _ in DEPTH_COLUMNS]
        lines.append(f"| {i}{' (full)' if rec.get('full') else ''} | {tick[att]} | {tick[inter]} | "
                     + " | ".join(cells) + f" | {p_abs:.3f} | {p_a1:.3f} | {rec['train_seconds']:.0f} |")
    sequences = list(records[0]["eval"]["ncc"]) if records else (list(base[0]["eval"]["ncc"]) if base else [])
    lines += ["", "**NCC** between each test frame and the previous frame warped into it (Tables 2, 6; "
              "local 9x9, 1 = identical):", "",
              "| ID | " + " | ".join(sequences) + " | mean |", "|---|" + "---:|" * (len(sequences) + 1)]
    def mean_ncc(rec: dict) -> float:
        return sum(rec["eval"]["ncc"][s] for s in sequences) / len(sequences)

    for rec in base + records:
        values = [rec["eval"]["ncc"][s] for s in sequences]
        name = rec["row"] if rec.get("baseline") else ids[rec["row"]][0]
        mean = (f"{mean_ncc(rec):.4f}" if rec.get("baseline")
                else _mark(mean_ncc(rec), [mean_ncc(b) for b in base], lower_is_better=False))
        lines.append(f"| {name} | " + " | ".join(f"{v:.4f}" for v in values) + f" | {mean} |")
    lines += ["", "**Pose** (Tables 4, 7) under AF-SfMLearner's protocol (`evaluate_pose.py`: the pose of "
              "frame k in frame k+1, chained over 5-frame snippets): snippet ATE after first-position and "
              "scale alignment (mm) and snippet RE (rad), mean and std over the snippets of the test "
              "sequences; trajectory ATE: the chained whole trajectory after a Sim(3) (Umeyama) alignment, "
              "RMSE in mm (evo's `--align --correct_scale`), mean over the test sequences:", "",
              "| ID | Snippet ATE | Std | Snippet RE | Std | Trajectory ATE |", "|---|---:|---:|---:|---:|---:|"]
    def trajectory(p: dict) -> float:
        return p.get("trajectory_ate", float("nan"))  # nan: a row cached before the column

    for rec in base + records:
        p = rec["eval"]["pose"]
        if rec.get("baseline"):
            lines.append(f"| {rec['row']} | {p['ate_mean']:.4f} | {p['ate_std']:.4f} | "
                         f"{p['re_mean']:.4f} | {p['re_std']:.4f} | {trajectory(p):.4f} |")
            continue
        ate = _mark(p["ate_mean"], [b["eval"]["pose"]["ate_mean"] for b in base])
        re = _mark(p["re_mean"], [b["eval"]["pose"]["re_mean"] for b in base])
        traj = _mark(trajectory(p), [trajectory(b["eval"]["pose"]) for b in base])
        lines.append(f"| {ids[rec['row']][0]} | {ate} | {p['ate_std']:.4f} | {re} | {p['re_std']:.4f} | {traj} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = bench.table_parser(__doc__,
                                "smoke run: 4 sequences x 6 frames at 64x64, 1 epoch of 2 steps, batch 2")
    parser.add_argument("--out", default="runs/endo_tables", help="data, runs and tables go here")
    parser.add_argument("--height", type=int, default=128)
    parser.add_argument("--width", type=int, default=160)
    parser.add_argument("--sequences", type=int, default=6, help="rendered sequences")
    parser.add_argument("--frames", type=int, default=30, help="frames per sequence")
    parser.add_argument("--test-sequences", type=int, default=2, help="held-out test sequences (the last ones)")
    parser.add_argument("--seed", type=int, default=0, help="render and training seed")
    parser.add_argument("--epochs", type=int, default=6)
    parser.add_argument("--steps", type=int, default=0, help="max steps per epoch (0: whole epochs)")
    parser.add_argument("--batch", type=int, default=4, help="batch size (paper: 4)")
    parser.add_argument("--rows", default="", help="comma-separated config stems (default: every row)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="config override for every row (repeatable), e.g. --set optim.lr=2e-4")
    bench.add_run_options(parser)
    parser.add_argument("--cached-only", action="store_true",
                        help="train nothing: the tables of the baselines and the rows with cached results")
    args = parser.parse_args(argv)
    bench.apply_quick(parser, args, QUICK)
    stems = bench.select_rows(parser, args.rows, [r[0] for r in ROWS])
    if args.threads:
        torch.set_num_threads(args.threads)
    device = str(select_device(args.device))

    out = Path(args.out)
    t0 = time.time()
    data_root = out / "data"
    spec = render_data(data_root, args.sequences, args.frames, args.height, args.width, args.seed)
    layout = ScaredLayout(data_root)
    split_dir = data_root / "table_splits"
    splits = write_splits(layout, split_dir, args.test_sequences)
    common = [
        f"data.root={data_root}", f"data.split_dir={split_dir}", f"data.height={args.height}",
        f"data.width={args.width}", "data.num_workers=0", f"train.epochs={args.epochs}",
        f"train.max_steps_per_epoch={args.steps}", f"train.batch_size={args.batch}", f"train.seed={args.seed}",
        f"train.device={device}", "train.progress=false", *args.set,
    ]
    full_key = experiment_key(load_config(CONFIGS / f"{FULL}.yaml", common + ["train.out_dir=x"]))
    settings = {"common": common, "spec": spec, "code": bench.code_version()}  # rows of other code retrain
    results_dir = out / "results"
    results_dir.mkdir(parents=True, exist_ok=True)
    records = evaluate_baselines(layout, splits)
    for stem in stems:
        cached = results_dir / f"{stem}.json"
        record = bench.cached_record(cached, args.fresh, settings)
        if record is not None:
            records.append(record)
            continue
        if args.cached_only:
            print(f"{stem}: no cached result, left out (--cached-only)")
            continue
        run_dir = out / "runs" / stem
        cfg = load_config(CONFIGS / f"{stem}.yaml", common + [f"train.out_dir={run_dir}"])
        print(f"{stem}: training ({time.time() - t0:.0f} s so far)", flush=True)
        t_row = time.time()
        train_experiment(cfg)
        (run_dir / "last.pt").unlink(missing_ok=True)
        best = run_dir / "best.pt"
        evaluation = evaluate_row(best, layout, splits["test"], out / "eval" / stem, device)
        if not args.keep_checkpoints:
            best.unlink(missing_ok=True)
        record = {"row": stem, "full": experiment_key(cfg) == full_key, "eval": evaluation,
                  "train_seconds": bench.train_seconds(run_dir), "wall_seconds": time.time() - t_row,
                  "settings": settings}
        cached.write_text(json.dumps(record, indent=2))
        m = evaluation["depth"]
        print(f"{stem}: abs_rel {m['abs_rel']:.3f}, δ {m['a1']:.3f}, NCC "
              f"{sum(evaluation['ncc'].values()) / len(evaluation['ncc']):.4f}, ATE {evaluation['pose']['ate_mean']:.4f} "
              f"({record['train_seconds']:.0f} s training)", flush=True)
        records.append(record)

    sizes = {k: len(v) for k, v in splits.items()}
    machine = machine_description(torch.device(device)).replace("\n", "; ")
    steps = f"at most {args.steps} steps" if args.steps else "whole epochs"
    header = "\n".join([
        f"Endoscopic paper tables on synthetic endoscopy data ({spec['sequences']} sequences x {spec['frames']} "
        f"frames at {args.height}x{args.width}, seed {args.seed}; split entries train {sizes['train']}, val "
        f"{sizes['val']}, test {sizes['test']} ({args.test_sequences} test sequence(s)); rendered GT depth and poses).",
        f"Budget per row: {args.epochs} epoch(s) of {steps}, batch {args.batch}, Adam 1e-4 betas (0.9, 0.99), "
        f"frames (t-1, t, t+1), no ImageNet weights{'; overrides: ' + ', '.join(args.set) if args.set else ''}. "
        f"ID 4 is configs/{FULL}.yaml"
        f"{'' if any(r.get('full') for r in records) or 'endo_id4' not in [r['row'] for r in records] else ' (NOT identical here!)'}. "
        "The baseline rows are the constant training-median depth with the identity motion and with "
        "the constant-velocity guess; '(≤ baseline)' marks a trained value that does not beat them.",
        f"Machine: {machine}; device {device}. "
        + ("Rendered from cached rows (--cached-only); 'train s' is each row's own."
           if args.cached_only else f"Total wall time {time.time() - t0:.0f} s."),
    ])
    tables = format_tables(records, header)
    print("\n" + tables)
    bench.write_tables(out, "tables", tables, records)
    return 0


if __name__ == "__main__":
    sys.exit(main())
