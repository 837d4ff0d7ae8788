"""Evaluation over a dataset split, offline (frame by frame) or online (whole sequences).

The runner knows nothing about networks: it takes a ``predict(image) -> depth`` function
(``(H0, W0, 3)`` uint8 in, ``(H0, W0)`` depth out at the image's own resolution) and,
for online evaluation, a ``reset()`` that starts a new sequence. Metrics come from the
one :func:`depthstream.evaluation.metrics.compute_depth_metrics`.

Protocol (monodepth2's ``evaluate_depth.py``): ground truth at its native resolution; a
prediction of another size is resized to it as ``cfg.resize`` says (monodepth2: the
disparity, then inverted; so for the exact protocol hand the runner predictions at the
network's resolution, as ``depthstream evaluate`` does); the GT mask and crop of the split
(:data:`PROTOCOLS`); the prediction clamped to ``[min_depth, max_depth]``; per-image metrics
averaged over images; with median scaling (models without metric scale,
:func:`median_scaling_default`) the ratio's median and spread are reported.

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
    NoValidDepthError,
    compute_depth_metrics,
    resize_prediction,
)

#: monodepth2's KITTI evaluation splits (``--eval_split``; ``export_gt_depth.py`` and
#: ``evaluate_depth.py``): where the ground truth comes from, the pixels scored and the crop.
#: ``eigen``: LiDAR scans projected by ``generate_depth_map(..., vel_depth=True)`` (the
#: scanner's forward distance, the devkit's -1 pixel convention), ``min < gt < max``, Garg crop;
#: ``eigen_benchmark``: the annotated ``proj_depth`` maps, ``gt > 0``, no crop. Both resize the
#: disparity and clamp the prediction to ``[1e-3, 80]``.
PROTOCOLS: dict[str, dict[str, str]] = {
    "eigen": {"depth_source": "velodyne", "velodyne_depth": "forward", "crop": "garg", "gt_mask": "range"},
    "eigen_benchmark": {"depth_source": "proj_depth", "crop": "none", "gt_mask": "positive"},
}
#: Objectives whose depth has no metric scale (monocular / endoscopic self-supervision):
#: monodepth2 median-scales such models by default (``--eval_mono``).
SCALE_FREE_OBJECTIVES: tuple[str, ...] = ("monocular", "endoscopic")


def median_scaling_default(checkpoint: dict) -> bool:
    """Whether a checkpoint's depth needs median scaling: its saved config trained a
    scale-free objective (:data:`SCALE_FREE_OBJECTIVES`) or asked for ``eval.median_scaling``.

    Args:
        checkpoint: a loaded ``depthstream train`` checkpoint (its ``"config"`` entry); one
            without a config counts as metric (False).
    """
    config = checkpoint.get("config") or {}
    objective = (config.get("objective") or {}).get("name")
    return objective in SCALE_FREE_OBJECTIVES or bool((config.get("eval") or {}).get("median_scaling", False))


def protocol_summary(cfg: EvalConfig, name: str = "", **details: object) -> dict:
    """The protocol a report was measured with, for ``metrics.json`` / ``metrics.md``: ``name``
    (e.g. ``eigen``), the mask, crop, depth range, resize and scaling of ``cfg``, plus ``details``
    (e.g. the ground-truth source)."""
    out: dict = {"name": name} if name else {}
    out.update(details)
    out.update(
        gt_mask=cfg.gt_mask, crop=cfg.crop, min_depth=cfg.min_depth, max_depth=cfg.max_depth,
        resize=cfg.resize, median_scaling=cfg.median_scaling,
    )
    return out


@dataclass
class EvaluationReport:
    """Metrics of one evaluation and where they were written."""

    accumulator: MetricsAccumulator
    skipped: int
    json_path: Path | None = None
    markdown_path: Path | None = None
    frames: list[dict] = field(default_factory=list)
    """One record per scored image, in evaluation order: ``sequence``, ``frame`` and its metrics."""
    protocol: dict | None = None
    extra: dict | None = None  # further benchmark numbers, e.g. KITTI 2015's D1-all and EPE

    def markdown(self) -> str:
        """The metrics table, then the extra numbers and the protocol, one line each."""
        text = self.accumulator.to_markdown()
        for key, value in (self.extra or {}).items():
            if not isinstance(value, dict):
                text += f"\n{key}: {value:.4f}" if isinstance(value, float) else f"\n{key}: {value}"
        if self.protocol:
            text += "\nprotocol: " + ", ".join(f"{k}={v}" for k, v in self.protocol.items()) + "\n"
        return text


FrameCallback = Callable[[str, int, np.ndarray, np.ndarray, np.ndarray, dict], None]


def _frame_record(sequence: str, frame: int, metrics: dict) -> dict:
    """The per-frame record of one scored image (plain floats, JSON-able)."""
    return {"sequence": sequence, "frame": int(frame), **{k: float(v) for k, v in metrics.items()}}


def _score(
    acc: MetricsAccumulator, pred: np.ndarray, gt: np.ndarray, sequence: str, cfg: EvalConfig
) -> dict | None:
    """Score ``pred`` (already at ``gt``'s size) and record it; None when no GT pixel is valid."""
    try:
        metrics = compute_depth_metrics(
            pred, gt, min_depth=cfg.min_depth, max_depth=cfg.max_depth, median_scaling=cfg.median_scaling,
            crop=cfg.crop, gt_mask=cfg.gt_mask,
        )
    except NoValidDepthError:
        return None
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
        pred = resize_prediction(predict(image), gt.shape, cfg.resize)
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
            if gt is not None:
                pred = resize_prediction(pred, gt.shape, cfg.resize)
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
    if report.extra:
        data.update(report.extra)
    if protocol is not None:
        report.protocol = {**(report.protocol or {}), **protocol}
    if report.protocol:
        data["protocol"] = report.protocol
    report.json_path.write_text(json.dumps(data, indent=2))
    report.markdown_path = out / f"{name}.md"
    report.markdown_path.write_text(report.markdown() + "\n")
    if report.frames:
        (out / "per_frame.json").write_text(json.dumps(report.frames, indent=1))
    return report
