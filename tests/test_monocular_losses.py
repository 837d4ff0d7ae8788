"""Self-supervised monocular losses: endoscopic objective (eqs. 7-12) and monodepth2."""

from __future__ import annotations

import math

import pytest
import torch

from depthstream.geometry import (
    backproject,
    invert_transform,
    pose_from_euler,
    transform_points,
    warp_by_depth_pose,
)
from depthstream.losses.appearance import (
    ENDO_LAMBDAS,
    auxiliary_loss,
    masked_mean,
    residual_smoothness,
)
from depthstream.losses.monocular import (
    automask,
    correspondence_loss,
    endoscopic_loss,
    min_reprojection,
    monodepth2_loss,
    resize_image,
)
from depthstream.losses.photometric import photometric_error
from depthstream.losses.smoothness import edge_aware_smoothness

H, W = 32, 96
K = torch.tensor([[[40.0, 0.0, 47.5], [0.0, 40.0, 15.5], [0.0, 0.0, 1.0]]])
MIN_DEPTH, MAX_DEPTH = 0.1, 150.0
PLANE_NORMAL = torch.tensor([0.0, -0.25, 1.0]) / math.sqrt(1 + 0.25**2)
PLANE_OFFSET = 2.0  # n · X = d in the target camera


def _texture(points: torch.Tensor) -> torch.Tensor:
    x, y = points[:, 0], points[:, 1]
    channels = [
        0.4
        + 0.12 * torch.sin(9 * x + p) * torch.cos(7 * y - p)
        + 0.1 * torch.sin(6 * x - 11 * y + 2 * p)
        for p in (0.0, 1.0, 2.0)
    ]
    return torch.stack(channels, 1)  # values in [0.18, 0.62]


def _render(T_cam_target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Image and depth of a textured plane seen from a camera at ``T_cam_target``."""
    R, t = T_cam_target[:, :3, :3], T_cam_target[:, :3, 3]
    n_cam = R @ PLANE_NORMAL.view(1, 3, 1)
    d_cam = PLANE_OFFSET + (n_cam.squeeze(-1) * t).sum(-1)
    rays = backproject(torch.ones(1, 1, H, W), K)
    z = d_cam.view(1, 1, 1) / (n_cam.transpose(1, 2) @ rays)
    points_target = transform_points(invert_transform(T_cam_target), rays * z)
    return _texture(points_target).reshape(1, 3, H, W), z.reshape(1, 1, H, W)


def _sigmoid_for(depth: torch.Tensor) -> torch.Tensor:
    """Inverse of disp_to_depth: the sigmoid map whose depth is ``depth``."""
    return (1 / depth - 1 / MAX_DEPTH) / (1 / MIN_DEPTH - 1 / MAX_DEPTH)


@pytest.fixture(scope="module")
def pair():
    target, depth = _render(torch.eye(4).unsqueeze(0))
    T = pose_from_euler(torch.tensor([[0.02, -0.03, 0.01]]), torch.tensor([[0.25, -0.08, 0.1]]))
    source, _ = _render(T)
    _, valid = warp_by_depth_pose(source, depth, T, K)
    return target, source, depth, T, valid


def _endo(target, source, depth, T, valid, **kw):
    return endoscopic_loss(
        target,
        [source],
        [_sigmoid_for(depth)],
        [T],
        K,
        masks=[valid],
        min_depth=MIN_DEPTH,
        max_depth=MAX_DEPTH,
        **kw,
    )


# --------------------------------------------------------------------------- photometric with true geometry


def test_photometric_loss_near_zero_for_true_depth_and_pose(pair):
    target, source, depth, T, valid = pair
    assert valid.mean() > 0.9
    true = float(_endo(target, source, depth, T, valid)["photometric"])
    assert true < 5e-3
    for wrong in (0.75, 1.3):
        assert float(_endo(target, source, depth * wrong, T, valid)["photometric"]) > 10 * true
    wrong_pose = pose_from_euler(
        torch.tensor([[0.02, -0.03, 0.01]]), torch.tensor([[0.15, -0.08, 0.1]])
    )
    assert float(_endo(target, source, depth, wrong_pose, valid)["photometric"]) > 10 * true


def test_photometric_loss_gradient_leads_to_true_depth_scale(pair):
    target, source, depth, T, valid = pair
    log_scale = torch.tensor(math.log(1.2), requires_grad=True)
    opt = torch.optim.Adam([log_scale], lr=0.03)
    for _ in range(30):
        opt.zero_grad()
        loss = _endo(target, source, depth * log_scale.exp(), T, valid, lambdas=(0.0, 0.0, 0.0))[
            "loss"
        ]
        loss.backward()
        opt.step()
    assert abs(float(log_scale.detach().exp()) - 1.0) < 0.03


# --------------------------------------------------------------------------- brightness calibration


def test_calibration_with_true_correction_absorbs_a_gain(pair):
    target, source, depth, T, valid = pair
    bright_source = source * 1.3 + 0.05  # the source is seen brighter: I_s' = 1.3 I + 0.05
    correction = target * 0.3 + 0.05  # so that I_t + A = 1.3 I_t + 0.05 matches it
    # static camera: the identity warp is exact, so the calibrated loss vanishes
    identity = torch.eye(4).unsqueeze(0)
    static = dict(disps=[torch.full((1, 1, H, W), 0.5)], poses=[identity])
    plain = endoscopic_loss(target, [target * 1.3 + 0.05], K=K, **static)
    calibrated = endoscopic_loss(
        target,
        [target * 1.3 + 0.05],
        K=K,
        appearance=[[correction]],
        registered=[target * 1.3 + 0.05],
        **static,
    )
    assert float(plain["photometric"]) > 0.05
    assert float(calibrated["photometric"]) < 1e-4
    assert float(calibrated["auxiliary"]) < 1e-6  # I_t + A equals the registered source
    # moving camera, true depth and pose: the calibration removes most of the gain error
    # (what remains are SSIM windows that straddle the edge of the visibility mask)
    plain = float(_endo(target, bright_source, depth, T, valid)["photometric"])
    moving = float(
        _endo(
            target,
            bright_source,
            depth,
            T,
            valid,
            appearance=[[correction]],
            registered=[bright_source],
        )["photometric"]
    )
    assert plain > 0.05
    assert moving < plain / 5


def test_optimising_a_free_correction_recovers_it():
    # a free per-pixel appearance flow, trained by the photometric and auxiliary terms
    # (eq. 9's smoothness is off: it deliberately biases A towards smooth fields)
    h, w = 16, 48
    g = torch.Generator().manual_seed(0)
    target = 0.1 + 0.6 * torch.rand(1, 3, h, w, generator=g)
    source = target * 1.3 + 0.05  # static camera: the identity pose warps the source onto itself
    identity = torch.eye(4).unsqueeze(0)
    disp = torch.full((1, 1, h, w), 0.5)
    correction = torch.zeros(1, 3, h, w, requires_grad=True)
    opt = torch.optim.Adam([correction], lr=0.02)
    for _ in range(80):
        opt.zero_grad()
        loss = endoscopic_loss(
            target,
            [source],
            [disp],
            [identity],
            K,
            appearance=[[correction]],
            registered=[source],
            lambdas=(0.0, 0.01, 0.0),
        )["loss"]
        loss.backward()
        opt.step()
    truth = target * 0.3 + 0.05
    error = float((correction.detach() - truth).abs().mean())
    assert error < 0.05 * float(truth.mean())  # within 5 % of the correction (about 0.008)


# --------------------------------------------------------------------------- eqs. 9-10 by hand


def test_residual_smoothness_matches_hand_computation():
    # A = [0, 1, 3], residual R = I_t - I_reg = [0, 0, 2] on two identical rows, 3 channels:
    # x: |∂A| = (1, 2), |∂R| = (0, 2) -> mean(1·e^0, 2·e^-2); y: all zero.
    a = torch.tensor([0.0, 1.0, 3.0]).expand(1, 3, 2, 3)
    target = torch.tensor([0.0, 0.0, 2.0]).expand(1, 3, 2, 3)
    registered = torch.zeros(1, 3, 2, 3)
    expected = (1.0 + 2.0 * math.exp(-2.0)) / 2
    assert math.isclose(float(residual_smoothness(a, target, registered)), expected, rel_tol=1e-5)
    # a flow that follows the residual exactly where it changes costs less than one that does not
    assert float(residual_smoothness(torch.zeros(1, 3, 2, 3), target, registered)) == 0.0
    mask = torch.ones(1, 1, 2, 3)
    mask[..., 1:] = 0  # only the first x-gradient (|∂A| = 1, weight 1) remains
    assert math.isclose(float(residual_smoothness(a, target, registered, mask)), 1.0, rel_tol=1e-5)


def test_auxiliary_loss_is_masked_l1():
    calibrated = torch.tensor([0.5, 0.5, 0.5, 0.5]).view(1, 1, 1, 4).expand(1, 3, 1, 4)
    registered = torch.tensor([0.1, 0.3, 0.5, 0.9]).view(1, 1, 1, 4).expand(1, 3, 1, 4)
    mask = torch.tensor([1.0, 1.0, 0.0, 1.0]).view(1, 1, 1, 4)
    assert math.isclose(
        float(auxiliary_loss(calibrated, registered, mask)), (0.4 + 0.2 + 0.4) / 3, rel_tol=1e-5
    )
    assert math.isclose(float(masked_mean(torch.tensor([1.0, 3.0]).view(1, 1, 1, 2))), 2.0)


# --------------------------------------------------------------------------- inter-layer loss (eq. 12)


def test_inter_layer_loss_weights_match_eq_12(pair):
    target, source, depth, T, valid = pair
    assert ENDO_LAMBDAS == (0.1, 0.01, 0.001)
    g = torch.Generator().manual_seed(1)
    disps = [torch.rand(1, 1, H // 2**s, W // 2**s, generator=g) * 0.05 + 0.01 for s in range(5)]
    appearance = [
        [torch.rand(1, 3, H // 2**s, W // 2**s, generator=g) * 0.1 - 0.05 for s in range(5)]
    ]
    out = endoscopic_loss(
        target,
        [source],
        disps,
        [T],
        K,
        appearance=appearance,
        registered=[source],
        masks=[valid],
        min_depth=MIN_DEPTH,
        max_depth=MAX_DEPTH,
    )
    levels = []
    for i in range(5):
        level = (
            out[f"photometric/{i}"]
            + 0.1 * out[f"residual_smoothness/{i}"]
            + 0.01 * out[f"auxiliary/{i}"]
            + 0.001 * out[f"depth_smoothness/{i}"]
        )
        assert torch.allclose(out[f"level/{i}"], level)
        assert float(out[f"residual_smoothness/{i}"]) > 0 and float(out[f"auxiliary/{i}"]) > 0
        levels.append(level)
    assert torch.allclose(out["loss"], sum(0.2 * lv for lv in levels))
    # l_es of level i is the shared smoothness of that level's disparity against the resized target
    expected_es = edge_aware_smoothness(disps[3], resize_image(target, (H // 8, W // 8)))
    assert torch.allclose(out["depth_smoothness/3"], expected_es)
    # only the last layer (the paper's ablation ID1) = weights (1, 0, 0, 0, 0)
    last = endoscopic_loss(
        target,
        [source],
        disps,
        [T],
        K,
        appearance=appearance,
        registered=[source],
        masks=[valid],
        min_depth=MIN_DEPTH,
        max_depth=MAX_DEPTH,
        level_weights=[1, 0, 0, 0, 0],
    )
    assert torch.allclose(last["loss"], out["level/0"])
    with pytest.raises(ValueError, match="level_weights"):
        endoscopic_loss(target, [source], disps, [T], K, level_weights=[0.5, 0.5])


# --------------------------------------------------------------------------- monodepth2
# Reference: nianticlabs/monodepth2 (https://github.com/nianticlabs/monodepth2), trainer.py:
# compute_reprojection_loss (0.85 SSIM + 0.15 L1, channel means) and compute_losses (per-pixel
# minimum over the sources, automasking, smoothness weight and the mean over scales).


def test_min_reprojection_picks_smaller_error_per_pixel():
    g = torch.Generator().manual_seed(0)
    target = torch.rand(1, 3, H, W, generator=g)
    left_good = target.clone()
    left_good[..., W // 2 :] = torch.rand(1, 3, H, W // 2, generator=g)
    right_good = target.clone()
    right_good[..., : W // 2] = torch.rand(1, 3, H, W // 2, generator=g)
    errors = torch.cat(
        [photometric_error(left_good, target), photometric_error(right_good, target)], 1
    )
    # trainer.py: compute_losses — to_optimise, idxs = torch.min(combined, dim=1)
    assert torch.equal(min_reprojection(errors), torch.minimum(errors[:, :1], errors[:, 1:]))
    identity = torch.eye(4).unsqueeze(0)
    disp = [torch.full((1, 1, H, W), 0.3)]
    out = monodepth2_loss(
        target, [left_good, right_good], disp, [identity, identity], K, automasking=False
    )
    expected = torch.minimum(errors[:, :1], errors[:, 1:]).mean()
    assert torch.allclose(out["reprojection"], expected, atol=1e-5)
    assert float(out["reprojection"]) < 0.5 * float(errors.mean())  # far below the average


def test_automask_masks_pixels_whose_identity_error_is_lower():
    # trainer.py: compute_losses — identity_reprojection_loss += torch.randn(...) * 0.00001;
    # combined = cat(identity, reprojection); a pixel is kept (identity_selection) where
    # the minimum is a reprojection error
    reprojection = torch.tensor([[0.5, 0.1], [0.4, 0.2]]).view(1, 2, 1, 2)  # (B, S=2, 1, 2)
    identity = torch.tensor([[0.2, 0.3], [0.3, 0.3]]).view(1, 2, 1, 2)
    per_pixel, mask = automask(reprojection, identity, generator=torch.Generator().manual_seed(0))
    # pixel 0: min identity 0.2 < min reprojection 0.4 -> masked; pixel 1: 0.1 < 0.3 -> kept
    assert torch.equal(mask.view(-1), torch.tensor([0.0, 1.0]))
    assert torch.allclose(per_pixel.view(-1), torch.tensor([0.2, 0.1]), atol=1e-4)
    # exact ties are broken by the 1e-5 noise: about half the pixels each way
    err = torch.rand(1, 2, 32, 32, generator=torch.Generator().manual_seed(1))
    _, tie_mask = automask(err, err.clone(), generator=torch.Generator().manual_seed(2))
    assert 0.35 < float(tie_mask.mean()) < 0.65


def test_automask_removes_static_frames_from_the_loss(pair):
    target, _, depth, T, _ = pair
    # the camera did not move (sources equal the target) but the pose says it did:
    # every pixel's identity error (0) beats its reprojection error -> all masked.
    out = monodepth2_loss(
        target, [target, target], [_sigmoid_for(depth)], [T, T], K, MIN_DEPTH, MAX_DEPTH
    )
    assert float(out["automask"]) < 0.01
    assert float(out["reprojection"]) < 1e-4
    unmasked = monodepth2_loss(
        target,
        [target, target],
        [_sigmoid_for(depth)],
        [T, T],
        K,
        MIN_DEPTH,
        MAX_DEPTH,
        automasking=False,
    )
    assert float(unmasked["reprojection"]) > 0.02


def test_monodepth2_true_geometry_and_scale_weights(pair):
    target, source, depth, T, _ = pair
    sig = _sigmoid_for(depth)
    disps = [resize_image(sig, (H // 2**s, W // 2**s)) for s in range(4)]
    out = monodepth2_loss(target, [source], disps, [T], K, MIN_DEPTH, MAX_DEPTH)
    wrong = monodepth2_loss(
        target, [source], [_sigmoid_for(depth * 1.3)], [T], K, MIN_DEPTH, MAX_DEPTH
    )
    assert float(wrong["reprojection"]) > 3 * float(out["reprojection"])
    # trainer.py: compute_losses — loss += disparity_smoothness (options.py: 1e-3) *
    # get_smooth_loss(disp / mean(disp), color) / 2 ** scale; total_loss /= num_scales
    identity = torch.eye(4).unsqueeze(0)
    static = monodepth2_loss(
        target, [target], disps, [identity], K, MIN_DEPTH, MAX_DEPTH, automasking=False
    )
    for s in range(4):
        smooth = edge_aware_smoothness(disps[s], resize_image(target, (H // 2**s, W // 2**s)))
        assert torch.allclose(static[f"loss/{s}"], 1e-3 * smooth / 2**s, atol=2e-5)
    assert torch.allclose(static["loss"], sum(static[f"loss/{s}"] for s in range(4)) / 4)


# --------------------------------------------------------------------------- correspondence stage


def test_correspondence_loss_prefers_the_true_flow():
    u = torch.arange(W, dtype=torch.float32).view(1, 1, 1, W).expand(1, 3, H, W)
    v = torch.arange(H, dtype=torch.float32).view(1, 1, H, 1).expand(1, 3, H, W)
    phase = torch.tensor([0.0, 1.0, 2.0]).view(1, 3, 1, 1)
    image = lambda uu: 0.5 + 0.2 * torch.sin(0.7 * uu + phase) * torch.cos(0.5 * v)  # noqa: E731
    # the scene moved 2 px right: I_t(p) = I_s(p + (2, 0))
    target, source = image(u), image(u - 2.0)
    mask = torch.ones(1, 1, H, W)
    mask[..., -3:] = 0  # target pixels whose source position is outside the image
    true_flow = torch.zeros(1, 2, H, W)
    true_flow[:, 0] = 2.0
    good = correspondence_loss(target, [source], [[true_flow]], [target], [mask])
    bad = correspondence_loss(target, [source], [[torch.zeros(1, 2, H, W)]], [target], [mask])
    assert float(good["registration"]) < 1e-4
    assert float(good["flow_smoothness"]) == 0.0
    assert float(bad["registration"]) > 0.05
