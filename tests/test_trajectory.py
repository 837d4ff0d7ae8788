"""Trajectory metrics (ATE, rotation error) and TUM files."""

import math

import numpy as np
import pytest
import torch

from depthstream.data.formats.base import DataFormatError
from depthstream.evaluation.trajectory import (
    accumulate_poses,
    compute_ate,
    read_tum,
    relative_poses,
    rotation_angle,
    rotation_error,
    snippet_ate,
    snippet_errors,
    trajectory_ate,
    umeyama_alignment,
    write_tum,
)
from depthstream.geometry.pose import make_transform, pose_from_axis_angle


def _rz(theta: float) -> torch.Tensor:
    c, s = math.cos(theta), math.sin(theta)
    return torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)


@pytest.fixture
def gt_poses():
    g = torch.Generator().manual_seed(0)
    rel = pose_from_axis_angle(
        0.05 * torch.randn(11, 3, generator=g, dtype=torch.float64),
        torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
        + 0.3 * torch.randn(11, 3, generator=g, dtype=torch.float64),
    )
    return accumulate_poses(rel)  # (12, 4, 4)


def _af_sfmlearner_pose_protocol(
    camera_pose: np.ndarray, pred_next_from_current: np.ndarray, track_length: int = 5
) -> tuple[float, float, float, float]:
    """AF-SfMLearner's pose protocol, re-implemented from its definition.

    ShuweiShao/AF-SfMLearner (https://github.com/ShuweiShao/AF-SfMLearner) ``export_gt_pose.py`` (``export_gt_depths_SCARED``: the ground
    truth of image n is ``camera-pose[n] @ pinv(camera-pose[n-1])``) and ``evaluate_pose.py``
    (``dump_xyz``, ``dump_r``, ``compute_ate``, ``compute_re`` and the snippet loop of
    ``evaluate``; ``compute_re`` is called as ``compute_re(local_rs, gt_rs)``), which derive
    from nianticlabs/monodepth2 (https://github.com/nianticlabs/monodepth2) ``evaluate_pose.py`` (``dump_xyz`` and
    ``compute_ate`` there and here are marked "from https://github.com/tinghuiz/SfMLearner").

    Args:
        camera_pose: ``(F, 4, 4)`` SCARED ``camera-pose`` (world -> camera).
        pred_next_from_current: ``(F-1, 4, 4)`` the network's pose of frame k in frame k+1.

    Returns:
        ``(mean ATE, std ATE, mean RE, std RE)`` as ``evaluate`` prints them.
    """
    gt_local_poses = np.array(
        [camera_pose[k + 1] @ np.linalg.pinv(camera_pose[k]) for k in range(len(camera_pose) - 1)]
    )

    def dump(transforms, part):
        out, cam_to_world = [part(np.eye(4))], np.eye(4)
        for t in transforms:
            cam_to_world = np.dot(cam_to_world, t)
            out.append(part(cam_to_world))
        return np.array(out)

    def ate(gt, pred):
        pred = pred + (gt[0] - pred[0])[None, :]
        scale = np.sum(gt * pred) / np.sum(pred**2)
        return np.sqrt(np.sum((pred * scale - gt) ** 2)) / gt.shape[0]

    def re(gtruth_r, pred_r):
        total = 0.0
        for g, p in zip(gtruth_r, pred_r):
            R = g @ np.linalg.inv(p)
            s = np.linalg.norm([R[0, 1] - R[1, 0], R[1, 2] - R[2, 1], R[0, 2] - R[2, 0]])
            total += np.arctan2(s, np.trace(R) - 1)
        return total / gtruth_r.shape[0]

    def xyz(t):
        return t[:3, 3]

    def rot(t):
        return t[:3, :3]

    ates, res = [], []
    num_frames = gt_local_poses.shape[0]
    for i in range(0, num_frames - 1):
        window = slice(i, i + track_length - 1)
        ates.append(ate(dump(gt_local_poses[window], xyz), dump(pred_next_from_current[window], xyz)))
        res.append(re(dump(pred_next_from_current[window], rot), dump(gt_local_poses[window], rot)))
    return float(np.mean(ates)), float(np.std(ates)), float(np.mean(res)), float(np.std(res))


def _noisy(rel: torch.Tensor, seed: int, scale: float = 0.37) -> torch.Tensor:
    """A prediction: ``rel`` at another scale with rotation and translation noise."""
    g = torch.Generator().manual_seed(seed)
    n = rel.shape[0]
    noise = pose_from_axis_angle(
        0.02 * torch.randn(n, 3, generator=g, dtype=torch.float64),
        0.1 * torch.randn(n, 3, generator=g, dtype=torch.float64),
    )
    out = rel @ noise
    out[:, :3, 3] *= scale
    return out


def test_compute_ate_hand_value():
    gt = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]])
    pred = np.array([[0.0, 0, 0], [1, 1, 0], [2, 0, 0]])
    # scale = 5/6; residuals (-1/6, 5/6, 0), (-1/3, 0, 0) -> sqrt(30/36) / 3
    assert compute_ate(gt, pred) == pytest.approx(math.sqrt(30 / 36) / 3, abs=1e-12)
    # a constant offset of the prediction is removed by the first-frame alignment
    assert compute_ate(gt, pred + np.array([5.0, -2.0, 1.0])) == pytest.approx(
        math.sqrt(30 / 36) / 3, abs=1e-12
    )


def test_accumulate_and_relative_are_inverse(gt_poses):
    rel = relative_poses(gt_poses)
    assert rel.shape == (11, 4, 4)
    assert torch.allclose(accumulate_poses(rel, start=gt_poses[0]), gt_poses, atol=1e-10)
    assert torch.allclose(relative_poses(accumulate_poses(rel)), rel, atol=1e-10)
    # each relative pose maps camera i+1 into camera i
    assert torch.allclose(gt_poses[3] @ rel[3], gt_poses[4], atol=1e-10)


def test_ate_zero_for_scaled_copy_and_positive_when_perturbed(gt_poses):
    rel = relative_poses(gt_poses)
    scaled = rel.clone()
    scaled[:, :3, 3] *= 0.37  # monocular scale ambiguity
    mean, std = snippet_ate(gt_poses, scaled)
    assert mean < 1e-10 and std < 1e-10
    # invariant to where the ground-truth trajectory sits in the world
    G = pose_from_axis_angle(
        torch.tensor([[0.3, -1.0, 0.2]], dtype=torch.float64),
        torch.tensor([[4.0, 5.0, 6.0]], dtype=torch.float64),
    )
    assert snippet_ate(G @ gt_poses, scaled)[0] < 1e-10

    perturbed = scaled.clone()
    perturbed[5, :3, 3] += torch.tensor([0.2, -0.1, 0.0], dtype=torch.float64)
    ate, _ = snippet_errors(gt_poses, perturbed)
    assert ate.shape == (10,)  # F - 2 snippets, as AF-SfMLearner
    assert ate.max() > 1e-3
    # snippets that do not contain step 5 are untouched
    assert ate[:2].max() < 1e-10 and ate[6:].max() < 1e-10


def test_snippet_ate_re_replay_af_sfmlearner(gt_poses):
    """The default protocol equals AF-SfMLearner's evaluate_pose.py on a synthetic sequence."""
    world_to_camera = torch.linalg.inv(gt_poses)  # SCARED's camera-pose
    pred_rel = _noisy(relative_poses(gt_poses), seed=1)  # depthstream's T_i_(i+1)
    # AF-SfMLearner scores the pose of frame k in frame k+1 for the prediction too
    ref = _af_sfmlearner_pose_protocol(world_to_camera.numpy(), torch.linalg.inv(pred_rel).numpy())
    ours = snippet_ate(gt_poses, pred_rel) + rotation_error(gt_poses, pred_rel)
    assert ref[0] > 1e-3 and ref[2] > 1e-3  # a prediction with real errors
    np.testing.assert_allclose(ours, ref, rtol=1e-12, atol=1e-15)
    # the default is the named protocol
    assert snippet_ate(gt_poses, pred_rel, protocol="af_sfmlearner") == snippet_ate(gt_poses, pred_rel)


def test_first_camera_frame_protocol_is_the_snippet_trajectory(gt_poses):
    """The departure chains T_i_(i+1): each snippet is its true trajectory in its first
    camera, and on the same predictions it gives other numbers than AF's protocol."""
    pred_rel = _noisy(relative_poses(gt_poses), seed=2)
    ate, re = snippet_errors(gt_poses, pred_rel, protocol="first_camera_frame")
    pred_world = accumulate_poses(pred_rel)
    i = 3  # snippet of frames 3..7, against the direct inv(G_3) G_j
    gt_local = torch.linalg.inv(gt_poses[i]) @ gt_poses[i : i + 5]
    pred_local = torch.linalg.inv(pred_world[i]) @ pred_world[i : i + 5]
    assert ate[i] == pytest.approx(compute_ate(gt_local[:, :3, 3], pred_local[:, :3, 3]), abs=1e-12)
    assert re[i] == pytest.approx(float(rotation_angle(gt_local, pred_local).mean()), abs=1e-12)
    af_ate, af_re = snippet_errors(gt_poses, pred_rel)
    assert not np.allclose(ate.numpy(), af_ate.numpy(), rtol=1e-3)
    assert not np.allclose(re.numpy(), af_re.numpy(), rtol=1e-3)
    with pytest.raises(ValueError, match="pose protocol"):
        snippet_errors(gt_poses, pred_rel, protocol="kitti")


def test_umeyama_recovers_a_similarity_and_trajectory_ate(gt_poses):
    g = torch.Generator().manual_seed(3)
    R = pose_from_axis_angle(
        torch.tensor([[0.4, -0.7, 1.1]], dtype=torch.float64), torch.zeros(1, 3, dtype=torch.float64)
    )[0, :3, :3]
    t, s = torch.tensor([3.0, -1.0, 2.0], dtype=torch.float64), 0.25
    gt = gt_poses[:, :3, 3]
    pred = (gt - t) @ R / s  # gt = s R pred + t
    R_hat, t_hat, s_hat = umeyama_alignment(pred, gt)
    assert torch.allclose(R_hat, R, atol=1e-10) and torch.allclose(t_hat, t, atol=1e-10)
    assert s_hat == pytest.approx(s, rel=1e-10)
    pred_poses = gt_poses.clone()
    pred_poses[:, :3, 3] = pred
    assert trajectory_ate(gt_poses, pred_poses) < 1e-10
    # a rigid alignment cannot undo the scale
    assert trajectory_ate(gt_poses, pred_poses, correct_scale=False) > 0.1
    # with noise: the RMSE of the aligned positions, and no similarity does better
    noisy = pred_poses.clone()
    noisy[:, :3, 3] += 0.05 * torch.randn(gt.shape, generator=g, dtype=torch.float64)
    R_hat, t_hat, s_hat = umeyama_alignment(noisy[:, :3, 3], gt)
    residual = s_hat * noisy[:, :3, 3] @ R_hat.T + t_hat - gt
    value = trajectory_ate(gt_poses, noisy)
    assert value == pytest.approx(float(residual.pow(2).sum(1).mean().sqrt()), rel=1e-12)
    for ds in (0.99, 1.01):
        worse = ds * s_hat * noisy[:, :3, 3] @ R_hat.T + t_hat - gt
        assert float(worse.pow(2).sum(1).mean().sqrt()) > value


def test_rotation_angle_known_values():
    R = torch.stack([_rz(0.3), _rz(3.0), _rz(-1.2)])
    eye3 = torch.eye(3, dtype=torch.float64).expand(3, 3, 3)
    assert torch.allclose(
        rotation_angle(R, eye3), torch.tensor([0.3, 3.0, 1.2], dtype=torch.float64), atol=1e-10
    )
    assert torch.allclose(
        rotation_angle(eye3, R), torch.tensor([0.3, 3.0, 1.2], dtype=torch.float64), atol=1e-10
    )


def test_rotation_error_zero_and_known_offset():
    n_frames, theta = 8, 0.1
    rel_gt = make_transform(
        torch.eye(3, dtype=torch.float64).expand(n_frames - 1, 3, 3),
        torch.tensor([[0.0, 0.0, 1.0]] * (n_frames - 1), dtype=torch.float64),
    )
    gt = accumulate_poses(rel_gt)
    assert rotation_error(gt, rel_gt) == pytest.approx((0.0, 0.0), abs=1e-12)

    rel_pred = rel_gt.clone()
    rel_pred[:, :3, :3] = _rz(theta)
    # frame k of a snippet is off by k*theta; snippets hold 5,5,5,5,4,3 frames
    per_snippet = np.array([2, 2, 2, 2, 1.5, 1.0]) * theta
    mean, std = rotation_error(gt, rel_pred)
    assert mean == pytest.approx(per_snippet.mean(), abs=1e-10)
    assert std == pytest.approx(per_snippet.std(), abs=1e-10)


def test_shape_errors(gt_poses):
    with pytest.raises(ValueError, match="F-1"):
        snippet_ate(gt_poses, relative_poses(gt_poses)[:-1])
    with pytest.raises(ValueError, match="3 frames"):
        snippet_ate(gt_poses[:2], relative_poses(gt_poses[:2]))


def test_tum_round_trip_and_quaternion_order(tmp_path, gt_poses):
    ts = np.arange(12) * 0.05 + 1305031102.175304
    path = write_tum(tmp_path / "sub" / "traj.txt", ts, gt_poses)
    ts2, poses2 = read_tum(path)
    assert np.allclose(ts2, ts, atol=1e-6)
    assert torch.allclose(poses2, gt_poses, atol=1e-9)

    # TUM stores (qx, qy, qz, qw): a 90 degree turn about z is (0, 0, sin 45, cos 45)
    T = make_transform(_rz(math.pi / 2)[None], torch.tensor([[1.0, 2.0, 3.0]], dtype=torch.float64))
    write_tum(tmp_path / "one.txt", [0.0], T)
    line = (tmp_path / "one.txt").read_text().splitlines()[1].split()
    assert np.allclose(
        [float(v) for v in line[1:]], [1, 2, 3, 0, 0, math.sqrt(0.5), math.sqrt(0.5)], atol=1e-9
    )


def test_tum_bad_files(tmp_path):
    with pytest.raises(DataFormatError, match="missing.txt"):
        read_tum(tmp_path / "missing.txt")
    bad = tmp_path / "bad.txt"
    bad.write_text("# comment\n0 1 2 3 0 0 0 1\n1 1 2 3 0 0 1\n")
    with pytest.raises(DataFormatError, match=r"bad.txt:3"):
        read_tum(bad)
