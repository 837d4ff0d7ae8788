"""What the table benchmarks share: the synthetic set rendered once, the run options, the
rows a run selects, the training seconds of a run and the written tables.

Imported by the sibling scripts (``sys.path`` holds ``benchmarks/`` when one runs as
``python benchmarks/<script>.py``; a script loaded by path inserts its folder first).
"""

from __future__ import annotations

import argparse
import hashlib
import json
from pathlib import Path
from typing import Any


def render_once(root: Path, stamp: str, scene: str, sequences: int, frames: int, height: int, width: int,
                seed: int, spec_extra: dict | None = None, **synth_args: Any) -> dict:
    """Render the synthetic ``scene`` set into ``root`` once; a later call with the same sizes reuses
    it (``root/<stamp>`` records them); another set already there is an error naming ``root``."""
    from depthstream.data.synth import synthesize

    spec = {"scene": scene, "sequences": sequences, "frames": frames, "height": height,
            "width": width, "seed": seed, **(spec_extra or {})}
    stamp_path = root / stamp
    if stamp_path.is_file():
        if json.loads(stamp_path.read_text()) != spec:
            raise ValueError(f"'{root}' holds another synthetic set ({stamp_path.read_text().strip()}); "
                             "choose another --out or delete it.")
        print(f"reusing the synthetic {scene} set in {root}")
        return spec
    print(f"rendering {sequences} synthetic {scene} sequences x {frames} frames at {height}x{width} into {root}")
    synthesize(scene=scene, out=root, sequences=sequences, frames=frames, height=height, width=width,
               seed=seed, progress=True, **synth_args)
    stamp_path.write_text(json.dumps(spec))
    return spec


def table_parser(doc: str, quick_help: str) -> argparse.ArgumentParser:
    """An argument parser described by ``doc``'s first paragraph, with ``--quick`` (``quick_help``)."""
    parser = argparse.ArgumentParser(description=doc.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help=quick_help)
    return parser


def add_run_options(parser: argparse.ArgumentParser) -> None:
    """``--device``, ``--threads``, ``--keep-checkpoints`` and ``--fresh``."""
    parser.add_argument("--device", default="auto")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    parser.add_argument("--keep-checkpoints", action="store_true")
    parser.add_argument("--fresh", action="store_true", help="retrain rows that have cached results")


def apply_quick(parser: argparse.ArgumentParser, args: argparse.Namespace, quick: dict[str, Any]) -> None:
    """With ``--quick``, the ``quick`` values replace the options left at their defaults."""
    if args.quick:
        for key, value in quick.items():
            if parser.get_default(key) == getattr(args, key):
                setattr(args, key, value)


def select_rows(parser: argparse.ArgumentParser, rows: str, stems: list[str]) -> list[str]:
    """The comma-separated ``rows`` (all when empty) in the table's order; an unknown one is a usage error."""
    chosen = [s.strip() for s in rows.split(",") if s.strip()] or stems
    unknown = sorted(set(chosen) - set(stems))
    if unknown:
        parser.error(f"unknown rows {', '.join(unknown)}; choose from {', '.join(stems)}.")
    return [stem for stem in stems if stem in chosen]


def train_seconds(run_dir: Path) -> float:
    """Seconds of training recorded in ``run_dir/metrics.json`` (the sum over its epochs)."""
    return float(sum(r.get("seconds", 0.0) for r in json.loads((run_dir / "metrics.json").read_text())))


def write_tables(out: Path, name: str, text: str, payload: Any) -> None:
    """``out/<name>.md`` (``text``) and ``out/<name>.json`` (``payload``), said on stdout."""
    (out / f"{name}.md").write_text(text + "\n")
    (out / f"{name}.json").write_text(json.dumps(payload, indent=2, default=str))
    print(f"\nwritten to {out / (name + '.md')} and {out / (name + '.json')}")


REPO = Path(__file__).resolve().parents[1]


def code_version(root: Path = REPO) -> str:
    """SHA-256 (first 16 hex digits) of every library source and shipped config under ``root``
    (``src/depthstream/**/*.py``, ``configs/**/*.yaml``): the key that keeps a cached row from
    being reused after the code that produced it changed."""
    digest = hashlib.sha256()
    files = sorted([*root.glob("src/depthstream/**/*.py"), *root.glob("configs/**/*.yaml")])
    for path in files:
        digest.update(str(path.relative_to(root)).encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()[:16]


def cached_record(path: Path, fresh: bool, settings: dict, **also: Any) -> dict | None:
    """The row result cached at ``path`` when it was made with ``settings`` (and the ``also`` keys,
    a missing one counting as equal) and ``fresh`` is false; else None."""
    if fresh or not path.is_file():
        return None
    record = json.loads(path.read_text())
    if record.get("settings") != settings or any(record.get(k, v) != v for k, v in also.items()):
        return None
    print(f"{record.get('row', path.stem)}: reusing the cached result in {path}")
    return record


def seed_spread(values: dict[str, list[float]], reference: str, higher_is_better: bool = False) -> dict[str, dict]:
    """Mean and spread of one metric over training seeds per row, and each row's verdict against ``reference``.

    ``values`` maps a row to its metric, one value per seed. Per row: ``mean``, ``std`` (sample
    standard deviation, n - 1; 0 for one seed), ``n``, ``delta`` (row mean minus the reference
    mean) and ``verdict``: the difference counts only when it exceeds the two spreads together,
    ``|delta| > std_row + std_ref`` ("better"/"worse" by the metric's direction, else "within
    spread"; "one seed" when either row has fewer than two values; "-" for the reference itself).
    """
    import statistics

    stats = {row: {"mean": statistics.fmean(v), "std": statistics.stdev(v) if len(v) > 1 else 0.0, "n": len(v)}
             for row, v in values.items()}
    ref = stats[reference]
    for row, s in stats.items():
        s["delta"] = s["mean"] - ref["mean"]
        if row == reference:
            s["verdict"] = "-"
        elif min(s["n"], ref["n"]) < 2:
            s["verdict"] = "one seed"
        elif abs(s["delta"]) > s["std"] + ref["std"]:
            s["verdict"] = "better" if (s["delta"] > 0) == higher_is_better else "worse"
        else:
            s["verdict"] = "within spread"
    return stats
