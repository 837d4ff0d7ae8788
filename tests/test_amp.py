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


# ------------------------------------------------------------------ the fast photometric path


def test_box_mean_is_avg_pool_forward_and_backward():
    from depthstream.losses.photometric import box_mean_3x3

    g = torch.Generator().manual_seed(0)
    x = torch.rand(2, 3, 9, 13, generator=g, requires_grad=True)
    upstream = torch.randn(2, 3, 7, 11, generator=g)
    (ref_grad,) = torch.autograd.grad(torch.nn.functional.avg_pool2d(x, 3, 1), x, upstream)
    (grad,) = torch.autograd.grad(box_mean_3x3(x), x, upstream)
    torch.testing.assert_close(box_mean_3x3(x), torch.nn.functional.avg_pool2d(x, 3, 1), atol=1e-6, rtol=1e-6)
    torch.testing.assert_close(grad, ref_grad, atol=1e-6, rtol=1e-6)
    assert torch.autograd.gradcheck(box_mean_3x3, torch.rand(1, 2, 5, 6, dtype=torch.float64, requires_grad=True))


def test_batched_photometric_errors_equal_the_per_image_error():
    from depthstream.losses.photometric import photometric_error, photometric_errors, ssim_target

    g = torch.Generator().manual_seed(0)
    target = torch.rand(2, 3, 12, 17, generator=g)
    preds = [torch.rand(2, 3, 12, 17, generator=g, requires_grad=True) for _ in range(3)]
    upstream = torch.rand(2, 3, 12, 17, generator=g)
    for alpha in (0.85, 0.0):
        ref = torch.cat([photometric_error(p, target, alpha) for p in preds], 1)
        ref_grads = torch.autograd.grad(ref, preds, upstream)
        for stats in (None, ssim_target(target)):
            out = photometric_errors(preds, target, alpha, stats)
            assert out.shape == (2, 3, 12, 17)
            torch.testing.assert_close(out, ref, atol=2e-6, rtol=1e-6)  # float32 rounding
            for grad, ref_grad in zip(torch.autograd.grad(out, preds, upstream), ref_grads):
                torch.testing.assert_close(grad, ref_grad, atol=1e-5, rtol=1e-5)


def test_fused_ssim_backward_is_the_derivative_and_a_differentiable_target_falls_back():
    from depthstream.losses.photometric import (
        _FusedSsim,
        photometric_error,
        photometric_errors,
        ssim_target,
    )

    g = torch.Generator().manual_seed(1)
    y = torch.rand(2, 3, 6, 7, dtype=torch.float64, generator=g)
    st = ssim_target(y)
    xp = torch.rand(3, 2, 3, 8, 9, dtype=torch.float64, generator=g, requires_grad=True)
    assert torch.autograd.gradcheck(lambda t: _FusedSsim.apply(t, st.padded, st.mu, st.mu_sq, st.sigma), xp)
    target = torch.rand(1, 3, 6, 7, generator=g, requires_grad=True)
    pred = torch.rand(1, 3, 6, 7, generator=g)
    (grad,) = torch.autograd.grad(photometric_errors([pred], target).sum(), target)
    (ref,) = torch.autograd.grad(photometric_error(pred, target).sum(), target)
    torch.testing.assert_close(grad, ref)
