"""Is it the pose or the depth? Overfit four frames of the endoscopic recipe's own data (issue 17).

The recipe's networks (``--config``, default ``configs/endo_recipe_cpu.yaml``) are trained by
the trainer's ``train_step`` on frames 1-4 of the first training sequence, and the
median-scaled abs_rel of the training-mode forward is printed every 10 steps against the
constant predictor, for each probe in ``--probes``:

* ``id4``: the config as it is; ``id4_zero_appearance``: the appearance heads started at
  N(0, 1e-5²) with zero bias (as the correspondence head is);
* ``id1``: appearance and correspondence modules off (the depth/pose part);
* ``id1_true_rotation``: ID 1 with the renderer's rotation in place of the learned one;
* ``id1_true_motion``: ID 1 with the renderer's motion, its translation scaled by the depth
  net's initial median depth over the GT median (median scaling ignores the scale, the
  warp does not).

Data: ``depthstream synth --scene endoscopy --out data/en6x16 --sequences 6 --frames 16
--height 64 --width 96 --seed 0``. Example (about 6 minutes per probe of 60 steps on one
idle core)::

    OMP_NUM_THREADS=1 python benchmarks/endo_overfit_probe.py --data data/en6x16 --probes id1,id1_true_rotation
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

import depthstream.training.monocular as monocular
from depthstream.config import load_config
from depthstream.core.checkpoint import seed_everything
from depthstream.data.sequences import build_dataset
from depthstream.evaluation.metrics import compute_depth_metrics
from depthstream.geometry.pose import relative_pose
from depthstream.inference.speed import machine_description
from depthstream.models.depth_net import build_depth_net
from depthstream.training.run import build_objective
from depthstream.training.trainer import build_optimizer, train_step

ROOT = Path(__file__).resolve().parents[1]
PROBES = ("id4", "id4_zero_appearance", "id1", "id1_true_rotation", "id1_true_motion")


def median_scaled_abs_rel(pred: torch.Tensor, gt: torch.Tensor) -> float:
    """Mean over frames of abs_rel after per-frame median scaling, GT in (1e-3, 150) mm
    (:func:`~depthstream.evaluation.metrics.compute_depth_metrics`, SCARED's cap)."""
    scores = [
        compute_depth_metrics(p.float(), g.float(), 1e-3, 150.0, median_scaling=True)["abs_rel"]
        for p, g in zip(pred, gt, strict=True)
    ]
    return sum(scores) / len(scores)


def true_motion_poses(batch: dict, offsets: list[int], part: str, scale: float):
    """A stand-in for ``pose_source_target`` that puts the renderer's rotation (``part="rotation"``)
    or whole motion (translation × ``scale``) into the poses of the objective."""
    learned = monocular.pose_source_target
    P, C = batch["T_world_cam"], batch["context_poses"]

    def poses(pose_net, source, target, offset, order):
        true = relative_pose(P, C[:, offsets.index(offset)]).float()
        if part == "rotation":
            T = learned(pose_net, source, target, offset, order).clone()
            T[:, :3, :3] = true[:, :3, :3]
            return T
        T = true.clone()
        T[:, :3, 3] *= scale
        return T

    return poses


def run_probe(probe: str, config: Path, data: str, steps: int) -> list[float]:
    """abs_rel after step 10, 20, ... of one probe (the true-motion hooks are undone after)."""
    overrides = [f"data.root={data}"]
    if probe.startswith("id1"):
        overrides += ["objective.appearance=false", "objective.correspondence=false"]
    cfg = load_config(config, overrides)
    ds = build_dataset(cfg.data, "train", train=False)
    items = [ds[i] for i in range(4)]
    batch = {k: torch.stack([it[k] for it in items]) for k in items[0] if torch.is_tensor(items[0][k])}
    seed_everything(0)
    objective = build_objective(cfg)
    seed_everything(1)
    model = build_depth_net(cfg.model)
    if probe == "id4_zero_appearance":
        for head in objective.appearance_net.decoder.heads:
            torch.nn.init.normal_(head[1].weight, 0.0, 1e-5)
            torch.nn.init.zeros_(head[1].bias)
    learned = monocular.pose_source_target
    if probe in ("id1_true_rotation", "id1_true_motion"):
        with torch.no_grad():
            d0 = model(batch["image"])["depth"]
        valid = (batch["depth"] > 1e-3) & (batch["depth"] < 150.0)
        scale = float(d0.median() / batch["depth"][valid].median())
        part = "rotation" if probe == "id1_true_rotation" else "motion"
        monocular.pose_source_target = true_motion_poses(batch, list(objective.offsets), part, scale)
    params = list(model.parameters()) + [p for p in objective.parameters() if p.requires_grad]
    optimizer = build_optimizer(params, cfg.optim)
    scores = []
    try:
        for step in range(1, steps + 1):
            _, out = train_step(model, objective, batch, optimizer)
            if step % 10 == 0:
                scores.append(median_scaled_abs_rel(out["depth"].detach(), batch["depth"]))
                print(f"{probe} step {step}: {scores[-1]:.3f}", flush=True)
    finally:
        monocular.pose_source_target = learned
    return scores


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, default=ROOT / "configs" / "endo_recipe_cpu.yaml")
    parser.add_argument("--data", default="data/en6x16")
    parser.add_argument("--probes", default=",".join(PROBES))
    parser.add_argument("--steps", type=int, default=60)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    probes = [p for p in args.probes.split(",") if p]
    unknown = [p for p in probes if p not in PROBES]
    if unknown:
        parser.error(f"unknown probe(s) {', '.join(unknown)}; choose from {', '.join(PROBES)}.")
    rows = {p: run_probe(p, args.config, args.data, args.steps) for p in probes}
    steps = range(10, args.steps + 1, 10)
    print("\n| probe | " + " | ".join(f"step {s}" for s in steps) + " |")
    print("|---|" + "---:|" * len(steps))
    for probe, scores in rows.items():
        print(f"| {probe} | " + " | ".join(f"{x:.3f}" for x in scores) + " |")
    print(f"\nMachine: {machine_description(torch.device('cpu'))}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
