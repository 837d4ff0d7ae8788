"""The synthetic scene renderer: determinism, geometry of the depth, stereo and temporal
consistency (warps with ground truth reproduce the target; a 20 % wrong depth does not),
agreement of ``intersect`` with the rendered depth, and the camera motion."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from depthstream.data.synth.renderer import (
    RenderedSequence,
    colorize_inverse_depth,
    render_sequence,
    save_preview,
)
from depthstream.data.synth.textures import TextureAtlas, filtered_box, filtered_pulse_train
from depthstream.geometry import (
    relative_pose,
    reproject_pixels,
    sample_at_pixels,
    warp_by_depth_pose,
    warp_by_disparity,
)

H, W = 64, 192
EH, EW = 64, 80


@pytest.fixture(scope="module")
def driving() -> RenderedSequence:
    return render_sequence("driving", 3, H, W, seed=0)


@pytest.fixture(scope="module")
def endoscopy_albedo() -> RenderedSequence:
    return render_sequence("endoscopy", 3, EH, EW, seed=0, lighting=False)


def _img(a: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(a).permute(2, 0, 1).float().div(255.0).unsqueeze(0)


def _dep(a: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(a).float()[None, None]


def _pixel_rays(
    K: np.ndarray, T: np.ndarray, h: int, w: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """World origins, unit directions and cos(angle to the optical axis) of every pixel."""
    v, u = np.mgrid[0:h, 0:w]
    rays = np.stack([u.ravel(), v.ravel(), np.ones(h * w)], 0)
    cam = np.linalg.inv(K) @ rays
    norm = np.linalg.norm(cam, axis=0)
    dirs = (T[:3, :3] @ (cam / norm)).T
    origins = np.repeat(T[None, :3, 3], h * w, axis=0)
    return (
        torch.from_numpy(origins).float(),
        torch.from_numpy(dirs).float(),
        torch.from_numpy(1.0 / norm).float(),
    )


# ---------------------------------------------------------------- determinism


@pytest.mark.parametrize("scene", ["driving", "endoscopy"])
def test_same_seed_same_arrays_other_seed_differs(scene):
    a = render_sequence(scene, 2, 24, 40, seed=5)
    b = render_sequence(scene, 2, 24, 40, seed=5)
    c = render_sequence(scene, 2, 24, 40, seed=6)
    np.testing.assert_array_equal(a.rgb, b.rgb)
    np.testing.assert_array_equal(a.depth, b.depth)
    np.testing.assert_array_equal(a.poses, b.poses)
    assert np.abs(a.rgb.astype(int) - c.rgb.astype(int)).mean() > 5
    assert np.abs(a.depth - c.depth).mean() > 0.01 * a.depth[a.depth > 0].mean()


def test_shorter_sequence_is_prefix_of_longer():
    short = render_sequence("driving", 2, 24, 40, seed=2)
    long = render_sequence("driving", 3, 24, 40, seed=2)
    np.testing.assert_array_equal(short.rgb, long.rgb[:2])
    np.testing.assert_array_equal(short.depth_right, long.depth_right[:2])
    np.testing.assert_array_equal(short.poses, long.poses[:2])


# ---------------------------------------------------------------- driving geometry


def test_driving_metadata_and_camera_motion(driving):
    seq = driving
    assert seq.rgb.shape == (3, H, W, 3) and seq.rgb.dtype == np.uint8
    assert seq.depth.shape == (3, H, W) and seq.depth.dtype == np.float32
    assert seq.rgb_right.shape == seq.rgb.shape and seq.depth_right.shape == seq.depth.shape
    assert seq.unit == "m" and seq.baseline == pytest.approx(0.54)
    # KITTI P_rect_02 scaled to (64, 192)
    sx, sy = W / 1242, H / 375
    assert seq.K[0, 0] == pytest.approx(721.5377 * sx) and seq.K[1, 1] == pytest.approx(
        721.5377 * sy
    )
    assert seq.K[0, 2] == pytest.approx((609.5593 + 0.5) * sx - 0.5)
    assert seq.K[1, 2] == pytest.approx((172.854 + 0.5) * sy - 0.5)
    poses = render_sequence("driving", 40, 8, 8, seed=1).poses
    np.testing.assert_allclose(poses[:, 1, 3], -1.65)  # 1.65 m above the road plane y = 0
    np.testing.assert_allclose(
        poses[:, 1, :3], np.tile([0.0, 1.0, 0.0], (40, 1)), atol=1e-12
    )  # level
    steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    assert steps.min() >= 0.5 and steps.max() <= 1.5
    yaw = np.arctan2(poses[:, 0, 2], poses[:, 2, 2])
    assert np.abs(yaw).max() < 0.25 and np.abs(np.diff(yaw)).max() < 0.035  # gentle, smooth
    assert np.abs(np.diff(yaw, 2)).max() < np.abs(np.diff(yaw)).max()


def test_road_depth_matches_plane_and_sky_is_zero(driving):
    K = driving.K
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    v, u = np.mgrid[0:H, 0:W]
    yn = (v - cy) / fy
    plane = np.where(yn > 0, 1.65 / np.maximum(yn, 1e-9), np.inf)  # depth of the plane 1.65 m below
    # straight ahead within 10 m the ego lane is clear road
    road = (plane < 10.0) & (np.abs((u - cx) / fx) < 0.12)
    for f in range(3):
        d = driving.depth[f]
        np.testing.assert_allclose(d[road], plane[road], rtol=1e-4)
        # nothing lies below the road: every hit point has world height >= 0 (y <= 0)
        assert np.all((d * yn)[d > 0] <= 1.65 + 1e-3)
        # sky (depth 0) only where the ground plane is beyond the world's end (~100 m)
        assert np.all(plane[d == 0] > 90.0)
        sky = driving.rgb[f][d == 0].astype(int)
        assert len(sky) > 0 and np.all(sky[:, 2] > sky[:, 0])  # blue sky
    # a wrong camera height would not match
    assert np.abs(driving.depth[0][road] - 1.55 * plane[road] / 1.65).min() > 0.01


def test_intersect_agrees_with_rendered_depth(driving):
    model = driving.scene_model
    for f in (0, 2):
        origins, dirs, cos = _pixel_rays(driving.K, driving.poses[f], H, W)
        t = model.intersect(origins, dirs, f)
        depth = torch.from_numpy(driving.depth[f]).reshape(-1)
        assert torch.equal(torch.isinf(t), depth == 0)
        hit = depth > 0
        torch.testing.assert_close(t[hit] * cos[hit], depth[hit], rtol=2e-4, atol=1e-4)
    # the right camera too
    origins, dirs, cos = _pixel_rays(driving.K, model.right_pose(1), H, W)
    t = model.intersect(origins, dirs, 1)
    depth = torch.from_numpy(driving.depth_right[1]).reshape(-1)
    hit = depth > 0
    torch.testing.assert_close(t[hit] * cos[hit], depth[hit], rtol=2e-4, atol=1e-4)


def test_stereo_warp_reproduces_left_view(driving):
    fx = driving.K[0, 0]
    for f in range(3):
        left, right = _img(driving.rgb[f]), _img(driving.rgb_right[f])
        dl, dr = _dep(driving.depth[f]), _dep(driving.depth_right[f])
        disp = torch.where(dl > 0, fx * 0.54 / dl.clamp(min=1e-3), torch.zeros_like(dl))
        warped, inside = warp_by_disparity(right, disp)
        dr_at, _ = warp_by_disparity(dr, disp)
        # left-right consistency: the right camera sees the same point (same z) there
        visible = (dl > 0) & (inside > 0) & ((dr_at - dl).abs() < 0.01 * dl) & (dl < 80)
        assert visible.float().mean() > 0.5
        err = (warped - left).abs().mean(1, keepdim=True)[visible].mean()
        wrong, _ = warp_by_disparity(right, disp / 1.2)
        err_wrong = (wrong - left).abs().mean(1, keepdim=True)[visible].mean()
        assert err < 0.03
        assert err_wrong > 2.0 * err


def _temporal_errors(seq: RenderedSequence, f: int, static: torch.Tensor, rel: float = 0.01):
    """Mean colour error of frame ``f+1`` warped into frame ``f`` with the true depth and with
    a 20 % larger one, on static pixels visible in both frames (the depth of ``f+1`` where a
    pixel lands equals its reprojected z) whose sample a 20 % depth error moves by at least
    half a pixel (elsewhere the test cannot tell the two apart)."""
    K = torch.from_numpy(seq.K).float()[None]
    T_src_tgt = relative_pose(
        torch.from_numpy(seq.poses[f])[None], torch.from_numpy(seq.poses[f + 1])[None]
    ).float()
    target, source = _img(seq.rgb[f]), _img(seq.rgb[f + 1])
    d_t, d_s = _dep(seq.depth[f]), _dep(seq.depth[f + 1])
    pix, z = reproject_pixels(d_t, T_src_tgt, K)
    pix_wrong, _ = reproject_pixels(d_t * 1.2, T_src_tgt, K)
    d_s_at, _ = sample_at_pixels(d_s, pix, mode="nearest")
    warped, valid = warp_by_depth_pose(source, d_t, T_src_tgt, K)
    sensitive = (pix - pix_wrong).norm(dim=1, keepdim=True) > 0.5
    mask = (d_t > 0) & (valid > 0) & ((d_s_at - z).abs() < rel * z) & static & sensitive
    err = (warped - target).abs().mean(1, keepdim=True)[mask].mean()
    wrong, _ = warp_by_depth_pose(source, d_t * 1.2, T_src_tgt, K)
    err_wrong = (wrong - target).abs().mean(1, keepdim=True)[mask].mean()
    return err, err_wrong, mask.float().mean()


def test_temporal_warp_reproduces_previous_frame_driving(driving):
    model = driving.scene_model
    for f in range(2):
        moving_t = model.render(f, "left", H, W)["moving"]
        moving_s = model.render(f + 1, "left", H, W)["moving"]
        static = ~(moving_t | moving_s)[None, None]  # moving cars are excluded
        err, err_wrong, coverage = _temporal_errors(driving, f, static)
        assert coverage > 0.2
        assert err < 0.03
        assert err_wrong > 2.0 * err


def test_moving_cars_move_and_static_world_does_not():
    seq = render_sequence("driving", 3, 8, 8, seed=0)
    model = seq.scene_model
    w0, w2 = model.world(0), model.world(2)
    n_box = len(w0.boxes)
    dyn0 = w0.attr[:n_box, 10] > 0
    inside = (w0.boxes[:, 4] > w2.z_lo + 10) & (w0.boxes[:, 5] < w0.z_hi - 10)
    # static boxes fully inside both windows are identical at both times
    static = w0.boxes[~dyn0 & inside]
    for box in static:
        assert (w2.boxes == box).all(dim=1).any()
    # every moving box fully inside has, two frames later, a copy shifted along z only
    moving = w0.boxes[dyn0 & inside]
    assert len(moving) > 0
    dyn2 = w2.boxes[w2.attr[: len(w2.boxes), 10] > 0]
    for box in moving:
        same = (dyn2[:, :4] == box[:4]).all(dim=1) & (
            (dyn2[:, 5] - dyn2[:, 4]) - (box[5] - box[4])
        ).abs().lt(1e-4)
        shift = (dyn2[same, 4] - box[4]).abs()
        assert len(shift) and ((shift > 1.55) & (shift < 3.25)).any()  # 2 frames at 0.8-1.6 m/frame
    rendered = model.render(1, "left", 64, 192)["moving"]
    assert rendered.any() and not rendered.all()


# ---------------------------------------------------------------- endoscopy


def test_endoscopy_metadata_and_motion(endoscopy_albedo):
    seq = endoscopy_albedo
    assert (
        seq.unit == "mm"
        and seq.baseline is None
        and seq.rgb_right is None
        and seq.depth_right is None
    )
    np.testing.assert_allclose(seq.K[0, 0], 1035.0 * EW / 1280)
    poses = render_sequence("endoscopy", 30, 8, 8, seed=3).poses
    steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    assert steps.min() >= 1.0 and steps.max() <= 3.0
    d = seq.depth
    assert (d > 0).mean() > 0.99 and d[d > 0].min() > 1.0  # a closed cavity, camera away from walls


def test_endoscopy_intersect_finds_the_first_surface_point(endoscopy_albedo):
    seq = endoscopy_albedo
    model = seq.scene_model
    origins, dirs, cos = _pixel_rays(seq.K, seq.poses[1], EH, EW)
    t = model.intersect(origins, dirs, 1)
    depth = torch.from_numpy(seq.depth[1]).reshape(-1)
    torch.testing.assert_close(t * cos, depth, rtol=1e-4, atol=1e-4)
    hit_points = origins + t[:, None] * dirs
    assert model.sdf(hit_points).abs().max() < 5e-3  # on the wall
    # brute force: dense samples (0.05 mm) before the hit are all inside the cavity
    sel = torch.arange(0, len(t), 37)
    steps = torch.linspace(0.0, 1.0, 2001)[:-20]
    samples = origins[sel, None] + (t[sel, None, None] * steps[None, :, None]) * dirs[sel, None]
    assert model.sdf(samples.reshape(-1, 3)).max() < 0
    # tube radius ~10-25 mm (folds reach in to ~8 mm)
    tube_radius = (hit_points[:, :2] - model.centreline(hit_points[:, 2])).norm(dim=1)
    assert tube_radius.min() > 8.0 and tube_radius.max() < 25.0


def test_endoscopy_step_bound_holds_near_the_wall(endoscopy_albedo):
    """Sphere tracing is safe only if |grad f| <= L where the surface can be."""
    model = endoscopy_albedo.scene_model
    g = torch.Generator().manual_seed(0)
    z = model.z_begin + 30 + torch.rand(4000, generator=g) * 100
    theta = torch.rand(4000, generator=g) * 2 * math.pi
    rho = 0.75 * 8.0 + torch.rand(4000, generator=g) * 20.0
    c = model.centreline(z)
    p = torch.stack([c[:, 0] + rho * theta.cos(), c[:, 1] + rho * theta.sin(), z], 1).double()
    p.requires_grad_(True)
    model.sdf(p).sum().backward()
    assert p.grad.norm(dim=1).max() <= model.lipschitz


def test_endoscopy_temporal_warp_on_albedo(endoscopy_albedo):
    seq = endoscopy_albedo
    for f in range(2):
        err, err_wrong, coverage = _temporal_errors(
            seq, f, torch.ones(1, 1, EH, EW, dtype=torch.bool), rel=0.02
        )
        assert coverage > 0.05
        assert err < 0.03
        assert err_wrong > 2.0 * err


def test_endoscopy_light_moves_with_camera(endoscopy_albedo):
    lit = render_sequence("endoscopy", 3, EH, EW, seed=0, lighting=True)
    np.testing.assert_array_equal(lit.depth, endoscopy_albedo.depth)
    # inverse-square falloff: near walls are brighter than far ones relative to their albedo
    ratio = lit.rgb[0].astype(float).mean(2) / np.maximum(
        endoscopy_albedo.rgb[0].astype(float).mean(2), 1.0
    )
    d = lit.depth[0]
    near, far = d < np.percentile(d, 20), d > np.percentile(d, 80)
    assert ratio[near].mean() > 2.0 * ratio[far].mean()
    # so the warp with the true geometry no longer matches as well as on albedo
    ones = torch.ones(1, 1, EH, EW, dtype=torch.bool)
    err_lit, _, _ = _temporal_errors(lit, 0, ones, rel=0.02)
    err_albedo, _, _ = _temporal_errors(endoscopy_albedo, 0, ones, rel=0.02)
    assert err_lit > err_albedo


# ---------------------------------------------------------------- helpers


def test_preview_is_frame_beside_colour_mapped_inverse_depth(driving, tmp_path):
    from PIL import Image

    path = save_preview(driving, str(tmp_path / "sub" / "preview.png"), frame=1)
    img = np.asarray(Image.open(path))
    assert img.shape == (H, 2 * W, 3)
    np.testing.assert_array_equal(img[:, :W], driving.rgb[1])
    depth = driving.depth[1]
    np.testing.assert_array_equal(img[:, W:][depth == 0], 0)
    np.testing.assert_array_equal(img[:, W:], colorize_inverse_depth(depth))
    # magma is monotonic in lightness: nearer (larger inverse depth) is brighter
    lum = img[:, W:].astype(float).sum(2)
    near, far = depth == depth[depth > 0].min(), depth == depth.max()
    assert lum[near].mean() > lum[far].mean()


def test_bad_input_is_a_clear_error():
    with pytest.raises(ValueError, match="city"):
        render_sequence("city", 2, 32, 32, seed=0)
    with pytest.raises(ValueError, match="height"):
        render_sequence("driving", 2, 0, 32, seed=0)
    with pytest.raises(ValueError, match="num_frames"):
        render_sequence("driving", 0, 32, 32, seed=0)


def test_texture_atlas_texels_wrap_and_mip_mean():
    rng = np.random.default_rng(0)
    tex = [rng.random((8, 8, 3)).astype(np.float32) for _ in range(2)]
    atlas = TextureAtlas(tex)
    # texel centres return the texel; coordinates wrap with the texture's period
    out = atlas.sample(
        torch.tensor([0, 1, 1]),
        torch.tensor([0.5, 3.5, 3.5 + 8]),
        torch.tensor([0.5, 2.5, 2.5 - 16]),
        torch.zeros(3),
    )
    np.testing.assert_allclose(out.numpy(), [tex[0][0, 0], tex[1][2, 3], tex[1][2, 3]], atol=1e-4)
    # halfway across the wrap: the average of the last and the first texel of the row
    out = atlas.sample(torch.tensor([0]), torch.tensor([0.0]), torch.tensor([0.5]), torch.zeros(1))
    np.testing.assert_allclose(out[0].numpy(), (tex[0][0, 7] + tex[0][0, 0]) / 2, atol=1e-4)
    # the coarsest level is the texture mean; halfway between levels blends linearly
    out = atlas.sample(
        torch.tensor([1]), torch.tensor([2.7]), torch.tensor([5.1]), torch.tensor([3.0])
    )
    np.testing.assert_allclose(out[0].numpy(), tex[1].mean((0, 1)), atol=1e-4)
    l2 = tex[1].reshape(2, 4, 2, 4, 3).mean((1, 3))  # level 2 (2x2); level 3 is the mean
    out = atlas.sample(
        torch.tensor([1]), torch.tensor([2.0]), torch.tensor([6.0]), torch.tensor([2.5])
    )
    expected = 0.5 * l2[1, 0] + 0.5 * tex[1].mean((0, 1))
    np.testing.assert_allclose(out[0].numpy(), expected, atol=1e-4)


def test_filtered_patterns_integrate_the_indicator():
    x = torch.tensor([0.5, 0.0, 2.25, 0.3])
    w = torch.tensor([1e-3, 1.0, 40.0, 0.2])
    cov = filtered_pulse_train(x, 0.25, 0.75, w)
    # inside a pulse; a one-period box; many periods; a box over a pulse edge
    np.testing.assert_allclose(cov.numpy(), [1.0, 0.5, 0.5, 0.75], atol=1e-4)
    box = filtered_box(torch.tensor([0.0, 1.0, 0.1]), -0.1, 0.1, torch.tensor([0.1, 0.1, 0.4]))
    np.testing.assert_allclose(box.numpy(), [1.0, 0.0, 0.5], atol=1e-6)
    assert math.isclose(
        float(filtered_pulse_train(torch.tensor([0.1]), 0.0, 0.5, torch.tensor([0.2]))),
        1.0,
        abs_tol=1e-6,
    )


def test_argmin_slot_returns_the_minimum_and_its_index():
    from depthstream.data.synth.driving import DrivingScene

    gen = torch.Generator().manual_seed(0)
    values = torch.rand(5, 7, 9, generator=gen) * 50.0 + 0.1
    best, slot = DrivingScene._argmin_slot(values)
    assert torch.equal(slot, values.argmin(dim=0))  # distinct values: the true argmin
    assert torch.equal(best, values.amin(dim=0))
    # values equal up to the slot bits (3 bits for K = 5): the lower index wins, and the
    # value returned is that entry's, so depth and surface id agree
    near = values.clone()
    near[3] = (near[1].view(torch.int32) | 7).view(torch.float32)  # slot 1's value, low bits set
    near[1] = (near[1].view(torch.int32) & ~7).view(torch.float32)
    near[0] = near[1] + 1.0
    best, slot = DrivingScene._argmin_slot(near[[0, 1, 3]])
    assert torch.equal(slot, torch.ones_like(slot))
    assert torch.equal(best, near[1])


def test_windows_below_the_horizon_of_a_high_camera(driving):
    """Windows start 2.6 m above the road, so the shader evaluates them only above the
    horizon of a camera lower than that; a camera at 8 m must still see them below it."""
    from depthstream.data.synth.driving import _GLASS

    scene = driving.scene_model
    T_high = driving.poses[0].copy()
    T_high[1, 3] = -8.0  # y points down: 8 m above the road
    albedo = scene.render_view(0, T_high, driving.K, H, W, lighting=False)["rgb"]
    horizon = int(math.floor(driving.K[1, 2])) + 1
    is_glass = (albedo - _GLASS).abs().amax(dim=-1) < 1e-4  # fully covered window pixels
    assert int(is_glass[horizon:].sum()) > 20
    low = scene.render_view(0, driving.poses[0], driving.K, H, W, lighting=False)["rgb"]
    assert not bool(((low - _GLASS).abs().amax(dim=-1) < 1e-4)[horizon:].any())
