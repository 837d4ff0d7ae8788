"""train.amp: which precision and memory format each setting trains in, and that "auto" keeps the loss."""

from __future__ import annotations

import pytest
import torch

from depthstream.config import ModelConfig
from depthstream.geometry.depth import disp_to_depth
from depthstream.losses import supervised_depth_loss
from depthstream.models import build_depth_net
from depthstream.models import depth_net as depth_net_module
from depthstream.training.trainer import resolve_amp, train_step


def test_resolve_amp_follows_the_device_and_the_cpu(monkeypatch):
    assert resolve_amp(False, torch.device("cpu")) == (None, None, False)
    monkeypatch.setattr(depth_net_module, "cpu_has_fast_bf16", lambda: True)
    for amp in ("auto", True):
        assert resolve_amp(amp, torch.device("cpu")) == (torch.bfloat16, None, True)
    monkeypatch.setattr(depth_net_module, "cpu_has_fast_bf16", lambda: False)
    assert resolve_amp("auto", torch.device("cpu")) == (None, None, False)  # no emulated bf16
    dtype, scaler, channels_last = resolve_amp("auto", torch.device("cuda"))
    assert dtype is torch.float16 and isinstance(scaler, torch.amp.GradScaler) and channels_last


def test_amp_auto_step_keeps_the_first_loss_and_updates_like_fp32():
    if not depth_net_module.cpu_has_fast_bf16():
        pytest.skip("this CPU has no native bf16: amp auto trains in float32 here")
    torch.set_num_threads(1)
    g = torch.Generator().manual_seed(0)
    image = torch.rand(2, 3, 64, 96, generator=g)
    gt = 5 + 20 * torch.rand(2, 1, 64, 96, generator=g)
    batch = {"image": image, "depth": gt}

    def objective(model, batch):
        out = model(batch["image"])
        depths = [disp_to_depth(d, model.min_depth, model.max_depth)[1] for d in out["disp"]]
        return supervised_depth_loss(depths, batch["depth"], batch["image"]), out

    losses, steps = {}, {}
    for amp in (False, "auto"):
        torch.manual_seed(0)
        model = build_depth_net(ModelConfig()).train()
        before = torch.cat([p.detach().flatten() for p in model.parameters()])
        dtype, scaler, channels_last = resolve_amp(amp, torch.device("cpu"))
        if channels_last:
            model.to(memory_format=torch.channels_last)
        optimizer = torch.optim.Adam(model.parameters(), lr=1e-4)
        out, _ = train_step(model, objective, batch, optimizer, scaler, dtype)
        losses[amp] = float(out["loss"])
        steps[amp] = torch.cat([p.detach().flatten() for p in model.parameters()]) - before
    assert abs(losses["auto"] - losses[False]) <= 2**-8 * abs(losses[False])  # within bf16 rounding
    # Adam's first step moves each weight by about ±lr along its gradient's sign: the bf16
    # gradients point the same way as the fp32 ones for nearly every weight that moved
    moved = (steps[False].abs() > 1e-6) & (steps["auto"].abs() > 1e-6)
    agree = (steps[False][moved].sign() == steps["auto"][moved].sign()).float().mean()
    assert moved.float().mean() > 0.5 and agree > 0.9, (float(moved.float().mean()), float(agree))
