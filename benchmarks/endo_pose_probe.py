"""Can the photometric objective recover the renderer's rotation? A pose-only probe (issue 17).

Every trained endoscopic checkpoint's snippet RE equals the identity motion's. This probe
takes depth out of the question: the target depth is the renderer's (exact, in mm), and
only the motion is learned, by the photometric error of the objective (SSIM + L1, eq. 2 of
monodepth / eq. 7's term) of the source warped into the target:

* ``free``: one free 6-vector (Euler angles of :func:`depthstream.geometry.pose_from_euler`
  + translation) per (target, source) pair, started at the identity, Adam;
* ``posenet``: the recipe's motion module (:class:`depthstream.models.pose.PoseNet`,
  ``endo_resnet18`` without attention, output scale 0.01, monodepth2's ``"time"`` pair
  order) on the same pairs, Adam.

Printed per probe: the true relative rotation (deg), the part about the optical axis
(roll) and its other part, the residual angle between the learned and the true rotation
at the start (= the identity's) and at the end, and the cosine of the learned and the
true translation. A correct warp / convention recovers the rotation here (the residual
falls far below the identity's); a convention defect drives it above.

``--motion-stats`` prints the per-frame motion of rendered sequences (rotation angle, its
roll part, translation, translation over median depth) for the renderer option
``rotation_scale`` given by ``--rotation-scale`` (the six sequences of ``depthstream synth
--scene endoscopy --seed 0 --sequences 6 --frames 16``).

Example (a few minutes on one core)::

    OMP_NUM_THREADS=1 python benchmarks/endo_pose_probe.py --probes free,posenet --motion-stats
"""

from __future__ import annotations

import argparse
import math

import torch

from depthstream.data.synth import sequence_seeds
from depthstream.data.synth.endoscopy import EndoscopyScene
from depthstream.geometry import pose_from_euler, warp_by_depth_pose
from depthstream.geometry.pose import relative_pose
from depthstream.losses.photometric import photometric_error
from depthstream.models.pose import PoseNet, pair_encoder_args, pose_source_target


def rotation_vector(R: torch.Tensor) -> torch.Tensor:
    """``(B, 3)`` axis-angle vectors (radians) of ``(B, 3, 3)`` rotations (angle < π)."""
    skew = torch.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], 1)
    s = skew.norm(dim=1, keepdim=True) / 2
    c = (R.diagonal(dim1=1, dim2=2).sum(1, keepdim=True) - 1) / 2
    angle = torch.atan2(s, c)
    return skew / (2 * s.clamp(min=1e-12)) * angle


def residual_angle(R_a: torch.Tensor, R_b: torch.Tensor) -> torch.Tensor:
    """``(B,)`` angle (radians) of ``R_a R_bᵀ``."""
    return rotation_vector(R_a @ R_b.transpose(1, 2)).norm(dim=1)


def render_sequence(seed: int, frames: int, height: int, width: int, rotation_scale: float = 1.0) -> dict:
    """Frames ``(F, 3, H, W)``, depth ``(F, 1, H, W)`` mm, ``T_world_cam`` ``(F, 4, 4)``, ``K`` ``(3, 3)``."""
    scene = EndoscopyScene(seed, frames, rotation_scale=rotation_scale)
    views = [scene.render(f, height=height, width=width) for f in range(frames)]
    return {
        "image": torch.stack([v["rgb"].permute(2, 0, 1) for v in views]),
        "depth": torch.stack([v["depth"][None] for v in views]),
        "poses": torch.from_numpy(scene._poses).float(),
        "K": torch.from_numpy(scene.intrinsics(height, width)).float(),
    }


def pairs_of(seq: dict, targets: list[int], offsets: tuple[int, ...] = (-1, 1)) -> dict:
    """Batched (target, source) pairs with the true ``T_source_target`` ``(P, 4, 4)``."""
    t_idx = [t for t in targets for _ in offsets]
    s_idx = [t + o for t in targets for o in offsets]
    P = seq["poses"]
    return {
        "target": seq["image"][t_idx], "source": seq["image"][s_idx], "depth": seq["depth"][t_idx],
        "offset": [o for _ in targets for o in offsets],
        "true": relative_pose(P[t_idx], P[s_idx]),  # T_source_target: target points into the source
        "K": seq["K"].expand(len(t_idx), 3, 3),
    }


def photometric_loss(pairs: dict, T: torch.Tensor) -> torch.Tensor:
    """Mean photometric error of the sources warped by the true depth and ``T`` over valid pixels."""
    warped, valid = warp_by_depth_pose(pairs["source"], pairs["depth"], T, pairs["K"])
    valid = valid * (pairs["depth"] > 0)
    err = photometric_error(warped, pairs["target"])
    return (err * valid).sum() / valid.sum().clamp(min=1)


def report(name: str, pairs: dict, T: torch.Tensor) -> dict:
    """Residual rotation (deg) of ``T`` and the identity, and the translation cosine, per pair mean."""
    true = pairs["true"]
    eye = torch.eye(3).expand_as(true[:, :3, :3])
    res = residual_angle(T[:, :3, :3], true[:, :3, :3]).mean()
    res0 = residual_angle(eye, true[:, :3, :3]).mean()
    cos = torch.nn.functional.cosine_similarity(T[:, :3, 3], true[:, :3, 3], dim=1).mean()
    out = {"residual_deg": math.degrees(res), "identity_deg": math.degrees(res0), "t_cos": float(cos),
           "loss": float(photometric_loss(pairs, T))}
    print(f"{name}: residual rotation {out['residual_deg']:.3f} deg (identity {out['identity_deg']:.3f}), "
          f"translation cosine {out['t_cos']:+.3f}, photometric {out['loss']:.4f}", flush=True)
    return out


def free_probe(pairs: dict, steps: int, lr: float) -> dict:
    """Free Euler + translation per pair, from the identity, Adam on the photometric loss
    (``lr`` on the angles in radians; the translation, in mm, gets ``10 lr``: a frame moves ~2 mm)."""
    n = pairs["true"].shape[0]
    angles = torch.zeros(n, 3, requires_grad=True)
    trans = torch.zeros(n, 3, requires_grad=True)
    opt = torch.optim.Adam([{"params": [angles]}, {"params": [trans], "lr": 10 * lr}], lr=lr)
    for _ in range(steps):
        loss = photometric_loss(pairs, pose_from_euler(angles, trans))
        opt.zero_grad()
        loss.backward()
        opt.step()
    return report(f"free 6-vector, {steps} steps, Adam {lr:g}", pairs, pose_from_euler(angles, trans).detach())


def posenet_probe(pairs: dict, steps: int, lr: float, order: str = "time") -> dict:
    """The recipe's motion module on the pairs (true depth), Adam on the photometric loss."""
    torch.manual_seed(0)
    net = PoseNet("endo_resnet18", "none", 0.01, pair_encoder_args("endo_resnet18"))
    opt = torch.optim.Adam(net.parameters(), lr=lr)

    offsets = torch.tensor(pairs["offset"])

    def poses() -> torch.Tensor:
        out = torch.empty(len(offsets), 4, 4)
        for off in offsets.unique().tolist():  # one batch per offset (the pair order depends on it)
            i = (offsets == off).nonzero().squeeze(1)
            out[i] = pose_source_target(net, pairs["source"][i], pairs["target"][i], off, order)
        return out

    report("posenet at initialisation", pairs, poses().detach())
    for _ in range(steps):
        loss = photometric_loss(pairs, poses())
        opt.zero_grad()
        loss.backward()
        opt.step()
    return report(f"posenet ({order}), {steps} steps, Adam {lr:g}", pairs, poses().detach())


def motion_stats(seeds: list[int], frames: int, rotation_scale: float) -> None:
    """Per-frame relative motion of the renderer's trajectories (no rendering)."""
    for seed in seeds:
        P = torch.from_numpy(EndoscopyScene(seed, frames, rotation_scale=rotation_scale)._poses)
        rel = relative_pose(P[:-1], P[1:])  # T_(i+1)_i
        rv = rotation_vector(rel[:, :3, :3])
        ang = rv.norm(dim=1).rad2deg()
        roll = rv[:, 2].abs().rad2deg()
        other = rv[:, :2].norm(dim=1).rad2deg()
        t = rel[:, :3, 3].norm(dim=1)
        print(f"seed {seed} (rotation_scale {rotation_scale:g}): rotation {ang.mean():.2f} deg/frame "
              f"(range {ang.min():.2f}-{ang.max():.2f}), |roll| {roll.mean():.2f}, pitch/yaw {other.mean():.2f}; "
              f"translation {t.mean():.2f} mm/frame")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--probes", default="free,posenet")
    parser.add_argument("--seed", type=int, default=1, help="renderer sequence seed")
    parser.add_argument("--height", type=int, default=64)
    parser.add_argument("--width", type=int, default=96)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--lr", type=float, default=None, help="default: 3e-3 free, 1e-4 posenet")
    parser.add_argument("--rotation-scale", type=float, default=1.0)
    parser.add_argument("--motion-stats", action="store_true")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    if args.motion_stats:  # the sequences of `depthstream synth --seed 0 --sequences 6 --frames 16`
        motion_stats(sequence_seeds(0, 6), 16, args.rotation_scale)
    seq = render_sequence(args.seed, 6, args.height, args.width, args.rotation_scale)
    pairs = pairs_of(seq, [1, 2, 3, 4])
    report("true motion", pairs, pairs["true"])
    report("identity", pairs, torch.eye(4).expand_as(pairs["true"]).clone())
    for probe in [p for p in args.probes.split(",") if p]:
        if probe == "free":
            free_probe(pairs, args.steps, args.lr or 3e-3)
        elif probe == "posenet":
            posenet_probe(pairs, args.steps, args.lr or 1e-4)
        else:
            parser.error(f"unknown probe {probe!r}; choose free or posenet.")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
