"""Table 1 of the recurrent-attention paper on the built-in synthetic driving data.

Trains every row of the paper's Table 1 (``configs/recurrent/*.yaml``) on one synthetic
KITTI-raw set with the same budget, evaluates each online on the held-out test sequence
(``depthstream evaluate CKPT --data ROOT --online``: complete sequences frame by frame,
carrying the state, the Eigen metrics of the baseline, Garg crop, 80 m cap) and prints
Table 1 as markdown with the machine, the budget and the data size.

1. **Data**: ``synthesize("driving", ...)`` renders ``--sequences`` sequences of
   ``--frames`` frames at ``--height`` x ``--width`` into ``<out>/data`` (reused when the
   same sizes were rendered there before). Splits hold out whole sequences: the last for
   test, the one before it for validation, the rest for training. Ground truth: the
   renderer's dense ``proj_depth`` (no LiDAR simulation, which dominates render time).
2. **Baseline** first (per-frame, batch ``--frame-batch``); its ``best.pt`` is the
   ``model.init_from`` of every "+ weights" row (encoder and decoder copied exactly).
3. **Recurrent rows**: clips of ``--clip-length`` frames, batch ``--clip-batch``, and the
   paper's two-stage strategy inside the same budget: stage 1 trains ``--epochs`` minus
   ``--stage2-epochs`` epochs with a learnable initial state; stage 2 continues from the
   stage-1 ``best.pt`` (every part: encoder, recurrent block with its ``h0``, decoder) for
   ``--stage2-epochs`` epochs with ``h0`` frozen (``h0_trainable: false``). One epoch of
   clips covers the training frames once, as one epoch of the baseline does, so every row
   sees the same frames the same number of times.

4. **Training seeds** (``--train-seeds 0,1,2``): the data is rendered once with ``--seed``;
   every listed seed trains every requested row (the "+ weights" rows from the baseline of
   the same seed), under ``<out>/runs/seed<N>/`` with its results cached in
   ``<out>/results/seed<N>/`` (the seed is part of the cache key). After the per-seed tables
   comes one with each metric's mean ± std (sample, n - 1) over the seeds and, per row, whether
   its difference from the Baseline exceeds the spread: ``|Δmean| > std_row + std_baseline``
   (``_common.seed_spread``), for RMSE, Abs Rel and δ<1.25.

Checkpoint sizes add up (model + Adam state, 60-230 MB each): ``last.pt`` files and
consumed stage-1 checkpoints are deleted unless ``--keep-checkpoints``. Finished rows are
cached in ``<out>/results/<row>.json`` and reused by a later run with the same settings
and the same network and code (a row whose config changed its bottleneck, or which other
library code or configs trained — ``code_version``: a hash of ``src/`` and ``configs/`` — is retrained)
(``--fresh`` retrains).

Usage::

    python benchmarks/recurrent_table1.py --quick                 # smoke run, 11 min on 2 busy cores
    python benchmarks/recurrent_table1.py --out runs/table1       # 96x320, 8 x 60 frames, 20 epochs
    python benchmarks/recurrent_table1.py --epochs 10 --rows baseline,convgru,convgru_weights_mod3_elu
    python benchmarks/recurrent_table1.py --height 192 --width 640 --device cuda
    python benchmarks/recurrent_table1.py --rows baseline,convgru_weights_mod3 --train-seeds 0,1,2
    python benchmarks/recurrent_table1.py --rows baseline,convgru_weights_mod3_residual --finetune-lr 3e-5 \
        --train-seeds 0,1,2                                       # docs/recurrent.md's fixed recipe
    python benchmarks/recurrent_table1.py --sequences 9 --test-sequences 3 --checkpoint last --clip-length 16 \
        --rows baseline,convgru_weights_mod3_residual --finetune-lr 3e-5 --train-seeds 0,1,2  # issue 17 (docs)

Every table starts with the constant-depth row (the training median, :func:`constant_record`); with
``--train-seeds`` the paired per-seed differences from the baseline follow (:func:`paired_table`).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as bench  # noqa: E402  (sibling module: what the table benchmarks share)
from depthstream.config import ExperimentConfig, load_config  # noqa: E402
from depthstream.evaluation.metrics import METRIC_NAMES  # noqa: E402
from depthstream.inference.speed import machine_description  # noqa: E402
from depthstream.training.run import train_experiment  # noqa: E402

CONFIGS = Path(__file__).resolve().parents[1] / "configs" / "recurrent"

# (config stem, Table 1 row name, the paper's RMSE), in the paper's order
ROWS: list[tuple[str, str, float]] = [
    ("baseline", "Baseline", 4.397),
    ("convlstm", "convLSTM", 4.536),
    ("convlstm_weights", "convLSTM + weights", 4.181),
    ("convlstm_weights_mod1", "convLSTM + weights + mod. 1", 4.203),
    ("convlstm_weights_mod2", "convLSTM + weights + mod. 2", 4.205),
    ("convlstm_weights_mod3", "convLSTM + weights + mod. 3", 4.168),
    ("convgru", "convGRU", 4.437),
    ("convgru_weights", "convGRU + weights", 4.188),
    ("convgru_weights_mod1", "convGRU + weights + mod. 1", 4.210),
    ("convgru_weights_mod2", "convGRU + weights + mod. 2", 4.211),
    ("convgru_weights_mod3", "convGRU + weights + mod. 3", 4.196),
    ("convgru_weights_mod3_elu", "convGRU + weights + mod. 3 + ELU", 4.104),
    # not in the paper (no paper RMSE): mod. 3 with a residual start (Z_t + zero-initialised 1x1 conv)
    ("convgru_weights_mod3_residual", "convGRU + weights + mod. 3, residual start", float("nan")),
]
#: the trivial row heading every table (:func:`constant_record`), not trained, not a --rows choice
CONSTANT = ("constant", "Constant depth (training median)", float("nan"))
# the table's columns: (metrics.json key, header), the paper's Table 2 order
COLUMNS = [
    ("rmse", "RMSE ↓"), ("rmse_log", "RMSE log ↓"), ("abs_rel", "Abs Rel ↓"), ("sq_rel", "Sq Rel ↓"),
    ("a1", "δ<1.25 ↑"), ("a2", "δ<1.25² ↑"), ("a3", "δ<1.25³ ↑"),
]
assert {k for k, _ in COLUMNS} == set(METRIC_NAMES)


#: ``evaluate`` options of Table 1's protocol, depthstream's dense-GT variant of the Eigen protocol
#: (not ``evaluate``'s default, monodepth2's LiDAR ``eigen``): proj_depth GT in 1e-3 < gt < 80 m,
#: Garg crop, the prediction's depth resized to the GT
DENSE_GT_PROTOCOL = ["--depth-source", "proj_depth", "--gt-mask", "range", "--crop", "garg", "--resize", "depth",
                     "--min-depth", "1e-3", "--max-depth", "80"]

QUICK = {"sequences": 3, "frames": 12, "epochs": 2, "clip_length": 4, "clip_batch": 2, "frame_batch": 4,
         "height": 64, "width": 192}


def stage2_overrides(stage1_checkpoint: str | Path, out_dir: str | Path, epochs: int) -> list[str]:
    """``key=value`` overrides that turn a recurrent row's config into its training stage 2.

    Start from every part of the stage-1 checkpoint and freeze the learnt initial state: it
    is still used at the start of every sequence, no longer trained.
    """
    return [
        f"model.init_from={stage1_checkpoint}",
        "model.init_parts=[encoder,bottleneck,decoder]",
        "model.bottleneck_args.h0_trainable=false",
        f"train.out_dir={out_dir}",
        f"train.epochs={epochs}",
    ]


def train_stage2(cfg: ExperimentConfig) -> Path:
    """:func:`train_experiment` of a stage-2 config (see :func:`stage2_overrides`); returns the run dir."""
    return train_experiment(cfg)


def render_data(root: Path, sequences: int, frames: int, height: int, width: int, seed: int) -> dict:
    """Render the synthetic driving set into ``root`` once; a later call with the same sizes reuses it."""
    return bench.render_once(root, "table1_data.json", "driving", sequences, frames, height, width, seed,
                       spec_extra={"depth": "proj_depth (dense)"}, velodyne=False)


def hold_out(split_dir: Path, val: int, test: int) -> None:
    """Rewrite ``split_dir``'s split files so that the last ``test`` rendered sequences are the
    test split, the ``val`` before them the validation split and the rest training (idempotent).

    The renderer's files (train, val, test, in render order) hold out one sequence for each;
    every sequence keeps its entries, only its split changes.
    """
    from depthstream.data.formats.base import SplitEntry
    from depthstream.data.synth.writers import write_split_files

    entries: dict[str, list[SplitEntry]] = {}
    current: dict[str, list[str]] = {}
    for split in ("train", "val", "test"):
        for line in (split_dir / f"{split}_files.txt").read_text().splitlines():
            sequence, frame, side = line.split()
            entries.setdefault(sequence, []).append(SplitEntry(sequence, int(frame), side))
            if sequence not in current.setdefault(split, []):
                current[split].append(sequence)
    names = list(entries)
    if len(names) < val + test + 1:
        raise ValueError(f"'{split_dir}' holds {len(names)} sequences, fewer than --val-sequences {val} + "
                         f"--test-sequences {test} + 1 for training.")
    n_train = len(names) - val - test
    roles = {"train": names[:n_train], "val": names[n_train:n_train + val], "test": names[n_train + val:]}
    if all(current[split] == seqs for split, seqs in roles.items()):
        return  # already held out so: a run reading these files in parallel sees them unchanged
    write_split_files(split_dir, {split: [e for name in seqs for e in entries[name]]
                                  for split, seqs in roles.items()})


def constant_record(data_root: Path) -> dict:
    """The trivial row: the training split's median GT depth everywhere, scored on the test split
    with Table 1's protocol (:data:`DENSE_GT_PROTOCOL`, no median scaling)."""
    from depthstream.config import EvalConfig
    from depthstream.data.formats import open_layout
    from depthstream.evaluation.baselines import constant_depth_fn, training_median_depth
    from depthstream.evaluation.runner import evaluate_offline

    layout = open_layout("kitti_raw", str(data_root), depth_source="proj_depth")
    cfg = EvalConfig(min_depth=1e-3, max_depth=80.0, crop="garg", gt_mask="range", resize="depth", split="test")
    depth = training_median_depth(layout, layout.split("train"), cfg.min_depth, cfg.max_depth)
    metrics = evaluate_offline(constant_depth_fn(depth), layout, layout.split("test"), cfg).accumulator.mean()
    return {"row": "constant", "metrics": metrics, "train_seconds": 0.0, "depth": depth}


def evaluate_online_cli(checkpoint: Path, data_root: Path, out_dir: Path, device: str) -> dict[str, float]:
    """``depthstream evaluate CKPT --data ROOT --online``; returns the ``all`` metrics of its metrics.json."""
    from depthstream.cli import main as cli_main

    argv = ["evaluate", str(checkpoint), "--data", str(data_root), "--online", "--out", str(out_dir),
            "--device", device, *DENSE_GT_PROTOCOL]
    captured = io.StringIO()
    with contextlib.redirect_stdout(captured), contextlib.redirect_stderr(captured):
        code = cli_main(argv)
    if code != 0:
        raise RuntimeError(f"depthstream {' '.join(argv)} failed:\n{captured.getvalue()}")
    return json.loads((out_dir / "metrics.json").read_text())["all"]


def _tidy(run_dir: Path, keep_best: bool) -> None:
    (run_dir / "last.pt").unlink(missing_ok=True)
    if not keep_best:
        (run_dir / "best.pt").unlink(missing_ok=True)


def _network_args(stem: str) -> dict:
    """The network a row's config builds (encoder, bottleneck and its args), for the result cache."""
    model = load_config(CONFIGS / f"{stem}.yaml").model
    return json.loads(
        json.dumps(
            {"encoder": model.encoder, "bottleneck": model.bottleneck, "args": model.bottleneck_args}
        )
    )


def run_row(
    stem: str, args: argparse.Namespace, common: list[str], data_root: Path, baseline_ckpt: Path | None,
    tag: str = "",
) -> dict:
    """Train one Table 1 row (both stages for recurrent rows), evaluate it online; returns its record.

    ``tag`` (e.g. ``seed1``) puts its runs and evaluation under ``<out>/runs/<tag>/``, ``<out>/eval/<tag>/``.
    """
    out = Path(args.out)
    runs, evals = out / "runs" / tag, out / "eval" / tag
    config = CONFIGS / f"{stem}.yaml"
    run_dir = runs / stem
    cfg = load_config(config, common)
    recurrent = cfg.data.sequence_length > 1
    stage2 = args.stage2_epochs if recurrent else 0
    stage1_epochs = args.epochs - stage2
    overrides = [*common, f"train.out_dir={run_dir}", f"train.epochs={stage1_epochs}"]
    if recurrent:
        overrides += [f"data.sequence_length={args.clip_length}", f"train.batch_size={args.clip_batch}"]
    else:
        overrides += [f"train.batch_size={args.frame_batch}"]
    if cfg.model.init_from:
        if baseline_ckpt is None:
            raise ValueError(f"row '{stem}' preloads the baseline: run the 'baseline' row first.")
        overrides.append(f"model.init_from={baseline_ckpt}")
    finetune = [f"optim.lr={args.finetune_lr}"] if args.finetune_lr is not None else []
    if cfg.model.init_from:
        overrides += finetune  # stage 1 of a "+ weights" row starts from the trained baseline
    t0 = time.time()
    train_experiment(load_config(config, overrides))
    seconds = bench.train_seconds(run_dir)
    final = run_dir / f"{args.checkpoint}.pt"
    if stage2 > 0:
        stage2_dir = runs / f"{stem}_stage2"
        train_stage2(load_config(config, overrides + stage2_overrides(final, stage2_dir, stage2) + finetune))
        seconds += bench.train_seconds(stage2_dir)
        _tidy(run_dir, keep_best=args.keep_checkpoints)
        final = stage2_dir / f"{args.checkpoint}.pt"
        run_dir = stage2_dir
    metrics = evaluate_online_cli(final, data_root, evals / stem, args.device)
    keep = args.keep_checkpoints or stem == "baseline"
    if not args.keep_checkpoints:
        for name in ("last.pt", "best.pt"):
            if (run_dir / name) != final or not keep:
                (run_dir / name).unlink(missing_ok=True)
    return {"row": stem, "metrics": metrics, "train_seconds": seconds, "wall_seconds": time.time() - t0,
            "stage1_epochs": stage1_epochs, "stage2_epochs": stage2, "checkpoint": str(final)}


def format_table(records: list[dict], header: str) -> str:
    """Table 1 as markdown: one line per row with the seven metrics, the paper's RMSE and the training time."""
    names = {stem: (name, rmse) for stem, name, rmse in [CONSTANT, *ROWS]}
    lines = [header, "", "| Method | " + " | ".join(h for _, h in COLUMNS) + " | paper RMSE | train s |",
             "|---|" + "---:|" * (len(COLUMNS) + 2)]
    for rec in records:
        name, paper = names[rec["row"]]
        m = rec["metrics"]
        values = " | ".join(f"{m[k]:.3f}" for k, _ in COLUMNS)
        paper_rmse = "-" if paper != paper else f"{paper:.3f}"  # nan: a row the paper does not have
        lines.append(f"| {name} | {values} | {paper_rmse} | {rec['train_seconds']:.0f} |")
    return "\n".join(lines)


def finetune_lr(stem: str, args: argparse.Namespace) -> float | None:
    """The ``--finetune-lr`` a row trains some stage with (None: every stage at ``--lr``)."""
    cfg = load_config(CONFIGS / f"{stem}.yaml")
    uses = cfg.model.init_from or (cfg.data.sequence_length > 1 and args.stage2_epochs > 0)
    return args.finetune_lr if uses else None


def train_rows(stems: list[str], args: argparse.Namespace, common: list[str], data_root: Path,
               settings: dict, tag: str, t0: float) -> list[dict]:
    """Train (or read from the cache) every row of ``stems`` with one training seed; their records.

    ``tag`` (empty, or ``seed<N>`` with ``--train-seeds``) names the sub-folder of the runs, the
    evaluations and the cached results, so that each training seed has its own baseline.
    """
    out = Path(args.out)
    results_dir = out / "results" / tag
    results_dir.mkdir(parents=True, exist_ok=True)
    baseline_ckpt = out / "runs" / tag / "baseline" / f"{args.checkpoint}.pt"
    records = []
    for stem in stems:
        cached = results_dir / f"{stem}.json"
        network = _network_args(stem)
        # a record from before the network check has no "network"; one whose config has since
        # changed the network (e.g. its widths) is retrained
        also = {"network": network, **({"finetune_lr": finetune_lr(stem, args)} if stem != "baseline" else {})}
        record = bench.cached_record(cached, args.fresh, settings, **also)
        if record is not None:
            records.append(record)
            continue
        print(f"{stem} {tag}: training ({time.time() - t0:.0f} s so far)")
        sys.stdout.flush()
        record = run_row(stem, args, common, data_root, baseline_ckpt if baseline_ckpt.is_file() else None, tag)
        record["settings"] = settings
        record.update(also)
        cached.write_text(json.dumps(record, indent=2))
        print(f"{stem} {tag}: RMSE {record['metrics']['rmse']:.3f}, abs_rel {record['metrics']['abs_rel']:.3f} "
              f"({record['train_seconds']:.0f} s training)")
        sys.stdout.flush()
        records.append(record)
    return records


def seed_table(per_seed: dict[int, list[dict]]) -> str:
    """Markdown: per row mean ± std over the training seeds of every metric, and each row's verdict
    against the Baseline (:func:`_common.seed_spread`: a difference counts when
    ``|mean_row - mean_baseline| > std_row + std_baseline``) for RMSE, Abs Rel and δ<1.25."""
    names = {stem: name for stem, name, _ in [CONSTANT, *ROWS]}
    stems = [rec["row"] for rec in next(iter(per_seed.values()))]
    spreads = {}
    for key, _ in COLUMNS:
        values = {stem: [next(r["metrics"][key] for r in recs if r["row"] == stem) for recs in per_seed.values()]
                  for stem in stems}
        spreads[key] = bench.seed_spread(values, "baseline", higher_is_better=key in ("a1", "a2", "a3")) \
            if "baseline" in stems else None
    verdict_keys = [("rmse", "RMSE"), ("abs_rel", "Abs Rel"), ("a1", "δ<1.25")]
    lines = [f"Mean ± std (sample, n - 1) over training seeds {', '.join(map(str, per_seed))}; verdict against "
             "the Baseline: |Δmean| > std_row + std_baseline.", "",
             "| Method | " + " | ".join(h for _, h in COLUMNS) + " | "
             + " | ".join(f"{h} vs Baseline" for _, h in verdict_keys) + " |",
             "|---|" + "---:|" * len(COLUMNS) + ":---:|" * len(verdict_keys)]
    for stem in stems:
        cells = [f"{spreads[k][stem]['mean']:.3f} ± {spreads[k][stem]['std']:.3f}" for k, _ in COLUMNS]
        verdicts = [f"{spreads[k][stem]['delta']:+.3f} {spreads[k][stem]['verdict']}"
                    if spreads[k] and stem != "baseline" else "-" for k, _ in verdict_keys]
        lines.append(f"| {names[stem]} | " + " | ".join(cells) + " | " + " | ".join(verdicts) + " |")
    return "\n".join(lines)


def paired_table(per_seed: dict[int, list[dict]]) -> str:
    """Markdown: per trained row, its difference from the Baseline of the same training seed
    (``row - baseline``) in RMSE and Abs Rel, seed by seed, with their mean ± std (sample, n - 1)."""
    import statistics

    names = {stem: name for stem, name, _ in [CONSTANT, *ROWS]}
    seeds = list(per_seed)
    metric = {seed: {r["row"]: r["metrics"] for r in recs} for seed, recs in per_seed.items()}
    keys = [("rmse", "RMSE"), ("abs_rel", "Abs Rel")]
    lines = [f"Paired differences from the Baseline of the same training seed (row − baseline; seeds "
             f"{', '.join(map(str, seeds))}):", "",
             "| Method | " + " | ".join(f"{h} Δ per seed | {h} Δ mean ± std" for _, h in keys) + " |",
             "|---|" + "---:|---:|" * len(keys)]
    for stem in metric[seeds[0]]:
        if stem in ("baseline", "constant") or "baseline" not in metric[seeds[0]]:
            continue
        cells = []
        for key, _ in keys:
            d = [metric[seed][stem][key] - metric[seed]["baseline"][key] for seed in seeds]
            std = statistics.stdev(d) if len(d) > 1 else 0.0
            cells += [" / ".join(f"{x:+.3f}" for x in d), f"{statistics.fmean(d):+.3f} ± {std:.3f}"]
        lines.append(f"| {names[stem]} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def parse_seeds(parser: argparse.ArgumentParser, text: str) -> list[int]:
    """The comma-separated ``--train-seeds`` as distinct integers; anything else is a usage error."""
    try:
        seeds = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        parser.error(f"--train-seeds must be comma-separated integers, not '{text}'.")
    if len(set(seeds)) != len(seeds):
        parser.error(f"--train-seeds lists a seed twice ('{text}'): runs of one seed are identical.")
    return seeds


def main(argv: list[str] | None = None) -> int:
    parser = bench.table_parser(__doc__,
                                "smoke run: 3 sequences x 12 frames at 64x192, 2 epochs (1 + 1), clips of 4, batch 2 "
                                "(options given explicitly still win)")
    parser.add_argument("--out", default="runs/recurrent_table1", help="data, runs and tables go here")
    parser.add_argument("--height", type=int, default=96)
    parser.add_argument("--width", type=int, default=320)
    parser.add_argument("--sequences", type=int, default=8, help="rendered sequences (last: test, one before: val)")
    parser.add_argument("--frames", type=int, default=60, help="frames per sequence")
    parser.add_argument("--seed", type=int, default=0, help="render seed, and training seed without --train-seeds")
    parser.add_argument("--train-seeds", default="",
                        help="comma-separated training seeds: every row is trained once per seed on the data "
                             "rendered with --seed ('+ weights' rows from the baseline of the same seed); "
                             "prints mean ± std over the seeds")
    parser.add_argument("--epochs", type=int, default=20, help="epochs per row (recurrent rows: both stages together)")
    parser.add_argument("--stage2-epochs", type=int, default=None,
                        help="of those, epochs of stage 2 (frozen h0); default half; 0: one stage")
    parser.add_argument("--clip-length", type=int, default=10, help="T of the training clips")
    parser.add_argument("--clip-batch", type=int, default=6, help="clips per batch (paper: 6)")
    parser.add_argument("--frame-batch", type=int, default=24, help="baseline frames per batch (paper: 24)")
    parser.add_argument("--lr", type=float, default=None, help="learning rate of every row (default: the configs' 1e-4)")
    parser.add_argument("--finetune-lr", type=float, default=None,
                        help="learning rate of the stages that start from a trained network (stage 1 of the "
                             "'+ weights' rows, stage 2 of every recurrent row); default: --lr, as the paper. "
                             "A fresh Adam at the from-scratch rate kicks a converged network far off in its "
                             "first steps (docs/recurrent.md)")
    parser.add_argument("--rows", default="", help="comma-separated config stems (default: every row)")
    parser.add_argument("--val-sequences", type=int, default=1, help="rendered sequences held out for validation")
    parser.add_argument("--test-sequences", type=int, default=1,
                        help="rendered sequences held out for the online test (the last ones); more test "
                             "frames shrink the evaluation noise")
    parser.add_argument("--checkpoint", choices=("best", "last"), default="best",
                        help="the checkpoint of every stage that is scored and fine-tuned from: best.pt "
                             "(chosen on the validation drive) or last.pt (fixed in advance)")
    bench.add_run_options(parser)
    args = parser.parse_args(argv)
    bench.apply_quick(parser, args, QUICK)
    if args.stage2_epochs is None:
        args.stage2_epochs = args.epochs // 2
    if not 0 <= args.stage2_epochs < args.epochs:
        parser.error("--stage2-epochs must be at least 0 and below --epochs.")
    stems = bench.select_rows(parser, args.rows, [stem for stem, _, _ in ROWS])  # the paper's order, baseline first
    train_seeds = parse_seeds(parser, args.train_seeds)
    if args.threads:
        torch.set_num_threads(args.threads)

    out = Path(args.out)
    t0 = time.time()
    data_root = out / "data"
    spec = render_data(data_root, args.sequences, args.frames, args.height, args.width, args.seed)
    hold_out(data_root / "splits", args.val_sequences, args.test_sequences)
    common = [
        f"data.root={data_root}", f"data.height={args.height}", f"data.width={args.width}",
        "data.depth_source=proj_depth", "data.num_workers=0",
        f"train.device={args.device}", "train.progress=false",
    ]
    if args.lr is not None:
        common.append(f"optim.lr={args.lr}")
    settings = {k: getattr(args, k) for k in ("height", "width", "sequences", "frames", "seed", "epochs",
                                              "stage2_epochs", "clip_length", "clip_batch", "frame_batch", "lr")}
    for key, default in (("val_sequences", 1), ("test_sequences", 1), ("checkpoint", "best")):
        if getattr(args, key) != default:  # absent from the records made before these options
            settings[key] = getattr(args, key)
    settings["code"] = bench.code_version()  # a row trained by other code is retrained
    per_seed: dict[int, list[dict]] = {}
    constant = constant_record(data_root)
    for seed in train_seeds or [args.seed]:
        tag = f"seed{seed}" if train_seeds else ""
        per_seed[seed] = [constant] + train_rows(stems, args, [*common, f"train.seed={seed}"], data_root,
                                    {**settings, "train_seed": seed}, tag, t0)
    print_tables(args, spec, data_root, per_seed, bool(train_seeds), time.time() - t0)
    return 0


def print_tables(args: argparse.Namespace, spec: dict, data_root: Path, per_seed: dict[int, list[dict]],
                 seeds_table: bool, wall: float) -> None:
    """Print (and write to ``<out>/table1.md``/``.json``) Table 1 of each training seed, and with
    ``--train-seeds`` the mean ± std table over the seeds (:func:`seed_table`)."""
    from depthstream.core.device import select_device
    from depthstream.data.formats import open_layout

    layout = open_layout("kitti_raw", str(data_root), depth_source="proj_depth")
    sizes = {split: len(layout.split(split)) for split in ("train", "val", "test")}
    first = next(iter(per_seed.values()))
    test_frames = int(first[0]["metrics"]["count"]) if first else 0
    machine = machine_description(select_device(args.device)).replace("\n", "; ")
    header = "\n".join([
        f"Table 1 on synthetic driving data ({spec['sequences']} sequences x {spec['frames']} frames at "
        f"{args.height}x{args.width}, render seed {args.seed}; split entries train {sizes['train']}, val {sizes['val']}, "
        f"test {sizes['test']}; dense proj_depth GT; online evaluation over the complete test sequence, "
        f"{test_frames} frames scored, Garg crop, 80 m cap).",
        f"Budget per row: {args.epochs} epochs (recurrent rows: {args.epochs - args.stage2_epochs} with a learnable h0 "
        f"+ {args.stage2_epochs} with it frozen), Adam {args.lr or 1e-4:g} x 0.96/epoch"
        f"{f' (stages from a trained network: {args.finetune_lr:g})' if args.finetune_lr is not None else ''}; "
        f"baseline batch {args.frame_batch} frames, "
        f"recurrent batch {args.clip_batch} clips of {args.clip_length} frames; ImageNet weights: none.",
        f"Machine: {machine}. Total wall time {wall:.0f} s.",
    ])
    tables = [format_table(recs, f"Training seed {seed}:") for seed, recs in per_seed.items()]
    if seeds_table:
        tables += [seed_table(per_seed), paired_table(per_seed)]
    table = header + "\n\n" + "\n\n".join(tables)
    print("\n" + table)
    bench.write_tables(Path(args.out), "table1", table,
                       [rec for recs in per_seed.values() for rec in recs])


if __name__ == "__main__":
    raise SystemExit(main())
