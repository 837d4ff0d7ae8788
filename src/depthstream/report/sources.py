"""What a report shows, read from the folders depthstream writes.

:func:`find_sources` looks at a folder and the folders below it (two levels) and collects:

* a **training run**: ``metrics.json`` holding a list of per-epoch records (beside ``config.yaml``);
* **evaluations**: ``metrics.json`` holding ``all`` / ``sequences`` (``depthstream evaluate``),
  with, when present, ``per_frame.json`` (one record per scored image),
  ``report_frames/manifest.json`` (worst frames and the frame strip),
  ``self_supervised.json`` (NCC and pose metrics) and ``<sequence>_gt.tum`` /
  ``<sequence>_pred.tum`` trajectories;
* **reconstructions**: ``points.ply`` / ``mesh.ply`` with ``trajectory.txt``.

Trivial baselines are read, never computed, from the evaluation's ``metrics.json`` under
:data:`BASELINES_KEY`: ``{"baselines": {name: {"all": {metric: value}, "sequences":
{sequence: {metric: value}}}}}`` (``sequences`` optional; a flat ``{metric: value}`` is
read as ``all``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from depthstream.report.frames import FRAMES_DIR, MANIFEST
from depthstream.viz.curves import load_history

BASELINES_KEY = "baselines"
"""The key of ``metrics.json`` under which an evaluation stores its trivial-baseline rows."""

PROTOCOL_KEY = "protocol"
"""The key of ``metrics.json`` under which ``depthstream evaluate`` records its protocol."""


@dataclass
class Evaluation:
    """One evaluation folder's outputs."""

    path: Path
    metrics: dict
    per_frame: list[dict] | None = None
    frames: dict | None = None
    self_supervised: dict | None = None
    trajectories: dict[str, tuple[Path, Path]] = field(default_factory=dict)


@dataclass
class Reconstruction:
    """One reconstruction folder's outputs (any may be missing)."""

    path: Path
    points: Path | None
    mesh: Path | None
    trajectory: Path | None


@dataclass
class ReportSources:
    """Everything found under the report's folder."""

    root: Path
    history: list[dict] | None = None
    run_path: Path | None = None
    evaluations: list[Evaluation] = field(default_factory=list)
    reconstructions: list[Reconstruction] = field(default_factory=list)

    def empty(self) -> bool:
        """True when the folder holds nothing a report can show."""
        return self.history is None and not self.evaluations and not self.reconstructions


def _read_json(path: Path):
    """Parsed JSON, or a ValueError naming the file."""
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"'{path}' is not valid JSON ({err.msg}, line {err.lineno}).") from None


def _folders(root: Path, depth: int = 2) -> list[Path]:
    """``root`` and its sub-folders down to ``depth`` levels, sorted, hidden ones and ``tb`` skipped."""
    found = [root]
    level = [root]
    for _ in range(depth):
        level = sorted(
            p for d in level for p in d.iterdir()
            if p.is_dir() and not p.name.startswith(".") and p.name not in ("tb", FRAMES_DIR)
        )
        found += level
    return found


def read_evaluation(folder: Path, metrics: dict) -> Evaluation:
    """An :class:`Evaluation` from a folder whose ``metrics.json`` (already parsed) has ``all``."""
    ev = Evaluation(folder, metrics)
    if (folder / "per_frame.json").is_file():
        ev.per_frame = _read_json(folder / "per_frame.json")
    if (folder / FRAMES_DIR / MANIFEST).is_file():
        ev.frames = _read_json(folder / FRAMES_DIR / MANIFEST)
    if (folder / "self_supervised.json").is_file():
        ev.self_supervised = _read_json(folder / "self_supervised.json")
    for gt in sorted(folder.glob("*_gt.tum")):
        pred = gt.with_name(gt.name[: -len("_gt.tum")] + "_pred.tum")
        if pred.is_file():
            ev.trajectories[gt.name[: -len("_gt.tum")]] = (gt, pred)
    return ev


def find_sources(root: str | Path) -> ReportSources:
    """Collect the run, evaluations and reconstructions in ``root`` and two levels below.

    Raises:
        FileNotFoundError: ``root`` is not a folder.
        ValueError: a ``metrics.json`` there is not valid JSON, or nothing reportable was found.
    """
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"'{root}' is not a folder (give a training run, evaluation or reconstruction folder).")
    sources = ReportSources(root)
    for folder in _folders(root):
        metrics_path = folder / "metrics.json"
        if metrics_path.is_file():
            data = _read_json(metrics_path)
            if isinstance(data, list) and sources.history is None:
                sources.history = load_history(metrics_path)
                sources.run_path = folder
            elif isinstance(data, dict) and "all" in data:
                sources.evaluations.append(read_evaluation(folder, data))
        points, mesh, traj = (folder / n for n in ("points.ply", "mesh.ply", "trajectory.txt"))
        if points.is_file() or mesh.is_file():
            sources.reconstructions.append(
                Reconstruction(folder, points if points.is_file() else None, mesh if mesh.is_file() else None,
                               traj if traj.is_file() else None)
            )
    if sources.empty():
        raise ValueError(
            f"'{root}' holds no training run (metrics.json per epoch), evaluation (metrics.json with 'all') "
            "or reconstruction (points.ply / mesh.ply) to report."
        )
    return sources


def baseline_rows(metrics: dict) -> dict[str, dict]:
    """``{name: {"all": {...}, "sequences": {...}}}`` from ``metrics[BASELINES_KEY]`` (see the module docstring)."""
    rows = {}
    for name, value in (metrics.get(BASELINES_KEY) or {}).items():
        if not isinstance(value, dict):
            continue
        if "all" in value:
            rows[name] = {"all": value["all"], "sequences": value.get("sequences") or {}}
        else:
            rows[name] = {"all": value, "sequences": {}}
    return rows


def protocol_text(metrics: dict) -> str:
    """One line naming the evaluation protocol recorded under :data:`PROTOCOL_KEY`."""
    p = metrics.get(PROTOCOL_KEY)
    if not isinstance(p, dict):
        return "protocol not recorded in metrics.json (an evaluation written before protocols were recorded)"
    parts = [str(p.get("name", "Eigen"))]
    if "crop" in p:
        parts.append(f"{p['crop']} crop")
    if "min_depth" in p and "max_depth" in p:
        parts.append(f"depth in ({p['min_depth']:g}, {p['max_depth']:g})")
    parts.append("per-image median scaling" if p.get("median_scaling") else "no median scaling")
    for key in ("format", "depth_source", "split", "mode"):
        if key in p:
            parts.append(f"{key.replace('_', ' ')} {p[key]}")
    if p.get("post_process"):
        parts.append("flip post-processing")
    return ", ".join(parts)
