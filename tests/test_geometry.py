import math

import pytest
import torch

from depthstream.geometry import (
    backproject,
    euler_to_matrix,
    invert_transform,
    make_transform,
    matrix_to_euler,
    pose_from_axis_angle,
    pose_from_euler,
    project,
    relative_pose,
    reproject_pixels,
    scale_intrinsics,
    warp_by_depth_pose,
    warp_by_disparity,
    warp_by_flow,
)


def _K(h=32, w=96):
    return torch.tensor([[[50.0, 0, w / 2 - 0.5], [0, 50.0, h / 2 - 0.5], [0, 0, 1]]])


def _textured_plane_views(depth_value=4.0, h=32, w=96, shift=0.2):
    """A fronto-parallel plane with a smooth texture seen by two cameras shifted along x."""
    K = _K(h, w)
    u = torch.arange(w).float()
    v = torch.arange(h).float()
    vv, uu = torch.meshgrid(v, u, indexing="ij")

    def texture(x, y):  # texture on the plane in world coordinates (metres)
        return (torch.sin(2 * x) * torch.cos(1.5 * y) + 0.5 * torch.sin(3 * x + y)).unsqueeze(0)

    # target camera at the origin; source camera translated by +shift along x
    x_t = (uu - K[0, 0, 2]) / K[0, 0, 0] * depth_value
    y_t = (vv - K[0, 1, 2]) / K[0, 1, 1] * depth_value
    target = texture(x_t, y_t).unsqueeze(0)
    source = texture(x_t + shift, y_t).unsqueeze(0)  # the source sees world x = x_src + shift
    depth = torch.full((1, 1, h, w), depth_value)
    T_world_target = torch.eye(4).unsqueeze(0)
    T_world_source = make_transform(torch.eye(3).unsqueeze(0), torch.tensor([[shift, 0.0, 0.0]]))
    return target, source, depth, K, T_world_target, T_world_source


def test_backproject_project_round_trip():
    K = _K()
    depth = torch.rand(1, 1, 32, 96) * 10 + 1
    pts = backproject(depth, K)
    pix, z = project(pts, K)
    v, u = torch.meshgrid(torch.arange(32.0), torch.arange(96.0), indexing="ij")
    assert torch.allclose(pix[0, 0].reshape(32, 96), u, atol=1e-3)
    assert torch.allclose(pix[0, 1].reshape(32, 96), v, atol=1e-3)
    assert torch.allclose(z.reshape(1, 1, 32, 96), depth, atol=1e-4)


def test_scale_intrinsics_keeps_pixel_centres():
    K = _K(32, 96)
    K2 = scale_intrinsics(K, 0.5, 0.5)
    # the image centre stays the image centre: cx = (W-1)/2 → (W/2 - 1)/2
    assert K2[0, 0, 2] == pytest.approx((48 - 1) / 2)
    assert K2[0, 0, 0] == pytest.approx(25.0)


def test_warp_with_true_depth_and_pose_reproduces_target():
    target, source, depth, K, T_wt, T_ws = _textured_plane_views()
    T_source_target = relative_pose(T_wt, T_ws)
    warped, valid = warp_by_depth_pose(source, depth, T_source_target, K)
    inside = valid.bool()
    assert inside.float().mean() > 0.5
    err = (warped - target).abs()[inside.expand_as(warped)].mean()
    wrong, _ = warp_by_depth_pose(source, depth * 1.2, T_source_target, K)
    err_wrong = (wrong - target).abs()[inside.expand_as(wrong)].mean()
    assert err < 0.01
    assert err_wrong > 5 * err


def test_disparity_warp_matches_depth_pose_warp():
    target, source, depth, K, T_wt, T_ws = _textured_plane_views(shift=0.3)
    # rectified stereo: the source (right) camera sits at +baseline along x, so the left
    # pixel u sees the point the right camera sees at u - d, with d = f * B / Z
    disparity = K[0, 0, 0] * 0.3 / depth
    warped_disp, inside = warp_by_disparity(source, disparity)
    warped_pose, _ = warp_by_depth_pose(source, depth, relative_pose(T_wt, T_ws), K)
    m = inside.bool().expand_as(warped_disp)
    assert torch.allclose(warped_disp[m], warped_pose[m], atol=1e-4)


def test_zero_flow_is_identity():
    img = torch.rand(2, 3, 16, 24)
    out, inside = warp_by_flow(img, torch.zeros(2, 2, 16, 24))
    assert torch.allclose(out, img, atol=1e-6)
    assert inside.min() == 1


def test_euler_round_trip_and_order():
    angles = torch.tensor([[0.1, -0.3, 0.7], [-1.0, 0.5, 2.0]])
    R = euler_to_matrix(angles)
    assert torch.allclose(matrix_to_euler(R), angles, atol=1e-5)
    assert torch.allclose(R @ R.transpose(1, 2), torch.eye(3).expand(2, 3, 3), atol=1e-5)
    # R = Rx Ry Rz: a pure rz rotates x towards y
    Rz = euler_to_matrix(torch.tensor([[0.0, 0.0, math.pi / 2]]))
    assert torch.allclose(Rz[0] @ torch.tensor([1.0, 0, 0]), torch.tensor([0.0, 1, 0]), atol=1e-6)


def test_pose_inverse_and_axis_angle():
    T = pose_from_euler(torch.tensor([[0.2, 0.1, -0.4]]), torch.tensor([[1.0, 2.0, 3.0]]))
    assert torch.allclose(T @ invert_transform(T), torch.eye(4).unsqueeze(0), atol=1e-6)
    aa = torch.tensor([[0.0, 0.0, math.pi / 2]])
    T2 = pose_from_axis_angle(aa, torch.zeros(1, 3))
    assert torch.allclose(T2[0, :3, :3] @ torch.tensor([1.0, 0, 0]), torch.tensor([0.0, 1, 0]), atol=1e-6)
    T3 = pose_from_axis_angle(aa, torch.tensor([[1.0, 0, 0]]), invert=True)
    assert torch.allclose(T3, invert_transform(pose_from_axis_angle(aa, torch.tensor([[1.0, 0, 0]]))))


def test_geometry_and_photometric_error_run_in_float32_under_autocast():
    """Under bf16 autocast (train.amp) the warp keeps float32 pixel coordinates: bf16 would
    place u ≈ 600 only to ±2 px. Same numbers as outside autocast, float32 outputs."""
    from depthstream.losses.photometric import photometric_error

    g = torch.Generator().manual_seed(0)
    h, w = 24, 640
    K = torch.tensor([[[720.0, 0.0, 320.0], [0.0, 720.0, 12.0], [0.0, 0.0, 1.0]]])
    depth = (5.0 + 20.0 * torch.rand(1, 1, h, w, generator=g)).bfloat16()  # as a bf16 network would give
    T = pose_from_euler(torch.tensor([[0.01, -0.02, 0.005]]).bfloat16(), torch.tensor([[0.3, 0.0, 1.0]]).bfloat16())
    source = torch.rand(1, 3, h, w, generator=g)
    ref_pixels, ref_z = reproject_pixels(depth.float(), T.float(), K)
    ref_warp, _ = warp_by_depth_pose(source, depth.float(), T.float(), K)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        pixels, z = reproject_pixels(depth, T, K)
        warped, _ = warp_by_depth_pose(source, depth, T, K)
        error = photometric_error(warped, source)
    assert pixels.dtype == torch.float32 and warped.dtype == torch.float32
    assert torch.allclose(pixels, ref_pixels, atol=1e-3) and torch.allclose(z, ref_z)
    assert torch.allclose(warped, ref_warp, atol=1e-5)
    assert torch.allclose(error, photometric_error(ref_warp, source), atol=1e-5)
