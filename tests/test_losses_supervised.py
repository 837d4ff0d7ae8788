"""Masked supervised depth losses against hand-computed values, and a one-batch overfit."""

from __future__ import annotations

import pytest
import torch

from depthstream.config import ModelConfig
from depthstream.geometry.depth import disp_to_depth
from depthstream.losses import masked_berhu, masked_l1, masked_l2, supervised_depth_loss
from depthstream.losses.smoothness import edge_aware_smoothness
from depthstream.models import build_depth_net

# 2x2 example: residuals 0.1, (invalid: gt 0, pred 50), 2.0, 1.0
PRED = torch.tensor([[[[1.1, 50.0], [3.0, 2.0]]]], dtype=torch.float64)
GT = torch.tensor([[[[1.0, 0.0], [1.0, 3.0]]]], dtype=torch.float64)
MASK = GT > 0


def test_masked_l1_hand_computed():
    assert masked_l1(PRED, GT, MASK).item() == pytest.approx((0.1 + 2.0 + 1.0) / 3)


def test_masked_l2_hand_computed():
    assert masked_l2(PRED, GT, MASK).item() == pytest.approx((0.01 + 4.0 + 1.0) / 3)


def test_masked_berhu_hand_computed():
    # c = 0.2 * max valid |r| = 0.4 (the invalid residual 50 must not set c)
    # 0.1 <= c -> 0.1 ; 2 -> (4 + 0.16) / 0.8 = 5.2 ; 1 -> (1 + 0.16) / 0.8 = 1.45
    assert masked_berhu(PRED, GT, MASK).item() == pytest.approx((0.1 + 5.2 + 1.45) / 3)


def test_masked_losses_without_valid_pixels_are_zero():
    none = torch.zeros_like(MASK)
    for fn in (masked_l1, masked_l2, masked_berhu):
        assert fn(PRED, GT, none).item() == 0.0
    assert masked_berhu(GT, GT, MASK).item() == 0.0  # c = 0: no division by zero


def test_berhu_is_l1_below_c_and_scaled_l2_above():
    big = 5.0
    c = 0.2 * big
    for r in [0.0, 0.3, 0.99, 1.0, 1.01, 2.5, 4.0]:
        pred = torch.tensor([[[[big, r]]]], dtype=torch.float64, requires_grad=True)
        gt = torch.zeros(1, 1, 1, 2, dtype=torch.float64)
        mask = torch.ones(1, 1, 1, 2, dtype=torch.bool)
        loss = masked_berhu(pred, gt, mask)
        value_r = 2 * loss.item() - (big**2 + c**2) / (2 * c)
        expected = r if r <= c else (r**2 + c**2) / (2 * c)
        assert value_r == pytest.approx(expected, abs=1e-12), r
        loss.backward()
        if r > 0:  # d/dr of the mean over 2 pixels: 1/2 in the L1 part, r/(2c) in the L2 part
            assert pred.grad[0, 0, 0, 1].item() == pytest.approx((1.0 if r <= c else r / c) / 2), r


def test_supervised_loss_masks_and_averages_scales():
    gt = torch.zeros(1, 1, 4, 4)
    gt[..., :2, :] = 1.0  # top half valid
    image = torch.rand(1, 3, 4, 4)
    scales = [torch.full((1, 1, 4, 4), 2.0), torch.full((1, 1, 2, 2), 4.0)]
    out = supervised_depth_loss(scales, gt, image, loss="l1")
    # constant depth: no smoothness; L1 per scale 1 and 3 -> mean 2
    assert out["depth_loss"].item() == pytest.approx(2.0)
    assert out["smoothness_loss"].item() == pytest.approx(0.0, abs=1e-7)
    assert out["loss"].item() == pytest.approx(2.0)
    l2 = supervised_depth_loss(scales, gt, image, loss="l2")
    assert l2["depth_loss"].item() == pytest.approx((1.0 + 9.0) / 2)
    with pytest.raises(ValueError, match="depth loss"):
        supervised_depth_loss(scales, gt, image, loss="l3")


def test_supervised_loss_upsamples_each_scale_to_gt():
    gt = torch.ones(1, 1, 4, 4)
    coarse = torch.tensor([[[[1.0, 3.0], [1.0, 3.0]]]])
    out = supervised_depth_loss([coarse], gt, torch.rand(1, 3, 4, 4), smoothness_weight=0.0)
    # bilinear (align_corners=False) columns of a [1, 3] row at width 4: 1, 1.5, 2.5, 3
    assert out["depth_loss"].item() == pytest.approx((0 + 0.5 + 1.5 + 2.0) / 4)


def test_supervised_loss_smoothness_hand_computed():
    # uniform image: edge weights exp(0) = 1. Inverse depth = 1 + u along x.
    # scale 0 (W=4): disp 1..4, mean 2.5, |dx d*| = 0.4 ; scale 1 (W=2): 1, 2, mean 1.5 -> 2/3, /2
    image = torch.full((1, 3, 4, 4), 0.5)
    disp0 = torch.arange(1.0, 5.0).view(1, 1, 1, 4).expand(1, 1, 4, 4)
    disp1 = torch.arange(1.0, 3.0).view(1, 1, 1, 2).expand(1, 1, 2, 2)
    gt = torch.ones(1, 1, 4, 4)
    out = supervised_depth_loss([1 / disp0, 1 / disp1], gt, image, smoothness_weight=0.001)
    expected_smooth = (0.4 + (2 / 3) / 2) / 2
    assert out["smoothness_loss"].item() == pytest.approx(expected_smooth, rel=1e-5)
    assert out["loss"].item() == pytest.approx(
        out["depth_loss"].item() + 0.001 * expected_smooth, rel=1e-6
    )
    # and it is the shared eq. 2 implementation on mean-normalised inverse depth
    assert edge_aware_smoothness(disp0, image).item() == pytest.approx(0.4, rel=1e-5)


@pytest.fixture
def one_thread():
    """One intra-op thread: the 2 shared cores are oversubscribed, where spinning threads crawl."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_tiny_depth_net_overfits_one_batch(one_thread):
    torch.manual_seed(0)
    h, w = 64, 96
    # depth bounds that bracket the ground truth (1-4 m) keep sigmoid away from saturation
    net = build_depth_net(
        ModelConfig(encoder="resnet18", pretrained="none", min_depth=0.5, max_depth=10.0)
    )
    net.train()
    v = torch.linspace(0, 1, h).view(1, 1, h, 1)
    image = 0.8 * v.expand(2, 3, h, w) + 0.2 * torch.rand(2, 3, h, w)  # a ground plane's shading
    gt = (1.0 + 3.0 * v).expand(2, 1, h, w).clone()  # depth 1-4 m down the image
    gt[torch.rand_like(gt) < 0.7] = 0  # sparse, like projected LiDAR
    optim = torch.optim.Adam(net.parameters(), lr=1e-3)
    losses: list[float] = []
    for _ in range(60):
        out = net(image)
        depths = [disp_to_depth(d, net.min_depth, net.max_depth)[1] for d in out["disp"]]
        terms = supervised_depth_loss(depths, gt, image)
        optim.zero_grad()
        terms["loss"].backward()
        optim.step()
        losses.append(terms["loss"].item())
        assert torch.isfinite(terms["loss"])
        if losses[-1] < 0.5 * losses[0]:
            break
    assert losses[-1] < 0.5 * losses[0], losses
