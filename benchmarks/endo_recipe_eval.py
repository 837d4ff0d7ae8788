"""Score endoscopic recipe checkpoints on a renderer tree's test split, beside the trivial baselines.

One markdown table (the rows of docs/endoscopy.md's recipe tables): median-scaled Abs Rel and
δ<1.25 (eq. 14, 150 mm cap), snippet ATE ± std and snippet RE (AF-SfMLearner's protocol),
the whole-trajectory ATE and the squared local NCC (eq. 13), for the constant training-median
depth with the identity motion and with the constant velocity, then for each checkpoint
(``label=path``), with ``(≤ baseline)`` where a value does not beat the better baseline
(:func:`endoscopy_tables.evaluate_row` / :func:`endoscopy_tables.evaluate_baselines`, the tables'
own code). Also printed: the mean rotation per frame of the test sequences and the mean
predicted rotation of each checkpoint (whether its motion module turns at all).

Example::

    OMP_NUM_THREADS=1 python benchmarks/endo_recipe_eval.py --data data/en6x16r25 \\
        best=runs/endo_recipe_cpu_r25/best.pt last=runs/endo_recipe_cpu_r25/last.pt
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from depthstream.data.formats.scared import ScaredLayout  # noqa: E402
from depthstream.evaluation.trajectory import relative_poses, rotation_angle  # noqa: E402
from depthstream.inference.pose import PosePredictor  # noqa: E402
from depthstream.inference.speed import machine_description  # noqa: E402
from endoscopy_tables import _mark, evaluate_baselines, evaluate_row  # noqa: E402


def mean_rotation_deg(layout: ScaredLayout, sequences: list[str], pose_fn=None) -> float:
    """Mean rotation angle per consecutive frame pair (deg): the ground truth's, or ``pose_fn``'s."""
    angles = []
    for s in sequences:
        n = layout.num_frames(s)
        if pose_fn is None:
            rel = relative_poses(np.stack([layout.pose(s, f) for f in range(n)]))
        else:
            rel = torch.from_numpy(np.stack([
                np.asarray(pose_fn(layout.image(s, f), layout.image(s, f + 1))) for f in range(n - 1)
            ]))
        angles.append(rotation_angle(rel, torch.eye(3, dtype=torch.float64).expand(len(rel), 3, 3)))
    return math.degrees(float(torch.cat(angles).mean()))


def row_cells(ev: dict, base: list[dict] | None) -> list[str]:
    """The table cells of one evaluation; ``base`` (the baselines' evaluations) marks them."""
    d, p = ev["depth"], ev["pose"]
    ncc = float(np.mean(list(ev["ncc"].values())))

    def mark(value: float, key, lower: bool = True, digits: int = 3) -> str:
        if base is None:
            return f"{value:.{digits}f}"
        return _mark(value, [key(b) for b in base], lower, digits)

    return [
        mark(d["abs_rel"], lambda b: b["depth"]["abs_rel"]),
        mark(d["a1"], lambda b: b["depth"]["a1"], lower=False),
        mark(p["ate_mean"], lambda b: b["pose"]["ate_mean"]) + f" ± {p['ate_std']:.3f}",
        mark(p["re_mean"], lambda b: b["pose"]["re_mean"]),
        mark(p["trajectory_ate"], lambda b: b["pose"]["trajectory_ate"]),
        mark(ncc, lambda b: float(np.mean(list(b["ncc"].values()))), lower=False),
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, help="a SCARED-layout renderer tree with splits/")
    parser.add_argument("--out", default=None, help="folder for the TUM trajectories (default: none kept)")
    parser.add_argument("checkpoints", nargs="+", help="label=path of each checkpoint to score")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    layout = ScaredLayout(args.data)
    splits = {name: layout.split(name) for name in ("train", "test")}
    test_sequences = list(dict.fromkeys(e.sequence for e in splits["test"]))
    base = evaluate_baselines(layout, splits)
    header = "| row | Abs Rel | δ<1.25 | snippet ATE (mm) | snippet RE (rad) | trajectory ATE (mm) | NCC | rotation (°/frame) |"
    lines = [header, "|---|" + "---:|" * 7]
    true_rot = mean_rotation_deg(layout, test_sequences)
    for b in base:
        lines.append(f"| {b['row']} | " + " | ".join(row_cells(b["eval"], None)) + f" | {true_rot:.2f} (true) |")
    for item in args.checkpoints:
        label, _, path = item.partition("=")
        out = Path(args.out) / label if args.out else Path("/tmp") / "endo_recipe_eval" / label
        ev = evaluate_row(Path(path), layout, splits["test"], out, "cpu")
        rot = mean_rotation_deg(layout, test_sequences, PosePredictor.from_checkpoint(path, device="cpu").relative_pose)
        lines.append(f"| {label} | " + " | ".join(row_cells(ev, [b["eval"] for b in base])) + f" | {rot:.2f} |")
    print(f"test sequences: {', '.join(test_sequences)} ({len(splits['test'])} frames)")
    print("\n".join(lines))
    print(f"\nMachine: {machine_description(torch.device('cpu'))}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
