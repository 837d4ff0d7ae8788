"""Godard et al. 2017's stereo objective (the atrous paper's eq. 1) on synthetic rectified pairs."""

import math

import pytest
import torch
import torch.nn.functional as F

from depthstream.geometry.depth import disparity_to_depth
from depthstream.losses.stereo import (
    reconstruct_views,
    scale_pyramid,
    sigmoid_to_disparity,
    stereo_loss,
)

H, W, D = 32, 96, 8  # image size and the true disparity in pixels (8, 4, 2, 1 px at scales 0-3)
SIZES = [(H >> s, W >> s) for s in range(4)]




def stereo_pair(batch: int = 2) -> tuple[torch.Tensor, torch.Tensor]:
    """A random texture seen by two rectified cameras: ``left(u) = right(u - D)``.

    The texture is ``W + D`` wide with ``D`` black columns at each end, so that what one view
    sees beyond the other's border is black, which is what the zero-padded warp reads there:
    the true disparity then reconstructs both views exactly, at every scale.
    """
    texture = torch.rand(batch, 3, H, W + D)
    texture[..., :D] = 0
    texture[..., W:] = 0
    return texture[..., :W], texture[..., D:]


def constant_disp(left_px: float, right_px: float, batch: int = 2) -> list[torch.Tensor]:
    """Four scales of constant left/right disparities given in pixels at full resolution."""
    out = []
    for h, w in SIZES:
        d = torch.empty(batch, 2, h, w)
        d[:, 0], d[:, 1] = left_px / W, right_px / W
        out.append(d)
    return out


def test_true_disparity_reconstructs_both_views():
    left, right = stereo_pair()
    for disp in constant_disp(D, D):
        size = disp.shape[-2:]
        l_s, r_s = (F.interpolate(x, size=tuple(size), mode="area") for x in (left, right))
        left_est, right_est = reconstruct_views(disp, l_s, r_s)
        torch.testing.assert_close(left_est, l_s, atol=1e-5, rtol=0)
        torch.testing.assert_close(right_est, r_s, atol=1e-5, rtol=0)


def test_appearance_is_near_zero_for_the_true_disparity_only():
    left, right = stereo_pair()
    true = stereo_loss(constant_disp(D, D), left, right)["appearance"]
    assert true < 1e-4
    for wrong in [(0, 0), (2 * D, 2 * D), (-D, -D), (D, -D), (-D, D), (D, 0), (0, D)]:
        value = stereo_loss(constant_disp(*wrong), left, right)["appearance"]
        assert value > 0.05 and value > 500 * true, wrong


def test_true_disparity_minimises_the_appearance_loss():
    left, right = stereo_pair(batch=1)
    candidates = list(range(0, 2 * D + 1))
    values = [
        stereo_loss(constant_disp(d, d, 1), left, right)["appearance"].item() for d in candidates
    ]
    assert candidates[values.index(min(values))] == D


def test_lr_consistency_zero_for_consistent_maps_positive_otherwise():
    c = D / W
    # with edge padding a constant map resamples to itself: exactly consistent
    assert (
        stereo_loss(constant_disp(D, D), *stereo_pair(), padding_mode="border")["lr_consistency"]
        < 1e-7
    )
    # |d_l - d_r| per pixel and per direction, four scales, two directions: 8 |c1 - c2|
    lr = stereo_loss(constant_disp(D, 2 * D), *stereo_pair(), padding_mode="border")[
        "lr_consistency"
    ]
    assert math.isclose(lr.item(), 8 * c, rel_tol=1e-5)
    # monodepth's zero padding: the D_s columns read from outside are 0, |0 - c| on D_s / w_s = c
    # of each map: 8 c^2 in all
    lr = stereo_loss(constant_disp(D, D), *stereo_pair())["lr_consistency"]
    assert math.isclose(lr.item(), 8 * c * c, rel_tol=1e-4)


def test_lr_consistency_of_a_non_constant_map():
    # d_l a horizontal ramp, d_r constant: r2l = d_r everywhere, so the left term is mean |d_l - c|
    disp = torch.zeros(1, 2, 8, 40)
    ramp = torch.linspace(0.0, 0.1, 40)
    disp[:, 0] = ramp
    disp[:, 1] = 0.05
    lr = stereo_loss(
        [disp], torch.rand(1, 3, 8, 40), torch.rand(1, 3, 8, 40), padding_mode="border"
    )["lr_consistency"]
    # right term: d_l sampled at u + d_r·w = u + 2 px, i.e. ramp shifted by 2 samples (clamped at the end)
    shifted = torch.cat([ramp[2:], ramp[-1:].expand(2)])
    expected = (ramp - 0.05).abs().mean() + (shifted - 0.05).abs().mean()
    assert math.isclose(lr.item(), expected.item(), rel_tol=1e-5)


def test_smoothness_hand_computed():
    # constant images (weights 1), disparity ramps of slope a per pixel: 2 a at scale 0, 2 a / 2 at scale 1
    a = 0.001
    disp = [torch.arange(w).float().mul(a).expand(1, 2, h, w).clone() for h, w in SIZES[:2]]
    flat = torch.full((1, 3, H, W), 0.5)
    out = stereo_loss(disp, flat, flat)
    assert math.isclose(out["smoothness"].item(), 2 * a + 2 * a / 2, rel_tol=1e-4)
    # an image edge of height delta between columns k-1 and k lowers that column's weight to e^-delta
    delta, k = 0.7, 40
    edge = flat.clone()
    edge[..., k:] += delta
    out = stereo_loss(disp[:1], edge, edge)
    expected = 2 * a * ((W - 2) + math.exp(-delta)) / (W - 1)
    assert math.isclose(out["smoothness"].item(), expected, rel_tol=1e-4)


def test_terms_are_weighted_as_monodepth_defaults():
    left, right = stereo_pair()
    disp = [torch.rand(2, 2, h, w) * 0.2 for h, w in SIZES]
    out = stereo_loss(disp, left, right)
    expected = out["appearance"] + 0.1 * out["smoothness"] + 1.0 * out["lr_consistency"]
    assert torch.allclose(out["loss"], expected)
    custom = stereo_loss(
        disp, left, right, appearance_weight=2.0, smoothness_weight=0.5, lr_weight=0.0
    )
    assert torch.allclose(custom["loss"], 2 * out["appearance"] + 0.5 * out["smoothness"])
    assert all(torch.isfinite(v) for v in out.values())


def test_loss_gradient_moves_disparity_towards_the_truth():
    left, right = stereo_pair(batch=1)
    param = torch.tensor(0.7 * D / W, requires_grad=True)  # too small
    disp = [param.expand(1, 2, h, w) for h, w in SIZES]
    stereo_loss(disp, left, right, smoothness_weight=0.0)["loss"].backward()
    assert param.grad < 0  # increase it


def test_scale_pyramid_is_area_downsampling():
    image = torch.rand(2, 3, H, W)
    pyramid = scale_pyramid(image, SIZES)
    assert pyramid[0] is image
    for s in range(1, 4):
        torch.testing.assert_close(pyramid[s], F.avg_pool2d(image, 2**s))


def test_disparity_to_depth_kitti_numbers():
    # monodepth's KITTI conversion: depth = 0.54 * 721 / (1242 * d)
    disp = torch.full((1, 1, 2, 2), 0.1)
    depth = disparity_to_depth(disp, width=1242, fx=721.0, baseline=0.54)
    torch.testing.assert_close(depth, torch.full_like(disp, 0.54 * 721.0 / 124.2))
    per_image = disparity_to_depth(
        torch.full((2, 1, 1, 1), 0.05), 100, torch.tensor([100.0, 200.0]), 1.0
    )
    torch.testing.assert_close(per_image.flatten(), torch.tensor([20.0, 40.0]))
    assert torch.isfinite(disparity_to_depth(torch.zeros(1, 1, 1, 1), 10, 5.0, 1.0)).all()
    torch.testing.assert_close(
        sigmoid_to_disparity(torch.tensor([0.0, 0.5, 1.0])), torch.tensor([0.0, 0.15, 0.3])
    )


def test_bad_shapes_are_named():
    left, right = stereo_pair()
    with pytest.raises(ValueError, match=r"disparity scale 0 must be \(B, 2, h, w\)"):
        stereo_loss([torch.rand(2, 1, H, W)], left, right)
    with pytest.raises(ValueError, match="one shape"):
        stereo_loss(constant_disp(D, D), left, right[..., :-1])
    with pytest.raises(ValueError, match="at least one"):
        stereo_loss([], left, right)
