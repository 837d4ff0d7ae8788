"""Our TUM trajectories open in evo, and evo's APE with scale alignment equals our ATE.

evo (MichaelGrupp/evo) is the tool users compare trajectories with:
``evo_ape tum gt.tum pred.tum --align --correct_scale`` is ``evo.main_ape.ape(ref, est,
PoseRelation.translation_part, align=True, correct_scale=True)`` and its ``rmse``.
"""

import numpy as np
import pytest
import torch
from evo.core.metrics import PoseRelation
from evo.main_ape import ape
from evo.tools.file_interface import read_tum_trajectory_file

from depthstream.evaluation.endoscopy import evaluate_pose
from depthstream.evaluation.trajectory import accumulate_poses, read_tum, trajectory_ate
from depthstream.geometry.pose import pose_from_axis_angle

FRAMES = 12


class _PoseLayout:
    """A sequence whose frame ``f`` is a 2x2 image filled with ``f``, with known poses."""

    root = "memory"

    def __init__(self, poses: torch.Tensor) -> None:
        self.poses = poses

    def num_frames(self, sequence: str) -> int:
        return len(self.poses)

    def image(self, sequence: str, frame: int, side: str = "l") -> np.ndarray:
        return np.full((2, 2, 3), frame, dtype=np.uint8)

    def pose(self, sequence: str, frame: int) -> np.ndarray:
        return self.poses[frame].numpy()


def _trajectory(seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    rel = pose_from_axis_angle(
        0.08 * torch.randn(FRAMES - 1, 3, generator=g, dtype=torch.float64),
        torch.tensor([0.0, 0.0, 2.0], dtype=torch.float64)
        + 0.8 * torch.randn(FRAMES - 1, 3, generator=g, dtype=torch.float64),
    )
    start = pose_from_axis_angle(
        torch.tensor([[0.2, 0.5, -0.3]], dtype=torch.float64),
        torch.tensor([[10.0, -4.0, 3.0]], dtype=torch.float64),
    )[0]
    return accumulate_poses(rel, start=start)


def test_evo_ape_with_scale_alignment_equals_our_trajectory_ate(tmp_path):
    gt = _trajectory(0)
    g = torch.Generator().manual_seed(1)
    noise = pose_from_axis_angle(
        0.03 * torch.randn(FRAMES - 1, 3, generator=g, dtype=torch.float64),
        0.3 * torch.randn(FRAMES - 1, 3, generator=g, dtype=torch.float64),
    )
    true_rel = torch.linalg.inv(gt[:-1]) @ gt[1:]

    def pose_fn(prev: np.ndarray, cur: np.ndarray) -> np.ndarray:  # T_prev_cur, at 1/3 scale
        T = (true_rel[int(prev[0, 0, 0])] @ noise[int(prev[0, 0, 0])]).clone()
        T[:3, 3] /= 3.0
        return T.numpy()

    report = evaluate_pose(pose_fn, _PoseLayout(gt), "d/k", out_dir=tmp_path)
    ref = read_tum_trajectory_file(str(report.paths["gt"]))
    est = read_tum_trajectory_file(str(report.paths["pred"]))
    assert ref.num_poses == est.num_poses == FRAMES
    # evo reads the poses we wrote (TUM order tx ty tz qx qy qz qw, camera to world)
    _, ours_gt = read_tum(report.paths["gt"])
    np.testing.assert_allclose(np.stack(ref.poses_se3), ours_gt.numpy(), atol=1e-9)

    result = ape(ref, est, PoseRelation.translation_part, align=True, correct_scale=True)
    evo_rmse = result.stats["rmse"]
    assert evo_rmse > 0.05  # the noise is visible
    assert report.trajectory_ate == pytest.approx(evo_rmse, rel=1e-9)
    # and on the very poses evo read, to rounding
    _, ours_pred = read_tum(report.paths["pred"])
    assert trajectory_ate(ours_gt, ours_pred) == pytest.approx(evo_rmse, rel=1e-12)
    # evo's rigid alignment (no --correct_scale) is our correct_scale=False
    est_rigid = read_tum_trajectory_file(str(report.paths["pred"]))
    rigid = ape(ref, est_rigid, PoseRelation.translation_part, align=True, correct_scale=False)
    assert trajectory_ate(ours_gt, ours_pred, correct_scale=False) == pytest.approx(
        rigid.stats["rmse"], rel=1e-12
    )
