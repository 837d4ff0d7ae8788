"""Evaluation over a dataset split, offline (frame by frame) or online (whole sequences).

The runner knows nothing about networks: it takes a ``predict(image) -> depth`` function
(``(H0, W0, 3)`` uint8 in, ``(H0, W0)`` depth out at the image's own resolution) and,
for online evaluation, a ``reset()`` that starts a new sequence. Metrics come from the
one :func:`depthstream.evaluation.metrics.compute_depth_metrics`.

Protocol (monodepth2 / Eigen): ground truth at its native resolution, the prediction
resized to it, the Garg (or Eigen) crop, depth capped at ``max_depth`` (80 m), per-image
metrics averaged over images; with median scaling (self-supervised models) the ratio's
median and spread are reported.

Every scored image also leaves a per-frame record (``sequence``, ``frame``, its metrics) in
:attr:`EvaluationReport.frames`, written as ``per_frame.json``; an optional
``on_frame(sequence, frame, image, pred, gt, metrics)`` callback sees each scored image
(the HTML report keeps its worst frames and a frame strip that way).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from depthstream.config import EvalConfig
from depthstream.data.formats.base import SequenceLayout, SplitEntry
from depthstream.evaluation.metrics import (
    MetricsAccumulator,
    compute_depth_metrics,
    eigen_crop_mask,
    garg_crop_mask,
)


def crop_mask(name: str, height: int, width: int) -> np.ndarray | None:
    """The named evaluation crop (``garg``, ``eigen`` or ``none``) as a boolean mask."""
    if name == "garg":
        return garg_crop_mask(height, width)
    if name == "eigen":
        return eigen_crop_mask(height, width)
    return None


@dataclass
class EvaluationReport:
    """Metrics of one evaluation and where they were written."""

    accumulator: MetricsAccumulator
    skipped: int
    json_path: Path | None = None
    markdown_path: Path | None = None
    frames: list[dict] = field(default_factory=list)
    """One record per scored image, in evaluation order: ``sequence``, ``frame`` and its metrics."""

    def markdown(self) -> str:
        return self.accumulator.to_markdown()


FrameCallback = Callable[[str, int, np.ndarray, np.ndarray, np.ndarray, dict], None]


def _frame_record(sequence: str, frame: int, metrics: dict) -> dict:
    """The per-frame record of one scored image (plain floats, JSON-able)."""
    return {"sequence": sequence, "frame": int(frame), **{k: float(v) for k, v in metrics.items()}}


def _score(
    acc: MetricsAccumulator, pred: np.ndarray, gt: np.ndarray, sequence: str, cfg: EvalConfig
) -> dict | None:
    crop = crop_mask(cfg.crop, *gt.shape)
    valid = (gt > cfg.min_depth) & (gt < cfg.max_depth)
    if crop is not None:
        valid &= crop
    if not valid.any():
        return None
    metrics = compute_depth_metrics(
        pred, gt, min_depth=cfg.min_depth, max_depth=cfg.max_depth, median_scaling=cfg.median_scaling, crop=crop
    )
    acc.add(metrics, sequence)
    return metrics


def evaluate_offline(
    predict: Callable[[np.ndarray], np.ndarray],
    layout: SequenceLayout,
    entries: list[SplitEntry],
    cfg: EvalConfig,
    progress: bool = False,
    on_frame: FrameCallback | None = None,
) -> EvaluationReport:
    """Score ``predict`` on every split entry independently (the standard test protocol)."""
    acc = MetricsAccumulator()
    skipped = 0
    records: list[dict] = []
    iterator = entries
    if progress:
        from tqdm.auto import tqdm

        iterator = tqdm(entries, desc="evaluate", unit="img", leave=False)
    for entry in iterator:
        gt = layout.depth(entry.sequence, entry.frame, entry.side)
        if gt is None:
            raise ValueError(f"the dataset at '{layout.root}' has no ground-truth depth to evaluate against.")
        image = layout.image(entry.sequence, entry.frame, entry.side)
        pred = predict(image)
        metrics = _score(acc, pred, gt, entry.sequence, cfg)
        if metrics is None:
            skipped += 1
            continue
        records.append(_frame_record(entry.sequence, entry.frame, metrics))
        if on_frame is not None:
            on_frame(entry.sequence, entry.frame, image, pred, gt, metrics)
    return EvaluationReport(acc, skipped, frames=records)


def evaluate_online(
    predict: Callable[[np.ndarray], np.ndarray],
    reset: Callable[[], None],
    layout: SequenceLayout,
    sequences: list[str],
    cfg: EvalConfig,
    frames: dict[str, set[int]] | None = None,
    progress: bool = False,
    on_frame: FrameCallback | None = None,
) -> EvaluationReport:
    """Run ``predict`` over complete sequences in order, carrying its state, and score the
    frames that have ground truth (or only ``frames[sequence]`` when given): the recurrent
    paper's online protocol."""
    acc = MetricsAccumulator()
    skipped = 0
    records: list[dict] = []
    for sequence in sequences:
        reset()
        count = layout.num_frames(sequence)
        iterator = range(count)
        if progress:
            from tqdm.auto import tqdm

            iterator = tqdm(iterator, desc=f"online {sequence}", unit="frame", leave=False)
        for frame in iterator:
            image = layout.image(sequence, frame)
            pred = predict(image)
            if frames is not None and frame not in frames.get(sequence, set()):
                continue
            gt = layout.depth(sequence, frame)
            metrics = None if gt is None else _score(acc, pred, gt, sequence, cfg)
            if metrics is None:
                skipped += 1
                continue
            records.append(_frame_record(sequence, frame, metrics))
            if on_frame is not None:
                on_frame(sequence, frame, image, pred, gt, metrics)
    return EvaluationReport(acc, skipped, frames=records)


def write_report(
    report: EvaluationReport, out_dir: str | Path, name: str = "metrics", protocol: dict | None = None
) -> EvaluationReport:
    """Write ``<name>.json`` and ``<name>.md`` into ``out_dir`` (and ``per_frame.json``, one
    record per scored image, when the report has them); ``protocol`` (crop, depth range,
    scaling, ...) is stored under ``"protocol"`` in the JSON."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    report.json_path = out / f"{name}.json"
    report.accumulator.to_json(report.json_path)
    data = json.loads(report.json_path.read_text())
    data["skipped_images"] = report.skipped
    if protocol is not None:
        data["protocol"] = protocol
    report.json_path.write_text(json.dumps(data, indent=2))
    report.markdown_path = out / f"{name}.md"
    report.markdown_path.write_text(report.markdown() + "\n")
    if report.frames:
        (out / "per_frame.json").write_text(json.dumps(report.frames, indent=1))
    return report
