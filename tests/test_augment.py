"""Flips and colour augmentation keep every image, depth and geometric key consistent."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from depthstream.config import AugmentConfig, ConfigError
from depthstream.data import sample as S
from depthstream.data.augment import Augmenter, AugmentParams, flip_intrinsics, mirror_transform
from depthstream.geometry import (
    invert_transform,
    make_transform,
    pose_from_axis_angle,
    project,
    warp_by_disparity,
)

H, W = 32, 96
NO_COLOUR = dict(brightness=0, contrast=0, saturation=0, hue=0)


def _K() -> torch.Tensor:
    return torch.tensor([[60.0, 0.0, 40.3], [0.0, 60.0, 15.2], [0.0, 0.0, 1.0]])


def _rig(baseline=0.54) -> torch.Tensor:
    T = torch.eye(4)
    T[0, 3] = -baseline
    return T


def _sample(seed=0, stereo=False, context=0, poses=False) -> dict:
    g = torch.Generator().manual_seed(seed)
    s = {
        S.IMAGE: torch.rand(3, H, W, generator=g) * 0.8,
        S.DEPTH: torch.rand(1, H, W, generator=g) * 50 + 1,
        S.INTRINSICS: _K(),
        S.SEQUENCE: "seq",
        S.FRAME_INDEX: 3,
    }
    if stereo:
        s[S.IMAGE_RIGHT] = torch.rand(3, H, W, generator=g) * 0.8
        s[S.T_RIGHT_LEFT] = _rig()
        s[S.BASELINE] = torch.tensor(0.54)
        s["depth_right"] = torch.rand(1, H, W, generator=g) * 50 + 1
    if context:
        s[S.CONTEXT] = torch.rand(context, 3, H, W, generator=g) * 0.8
    if poses:
        aa = torch.randn(1 + context, 3, generator=g) * 0.1
        t = torch.randn(1 + context, 3, generator=g)
        P = pose_from_axis_angle(aa, t)
        s[S.POSE] = P[0]
        if context:
            s[S.CONTEXT_POSES] = P[1:]
    return s


def test_flip_flips_image_and_depth_together_and_mirrors_cx():
    s = _sample()
    out = Augmenter(flip_prob=1.0, **NO_COLOUR).apply(s, AugmentParams(flip=True))
    torch.testing.assert_close(out[S.IMAGE], s[S.IMAGE].flip(-1))
    torch.testing.assert_close(out[S.DEPTH], s[S.DEPTH].flip(-1))
    assert float(out[S.INTRINSICS][0, 2]) == pytest.approx(W - 1 - 40.3)
    assert float(out[S.INTRINSICS][1, 2]) == pytest.approx(15.2)
    assert float(out[S.INTRINSICS][0, 0]) == pytest.approx(60.0)
    # input untouched, and no flip leaves everything as is
    torch.testing.assert_close(s[S.INTRINSICS], _K())
    same = Augmenter(**NO_COLOUR).apply(s, AugmentParams(flip=False))
    torch.testing.assert_close(same[S.IMAGE], s[S.IMAGE])


def test_flipped_intrinsics_project_the_mirrored_point_onto_the_flipped_pixel():
    X = torch.tensor([[1.3], [-0.4], [6.0]])
    K = _K()
    uv, _ = project(X[None], K[None])
    uv_f, _ = project((X * torch.tensor([[-1.0], [1.0], [1.0]]))[None], flip_intrinsics(K, W)[None])
    assert float(uv_f[0, 0, 0]) == pytest.approx(W - 1 - float(uv[0, 0, 0]), abs=1e-4)
    assert float(uv_f[0, 1, 0]) == pytest.approx(float(uv[0, 1, 0]), abs=1e-4)


def test_flipped_poses_see_the_mirrored_world_at_the_flipped_pixels():
    s = _sample(context=2, poses=True)
    out = Augmenter(**NO_COLOUR).apply(s, AugmentParams(flip=True))
    Xw = torch.tensor([[0.7], [0.3], [8.0]])
    Xw_m = Xw * torch.tensor([[-1.0], [1.0], [1.0]])

    def pixel(T_world_cam, K, X):
        T_cam_world = invert_transform(T_world_cam[None])
        Xc = T_cam_world[:, :3, :3] @ X[None] + T_cam_world[:, :3, 3:]
        return project(Xc, K[None])[0][0, :, 0]

    for orig_pose, new_pose in zip([s[S.POSE], *s[S.CONTEXT_POSES]], [out[S.POSE], *out[S.CONTEXT_POSES]], strict=True):
        u, v = pixel(orig_pose, s[S.INTRINSICS], Xw)
        u2, v2 = pixel(new_pose, out[S.INTRINSICS], Xw_m)
        assert float(u2) == pytest.approx(W - 1 - float(u), abs=1e-3)
        assert float(v2) == pytest.approx(float(v), abs=1e-3)
        assert float(torch.linalg.det(new_pose[:3, :3])) == pytest.approx(1.0, abs=1e-5)
    torch.testing.assert_close(out[S.CONTEXT], s[S.CONTEXT].flip(-1))


def _stereo_pair(d: int = 4):
    """Rectified pair with a constant disparity: left(u) = right(u - d)."""
    g = torch.Generator().manual_seed(1)
    right = torch.rand(3, H, W, generator=g)
    left = torch.rand(3, H, W, generator=g)
    left[..., d:] = right[..., : W - d]
    return left, right


def test_stereo_flip_swaps_views_and_keeps_the_rig():
    d = 4
    left, right = _stereo_pair(d)
    disp = torch.full((1, 1, H, W), float(d))
    rec, _ = warp_by_disparity(right[None], disp)
    assert float((rec - left[None])[..., d:].abs().max()) < 1e-5  # the pair is what we claim
    s = _sample(stereo=True, poses=True)
    s[S.IMAGE], s[S.IMAGE_RIGHT] = left, right
    out = Augmenter(**NO_COLOUR).apply(s, AugmentParams(flip=True))
    torch.testing.assert_close(out[S.IMAGE], right.flip(-1))
    torch.testing.assert_close(out[S.IMAGE_RIGHT], left.flip(-1))
    torch.testing.assert_close(out[S.DEPTH], s["depth_right"].flip(-1))
    torch.testing.assert_close(out["depth_right"], s[S.DEPTH].flip(-1))
    # the flipped pair is again a left/right pair with the same positive disparity
    rec, _ = warp_by_disparity(out[S.IMAGE_RIGHT][None], disp)
    assert float((rec - out[S.IMAGE][None])[..., d:].abs().max()) < 1e-5
    torch.testing.assert_close(out[S.T_RIGHT_LEFT], _rig())
    # new target pose = mirrored pose of the old right camera
    T_world_right = s[S.POSE] @ invert_transform(_rig()[None])[0]
    torch.testing.assert_close(out[S.POSE], mirror_transform(T_world_right))


def test_stereo_flip_without_other_depth_invalidates_gt_and_with_context_does_not_swap():
    s = _sample(stereo=True)
    del s["depth_right"]
    out = Augmenter(**NO_COLOUR).apply(s, AugmentParams(flip=True))
    assert float(out[S.DEPTH].abs().max()) == 0.0  # no GT for the swapped-in view
    s = _sample(stereo=True, context=2)
    out = Augmenter(**NO_COLOUR).apply(s, AugmentParams(flip=True))
    torch.testing.assert_close(out[S.IMAGE], s[S.IMAGE].flip(-1))
    torch.testing.assert_close(out[S.IMAGE_RIGHT], s[S.IMAGE_RIGHT].flip(-1))
    assert float(out[S.T_RIGHT_LEFT][0, 3]) == pytest.approx(+0.54)  # other view now on the left


def test_jitter_uses_one_draw_for_target_context_and_right():
    s = _sample(stereo=True, context=2)
    s[S.CONTEXT][0] = s[S.IMAGE]
    s[S.IMAGE_RIGHT] = s[S.IMAGE].clone()
    aug = Augmenter(flip_prob=0.0, jitter_prob=1.0, seed=5)
    out = aug(s, torch.Generator().manual_seed(11))
    assert not torch.allclose(out[S.IMAGE], s[S.IMAGE])
    torch.testing.assert_close(out[S.CONTEXT][0], out[S.IMAGE])
    torch.testing.assert_close(out[S.IMAGE_RIGHT], out[S.IMAGE])
    torch.testing.assert_close(out["image_raw"], s[S.IMAGE])
    torch.testing.assert_close(out["context_raw"], s[S.CONTEXT])
    torch.testing.assert_close(out["image_right_raw"], s[S.IMAGE_RIGHT])
    again = aug(s, torch.Generator().manual_seed(11))
    torch.testing.assert_close(again[S.IMAGE], out[S.IMAGE])
    other = aug(s, torch.Generator().manual_seed(12))
    assert not torch.allclose(other[S.IMAGE], out[S.IMAGE])


def test_brightness_jitter_is_a_scale_within_range():
    s = _sample()
    aug = Augmenter(flip_prob=0.0, brightness=0.2, contrast=0, saturation=0, hue=0, jitter_prob=1.0)
    for seed in range(5):
        p = aug.sample_params(torch.Generator().manual_seed(seed))
        assert 0.8 <= p.brightness <= 1.2 and p.jitter
        out = aug.apply(s, p)
        torch.testing.assert_close(out[S.IMAGE], (s[S.IMAGE] * p.brightness).clamp(0, 1))


def test_godard_photometric_matches_its_formula():
    s = _sample(stereo=True)
    aug = Augmenter(
        flip_prob=0.0, **NO_COLOUR, gamma=(0.9, 0.9), brightness_scale=(1.5, 1.5),
        color_shift=(1.1, 1.1), stereo_photometric_prob=1.0,
    )
    out = aug(s, torch.Generator().manual_seed(0))
    for key in (S.IMAGE, S.IMAGE_RIGHT):
        expected = (s[key] ** 0.9 * 1.5 * 1.1).clamp(0, 1)
        torch.testing.assert_close(out[key], expected)
    torch.testing.assert_close(out["image_raw"], s[S.IMAGE])
    torch.testing.assert_close(out[S.DEPTH], s[S.DEPTH])  # photometric never touches depth


def test_flip_probability_and_no_raw_keys_without_photometric():
    aug = Augmenter(flip_prob=0.5, **NO_COLOUR)
    flips = [aug.sample_params(aug.generator_for(i)).flip for i in range(400)]
    assert 0.4 < np.mean(flips) < 0.6
    assert aug.generator_for(3, 1).initial_seed() != aug.generator_for(3, 2).initial_seed()
    out = aug(_sample())
    assert "image_raw" not in out and not aug.has_photometric


def test_from_config_reads_fields_and_validates():
    aug = Augmenter.from_config(AugmentConfig(flip_prob=0.3, gamma=[0.8, 1.2]), seed=1)
    assert aug.flip_prob == 0.3 and aug.gamma == (0.8, 1.2) and aug.brightness == 0.2 and aug.hue == 0.1
    assert aug.has_stereo_photometric and aug.has_jitter
    assert not Augmenter.from_config(AugmentConfig(gamma=[0.0, 0.0])).has_stereo_photometric
    with pytest.raises(ConfigError, match="data.augment.flip_prob"):
        Augmenter.from_config(AugmentConfig(flip_prob=1.5))
    with pytest.raises(ConfigError, match="data.augment.gamma"):
        Augmenter.from_config(AugmentConfig(gamma=[1.2, 0.8]))


def test_depth_full_is_never_augmented():
    s = _sample()
    s[S.DEPTH_FULL] = s[S.DEPTH].clone()
    with pytest.raises(ValueError, match="depth_full"):
        Augmenter().apply(s, AugmentParams(flip=True))


def test_mirror_transform_is_an_involution_on_rigid_motions():
    T = make_transform(torch.eye(3)[None], torch.tensor([[1.0, 2.0, 3.0]]))[0]
    assert float(mirror_transform(T)[0, 3]) == -1.0
    torch.testing.assert_close(mirror_transform(mirror_transform(T)), T)
