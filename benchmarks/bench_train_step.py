"""Training speed: one self-supervised monocular step of depthstream against monodepth2's own step.

Prints one table (images/s of a whole step: forward of the depth and pose nets, the loss,
backward, Adam) with the machine and its load:

* **monodepth2, fp32** — Godard et al. 2019's step as published in nianticlabs/monodepth2,
  re-implemented here from its ``trainer.py`` (``process_batch``, ``predict_poses``,
  ``generate_images_pred``, ``compute_reprojection_loss``, ``compute_losses``) and
  ``layers.py`` / ``networks/`` (ResNet-18 encoders with ``(x - 0.45) / 0.225``, the depth
  decoder of ELU ``Conv3x3`` blocks with reflection padding and nearest upsampling, the pose
  decoder with its 0.01 output scale, ``BackprojectDepth`` / ``Project3D``, the 3x3 SSIM,
  ``get_smooth_loss``), default options: frames 0 / -1 / +1, four scales each upsampled to
  the input size (``v1_multiscale`` off), per-pixel minimum reprojection with auto-masking
  (the identity reprojection computed in every scale, as its loop does), smoothness 1e-3 /
  2^scale on mean-normalised disparity, separate ResNet pose encoder on frame pairs.
* **depthstream** — ``configs/monodepth2_driving.yaml``'s objective (``MonocularObjective``)
  through the trainer's :func:`~depthstream.training.trainer.train_step`, in fp32, and with
  ``train.amp: auto`` (:func:`~depthstream.training.trainer.resolve_amp`: bf16 autocast +
  channels_last on CPUs with native bf16, fp16 + GradScaler on CUDA).

Steps are timed in interleaved rounds (every variant once per round) so a load change on a
shared machine hits all alike; the ratio column is the median over rounds of monodepth2's
step time over the variant's in the same round.

``--loss-curve N`` instead trains the quickstart (``configs/quickstart.yaml``, on the
rendered quickstart data) for N steps three times from the same initial weights and batches:
in fp32, in fp32 with every weight moved by one rounding step (one ulp, up or down at random:
:func:`perturb_one_ulp`), and with ``train.amp: auto``, and prints each run's relative
difference from the plain fp32 curve. The perturbed fp32 run is the yardstick: it shows how
far two fp32 runs that differ by a single rounding drift apart (training is chaotic), so the
issue's criterion "the first 50 losses within bf16 rounding" is read as "within the fp32
run-to-run envelope".

Measured 2026-12-15 on the 2-core Intel Xeon dev machine (AVX512-BF16 / AMX), loaded by other
jobs (load average 7-8): ``--loss-curve 50 --threads 1`` on the quickstart data
(``QUICKSTART_DATA``, 96x320, batch 8): step 1 equal in all three runs; steps 1-10 mean
relative difference 0.03 % (fp32 one ulp off) / 0.07 % (amp), max 0.19 % / 0.55 %; steps
11-25 mean 2.9 % / 5.7 % (max 12.8 % / 37 %, one step where the amp run's loss fell earlier);
steps 26-50 mean 7.1 % / 6.3 % (max 18.6 % / 19.2 %); 50-step mean losses fp32 13.95, one ulp
off 14.09, amp 13.74. The amp curve drifts from fp32 as far as fp32 drifts from itself after
one rounding, so ``train.amp`` defaults to ``auto``. The end metric agrees: the quickstart cut
to 4 of its 12 epochs (test abs_rel of best.pt, seeds 0 / 1): fp32 0.215 / 0.279, amp 0.280 /
0.244 — the seed spread at this budget (0.064 in fp32) is as large as the fp32-amp gap.

The speed table: the amp step's profile (``torch.profiler``, 192x640, batch 4, 2 threads,
load 0.7, 2.2 s/step) had SSIM's ``avg_pool2d`` as its largest op (17 % of the step, above
the convolutions' backward at 13 %) and its backward another 7 %: 50 pooling calls, five per
photometric error, ten errors per step; elementwise ``mul`` / ``add`` / ``div`` (mostly the
SSIM formula's maps and their gradients) 18 %. :func:`~depthstream.losses.photometric.photometric_errors` now batches the
two sources, computes the target's SSIM half once per loss, uses separable 3x3 box sums (2x
``avg_pool2d`` forward + backward) and one fused SSIM autograd node: the monodepth2 loss's
forward + backward takes 0.64x its previous CPU time (1 thread, same inputs, same loss value),
and the whole amp step 1/1.3 of its time with the per-source error (1 thread, 3 interleaved
rounds, load 6-7). Table, ``--rounds 2 --threads 1`` at load average 6-7 (the 2-thread run at
load 8-9 was meaningless: 85 s/step for monodepth2, every variant starved in OpenMP barriers):
monodepth2 32.4 s/step (0.12 images/s), depthstream fp32 28.7 s (1.14x), amp auto 13.9 s
(0.29 images/s, 2.33x monodepth2): the 2x goal is met at 1 thread. ``--rounds 3 --threads 2``
at load 3.6 (noisy: monodepth2 4.0-24 s per round): fp32 1.03x, amp auto 2.52x (per-round
median; the least-contended round 3.99 s against 1.58 s). The remaining profile (1 thread): the
convolutions' backward 16 %, elementwise add / mul / div 29 % (the warp, the smoothness, the
fused SSIM's maps, batch norm), ``copy_`` 7.5 % (1500 calls: autocast's bf16 weight copies
and layout conversions), convolutions forward 6 %.

Usage::

    python benchmarks/bench_train_step.py                    # 192x640, batch 4, 5 rounds
    python benchmarks/bench_train_step.py --rounds 3 --threads 2
    python benchmarks/bench_train_step.py --loss-curve 50 --data quickstart_out/data
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
import torchvision
from torch import Tensor, nn

from depthstream.inference.speed import machine_description

ROOT = Path(__file__).resolve().parents[1]
BF16_EPS = 2.0**-8  # bf16's relative rounding step (8 bits of mantissa)


# ------------------------------------------------------------------ monodepth2, as published


class Md2Encoder(nn.Module):
    """monodepth2's ``ResnetEncoder`` (ResNet-18; 2 images: a 6-channel first convolution)."""

    def __init__(self, num_input_images: int = 1):
        super().__init__()
        net = torchvision.models.resnet18(weights=None)
        if num_input_images > 1:
            net.conv1 = nn.Conv2d(3 * num_input_images, 64, 7, 2, 3, bias=False)
        self.net = net

    def forward(self, x: Tensor) -> list[Tensor]:
        n = self.net
        x = (x - 0.45) / 0.225
        f0 = n.relu(n.bn1(n.conv1(x)))
        f1 = n.layer1(n.maxpool(f0))
        f2 = n.layer2(f1)
        f3 = n.layer3(f2)
        return [f0, f1, f2, f3, n.layer4(f3)]


def _conv_block(c_in: int, c_out: int, elu: bool = True) -> nn.Sequential:
    """monodepth2's ``Conv3x3`` (reflection pad 1, 3x3) followed by ELU (``ConvBlock``)."""
    layers: list[nn.Module] = [nn.ReflectionPad2d(1), nn.Conv2d(c_in, c_out, 3)]
    return nn.Sequential(*layers, nn.ELU(inplace=True)) if elu else nn.Sequential(*layers)


class Md2DepthDecoder(nn.Module):
    """monodepth2's ``DepthDecoder``: widths 16 ... 256, skips, sigmoid disparities at scales 0-3."""

    def __init__(self, enc=(64, 64, 128, 256, 512), dec=(16, 32, 64, 128, 256)):
        super().__init__()
        self.up0 = nn.ModuleList([_conv_block(enc[-1] if i == 4 else dec[i + 1], dec[i]) for i in range(5)])
        self.up1 = nn.ModuleList([_conv_block(dec[i] + (enc[i - 1] if i > 0 else 0), dec[i]) for i in range(5)])
        self.disp = nn.ModuleList([_conv_block(dec[s], 1, elu=False) for s in range(4)])

    def forward(self, features: list[Tensor]) -> dict[int, Tensor]:
        x, out = features[-1], {}
        for i in range(4, -1, -1):
            x = [F.interpolate(self.up0[i](x), scale_factor=2, mode="nearest")]
            if i > 0:
                x.append(features[i - 1])
            x = self.up1[i](torch.cat(x, 1))
            if i < 4:
                out[i] = torch.sigmoid(self.disp[i](x))
        return out


class Md2PoseDecoder(nn.Module):
    """monodepth2's ``PoseDecoder`` for frame pairs: squeeze, two 3x3, 1x1 to 2 x 6, mean, x 0.01."""

    def __init__(self):
        super().__init__()
        self.squeeze = nn.Conv2d(512, 256, 1)
        self.pose0 = nn.Conv2d(256, 256, 3, 1, 1)
        self.pose1 = nn.Conv2d(256, 256, 3, 1, 1)
        self.pose2 = nn.Conv2d(256, 12, 1)

    def forward(self, feature: Tensor) -> tuple[Tensor, Tensor]:
        x = F.relu(self.squeeze(feature))
        x = F.relu(self.pose1(F.relu(self.pose0(x))))
        out = 0.01 * self.pose2(x).mean(3).mean(2).view(-1, 2, 1, 6)
        return out[..., :3], out[..., 3:]


def rot_from_axisangle(vec: Tensor) -> Tensor:
    """``(B, 1, 3)`` axis-angle → ``(B, 4, 4)`` rotation (monodepth2 ``layers.rot_from_axisangle``)."""
    angle = torch.norm(vec, 2, 2, True)
    axis = vec / (angle + 1e-7)
    ca, sa = torch.cos(angle), torch.sin(angle)
    c = 1 - ca
    x, y, z = (axis[..., i].unsqueeze(1) for i in range(3))
    rot = torch.zeros(vec.shape[0], 4, 4, device=vec.device)
    entries = [
        (0, 0, x * x * c + ca), (0, 1, x * y * c - z * sa), (0, 2, z * x * c + y * sa),
        (1, 0, x * y * c + z * sa), (1, 1, y * y * c + ca), (1, 2, y * z * c - x * sa),
        (2, 0, z * x * c - y * sa), (2, 1, y * z * c + x * sa), (2, 2, z * z * c + ca),
    ]
    for i, j, value in entries:
        rot[:, i, j] = value.reshape(-1)
    rot[:, 3, 3] = 1
    return rot


def transformation_from_parameters(axisangle: Tensor, translation: Tensor, invert: bool) -> Tensor:
    """monodepth2 ``layers.transformation_from_parameters``: ``T·R``, or ``Rᵀ·(−t)`` inverted."""
    r = rot_from_axisangle(axisangle)
    t = translation.clone().reshape(-1, 3, 1)
    if invert:
        r, t = r.transpose(1, 2), -t
    tm = torch.eye(4, device=t.device).repeat(t.shape[0], 1, 1)
    tm[:, :3, 3:] = t
    return r @ tm if invert else tm @ r


def md2_ssim(x: Tensor, y: Tensor) -> Tensor:
    """monodepth2 ``layers.SSIM``: reflection pad, 3x3 average pools, ``clamp((1 - SSIM) / 2, 0, 1)``."""
    x, y = F.pad(x, (1, 1, 1, 1), mode="reflect"), F.pad(y, (1, 1, 1, 1), mode="reflect")
    mu_x, mu_y = F.avg_pool2d(x, 3, 1), F.avg_pool2d(y, 3, 1)
    sigma_x = F.avg_pool2d(x**2, 3, 1) - mu_x**2
    sigma_y = F.avg_pool2d(y**2, 3, 1) - mu_y**2
    sigma_xy = F.avg_pool2d(x * y, 3, 1) - mu_x * mu_y
    n = (2 * mu_x * mu_y + 0.01**2) * (2 * sigma_xy + 0.03**2)
    d = (mu_x**2 + mu_y**2 + 0.01**2) * (sigma_x + sigma_y + 0.03**2)
    return torch.clamp((1 - n / d) / 2, 0, 1)


def md2_reprojection(pred: Tensor, target: Tensor) -> Tensor:
    """monodepth2 ``compute_reprojection_loss``: ``0.85 SSIM + 0.15 L1``, channel means, ``(B, 1, H, W)``."""
    l1 = (target - pred).abs().mean(1, True)
    return 0.85 * md2_ssim(pred, target).mean(1, True) + 0.15 * l1


def md2_smooth(disp: Tensor, img: Tensor) -> Tensor:
    """monodepth2 ``layers.get_smooth_loss``: edge-aware first-order smoothness."""
    gx = (disp[:, :, :, :-1] - disp[:, :, :, 1:]).abs()
    gy = (disp[:, :, :-1, :] - disp[:, :, 1:, :]).abs()
    ix = (img[:, :, :, :-1] - img[:, :, :, 1:]).abs().mean(1, True)
    iy = (img[:, :, :-1, :] - img[:, :, 1:, :]).abs().mean(1, True)
    return (gx * torch.exp(-ix)).mean() + (gy * torch.exp(-iy)).mean()


class Monodepth2Step:
    """One training step of monodepth2's trainer at ``(batch, height, width)`` (module docstring)."""

    def __init__(self, batch: int, height: int, width: int, device: torch.device):
        torch.manual_seed(0)
        self.encoder, self.decoder = Md2Encoder().to(device), Md2DepthDecoder().to(device)
        self.pose_encoder, self.pose_decoder = Md2Encoder(2).to(device), Md2PoseDecoder().to(device)
        params = [p for m in (self.encoder, self.decoder, self.pose_encoder, self.pose_decoder) for p in m.parameters()]
        self.optimizer = torch.optim.Adam(params, lr=1e-4)
        ys, xs = torch.meshgrid(torch.arange(height, dtype=torch.float32), torch.arange(width, dtype=torch.float32), indexing="ij")
        self.pix = torch.stack([xs.reshape(-1), ys.reshape(-1), torch.ones(height * width)]).to(device).expand(batch, 3, -1)
        self.ones = torch.ones(batch, 1, height * width, device=device)
        self.size = (batch, height, width)

    def _warp(self, image: Tensor, depth: Tensor, K: Tensor, inv_K: Tensor, T: Tensor) -> Tensor:
        """``BackprojectDepth`` + ``Project3D`` + ``grid_sample(padding_mode="border")``."""
        b, h, w = self.size
        cam = torch.cat([depth.view(b, 1, -1) * (inv_K[:, :3, :3] @ self.pix), self.ones], 1)
        p = (K @ T)[:, :3, :] @ cam
        pix = (p[:, :2] / (p[:, 2:3] + 1e-7)).view(b, 2, h, w).permute(0, 2, 3, 1)
        pix = torch.stack([pix[..., 0] / (w - 1), pix[..., 1] / (h - 1)], -1)
        return F.grid_sample(image, (pix - 0.5) * 2, padding_mode="border", align_corners=False)

    def __call__(self, inputs: dict) -> float:
        """``inputs``: ``color`` / ``color_aug`` ``{frame: (B, 3, H, W)}``, ``color_scaled`` ``{scale: ...}``, ``K``, ``inv_K`` (4x4)."""
        color, aug, K, inv_K = inputs["color"], inputs["color_aug"], inputs["K"], inputs["inv_K"]
        disps = self.decoder(self.encoder(aug[0]))
        poses = {}
        for f in (-1, 1):
            pair = [aug[f], aug[0]] if f < 0 else [aug[0], aug[f]]
            axisangle, translation = self.pose_decoder(self.pose_encoder(torch.cat(pair, 1))[-1])
            poses[f] = transformation_from_parameters(axisangle[:, 0], translation[:, 0], invert=f < 0)
        total = 0.0
        for scale in range(4):
            disp = F.interpolate(disps[scale], self.size[1:], mode="bilinear", align_corners=False)
            depth = 1 / (1 / 100 + (1 / 0.1 - 1 / 100) * disp)
            repro = torch.cat([md2_reprojection(self._warp(color[f], depth, K, inv_K, poses[f]), color[0]) for f in (-1, 1)], 1)
            identity = torch.cat([md2_reprojection(color[f], color[0]) for f in (-1, 1)], 1)
            identity = identity + torch.randn(identity.shape, device=identity.device) * 1e-5
            loss = torch.min(torch.cat([identity, repro], 1), dim=1)[0].mean()
            d = disps[scale]
            norm = d / (d.mean(2, True).mean(3, True) + 1e-7)
            total = total + loss + 1e-3 * md2_smooth(norm, inputs["color_scaled"][scale]) / (2**scale)
        total = total / 4
        self.optimizer.zero_grad()
        total.backward()
        self.optimizer.step()
        return float(total.detach())


# ------------------------------------------------------------------ depthstream's step


def depthstream_step(batch: int, height: int, width: int, device: torch.device, amp: object) -> Callable[[dict], float]:
    """``configs/monodepth2_driving.yaml``'s objective through ``train_step`` with ``train.amp = amp``."""
    from depthstream.config import load_config
    from depthstream.models.depth_net import build_depth_net
    from depthstream.training.run import build_objective
    from depthstream.training.trainer import build_optimizer, resolve_amp, train_step

    cfg = load_config(ROOT / "configs" / "monodepth2_driving.yaml", [f"data.height={height}", f"data.width={width}"])
    torch.manual_seed(0)
    model, objective = build_depth_net(cfg.model).to(device).train(), build_objective(cfg).to(device).train()
    amp_dtype, scaler, channels_last = resolve_amp(amp, device)
    if channels_last:
        model.to(memory_format=torch.channels_last)
        objective.to(memory_format=torch.channels_last)
    optimizer = build_optimizer(list(model.parameters()) + list(objective.parameters()), cfg.optim)

    def run(inputs: dict) -> float:
        losses, _ = train_step(model, objective, inputs["depthstream"], optimizer, scaler, amp_dtype)
        return float(losses["loss"])

    return run


def make_inputs(batch: int, height: int, width: int, device: torch.device) -> dict:
    """Three frames of a smooth random scene at 4 scales, in both trainers' batch layouts (not timed)."""
    g = torch.Generator().manual_seed(0)
    base = F.interpolate(torch.rand(batch, 3, height // 8, width // 8 + 2, generator=g), (height, width + 16), mode="bilinear")
    frames = {f: base[..., 8 + 4 * f: 8 + 4 * f + width].contiguous().to(device) for f in (-1, 0, 1)}
    K = torch.tensor([[0.58 * width, 0, 0.5 * width, 0], [0, 1.92 * height, 0.5 * height, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])
    K = K.expand(batch, 4, 4).to(device)
    scaled = {s: F.interpolate(frames[0], (height // 2**s, width // 2**s), mode="area") for s in range(4)}
    ds = {"image": frames[0], "K": K[:, :3, :3].contiguous(), "context": torch.stack([frames[-1], frames[1]], 1),
          "depth": torch.zeros(batch, 1, height, width, device=device)}
    return {"color": frames, "color_aug": frames, "color_scaled": scaled, "K": K, "inv_K": torch.linalg.inv(K),
            "depthstream": ds}


def time_steps(variants: dict[str, Callable[[dict], float]], inputs: dict, rounds: int) -> dict[str, list[float]]:
    """Seconds per step of every variant, one step each per round after one warm-up round."""
    times: dict[str, list[float]] = {name: [] for name in variants}
    for r in range(rounds + 1):
        for name, step in variants.items():
            start = time.perf_counter()
            step(inputs)
            if r > 0:
                times[name].append(time.perf_counter() - start)
    return times


def speed_table(args: argparse.Namespace, device: torch.device) -> None:
    """The images/s table (module docstring)."""
    b, h, w = args.batch, args.height, args.width
    inputs = make_inputs(b, h, w, device)
    variants = {
        "monodepth2 (its networks and loss), fp32": Monodepth2Step(b, h, w, device),
        "depthstream, fp32 (train.amp: false)": depthstream_step(b, h, w, device, False),
        "depthstream, train.amp: auto": depthstream_step(b, h, w, device, "auto"),
    }
    from depthstream.training.trainer import resolve_amp

    amp_dtype, _, cl = resolve_amp("auto", device)
    times = time_steps(variants, inputs, args.rounds)
    ref = times[next(iter(variants))]
    print(machine_description(device))
    print(f"\none self-supervised monocular step at {h}x{w}, batch {b} (frames 0/-1/+1, 4 scales, Adam), "
          f"{args.rounds} interleaved rounds after 1 warm-up; amp auto here = {amp_dtype} autocast"
          f"{' + channels_last' if cl else ''}\n")
    print("| step | s/step (median) | min ... max | images/s | × monodepth2 (per-round median) |")
    print("|---|---:|---:|---:|---:|")
    for name, t in times.items():
        ratio = statistics.median(r / x for r, x in zip(ref, t))
        print(f"| {name} | {statistics.median(t):.2f} | {min(t):.2f} ... {max(t):.2f} | "
              f"{b / statistics.median(t):.2f} | {ratio:.2f}× |")


def perturb_one_ulp(module: nn.Module, seed: int = 0) -> None:
    """Move every float32 weight of ``module`` by one rounding step (one ulp), up or down at random."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            up = torch.rand(p.shape, generator=g) < 0.5
            p.copy_(torch.where(up, torch.nextafter(p, torch.full_like(p, math.inf)),
                                torch.nextafter(p, torch.full_like(p, -math.inf))))


def quickstart_curve(cfg, dataset, device: torch.device, steps: int, amp: object, perturb: bool) -> np.ndarray:
    """The quickstart's first ``steps`` losses from seed 0's weights and fixed batches (``train.amp = amp``)."""
    from depthstream.models.depth_net import build_depth_net
    from depthstream.training.run import build_objective
    from depthstream.training.trainer import build_optimizer, resolve_amp, train_step

    torch.manual_seed(0)
    model, objective = build_depth_net(cfg.model).to(device).train(), build_objective(cfg)
    modules = [model] + ([objective.to(device).train()] if isinstance(objective, nn.Module) else [])
    amp_dtype, scaler, channels_last = resolve_amp(amp, device)
    for i, module in enumerate(modules):
        if perturb:
            perturb_one_ulp(module, seed=i)
        if channels_last:
            module.to(memory_format=torch.channels_last)
    optimizer = build_optimizer([p for m in modules for p in m.parameters()], cfg.optim)
    losses = []
    for step in range(steps):
        torch.manual_seed(1000 + step)  # the same samples and augmentation draws in every run
        order = torch.randperm(len(dataset))[: cfg.train.batch_size].tolist()
        batch = torch.utils.data.default_collate([dataset[i] for i in order])
        batch = {k: v.to(device) if isinstance(v, Tensor) else v for k, v in batch.items()}
        out, _ = train_step(model, objective, batch, optimizer, scaler, amp_dtype)
        losses.append(float(out["loss"]))
    return np.array(losses)


def loss_curve(args: argparse.Namespace, device: torch.device) -> None:
    """The quickstart's first N losses: fp32, fp32 one ulp off, ``train.amp: auto`` (module docstring)."""
    from depthstream.config import load_config
    from depthstream.data.sequences import build_dataset
    from depthstream.training.trainer import resolve_amp

    data = Path(args.data)
    if not (data / "splits" / "train_files.txt").is_file():
        from depthstream.data.synth import synthesize
        from depthstream.quickstart import QUICKSTART_DATA

        synthesize(scene="driving", out=data, progress=False, **QUICKSTART_DATA)
    cfg = load_config(ROOT / "configs" / "quickstart.yaml", [f"data.root={data}"])
    dataset = build_dataset(cfg.data, "train", train=True)
    n = args.loss_curve
    ref = quickstart_curve(cfg, dataset, device, n, False, perturb=False)
    runs = {"fp32, weights 1 ulp off": quickstart_curve(cfg, dataset, device, n, False, perturb=True),
            f"amp auto ({resolve_amp('auto', device)[0]})": quickstart_curve(cfg, dataset, device, n, "auto", perturb=False)}
    print(machine_description(device))
    print(f"\nquickstart ({cfg.data.height}x{cfg.data.width}, batch {cfg.train.batch_size}), first {n} steps, same "
          f"batches; each run against plain fp32 (mean loss {ref.mean():.4f}); bf16 rounding {BF16_EPS:.2%}\n")
    print("| run | steps | mean loss | max rel. diff | mean rel. diff |")
    print("|---|---|---:|---:|---:|")
    for name, curve in runs.items():
        rel = np.abs(curve - ref) / np.abs(ref)
        for lo, hi in ((0, 1), (0, 10), (10, 25), (25, n), (0, n)):
            if lo < hi <= n:
                print(f"| {name} | {lo + 1}-{hi} | {curve[lo:hi].mean():.4f} | {rel[lo:hi].max():.2%} | {rel[lo:hi].mean():.2%} |")
    for name, curve in {"fp32": ref, **runs}.items():
        print(f"\nper step, {name}: " + ", ".join(f"{x:.4f}" for x in curve))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--height", type=int, default=192)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--batch", type=int, default=4)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--loss-curve", type=int, default=0, help="instead: N quickstart steps fp32 vs amp auto")
    parser.add_argument("--data", default="quickstart_out/data", help="the rendered quickstart data (--loss-curve)")
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    t0 = time.perf_counter()
    if args.loss_curve:
        loss_curve(args, device)
    else:
        speed_table(args, device)
    print(f"\nload average at the end: {', '.join(f'{x:.1f}' for x in os.getloadavg())} "
          f"(above {os.cpu_count()} cores means the timings were contended); {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
