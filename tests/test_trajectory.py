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


def _reference_snippet_ate(
    gt_poses: np.ndarray, pred_rel: np.ndarray, track_length: int = 5
) -> list[float]:
    """AF-SfMLearner evaluate_pose.py transcribed: dump_xyz + compute_ate over snippets."""

    def dump_xyz(ts):
        xyzs, cam_to_world = [np.zeros(3)], np.eye(4)
        for t in ts:
            cam_to_world = cam_to_world @ t
            xyzs.append(cam_to_world[:3, 3])
        return np.array(xyzs)

    def ate(gt, pred):
        pred = pred + (gt[0] - pred[0])[None]
        scale = np.sum(gt * pred) / np.sum(pred**2)
        return np.sqrt(np.sum((pred * scale - gt) ** 2)) / gt.shape[0]

    gt_local = [np.linalg.inv(gt_poses[i - 1]) @ gt_poses[i] for i in range(1, len(gt_poses))]
    return [
        ate(
            dump_xyz(gt_local[i : i + track_length - 1]),
            dump_xyz(pred_rel[i : i + track_length - 1]),
        )
        for i in range(len(gt_local) - 1)
    ]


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
    ref = _reference_snippet_ate(gt_poses.numpy(), perturbed.numpy())
    assert np.allclose(ate.numpy(), ref, atol=1e-12)
    assert ate.max() > 1e-3
    # snippets that do not contain step 5 are untouched
    assert ate[:2].max() < 1e-10 and ate[6:].max() < 1e-10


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
