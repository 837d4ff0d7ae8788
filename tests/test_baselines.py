"""Trivial baselines: the constant-depth predictor and the identity / constant-velocity poses."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
import torch

from depthstream.data.formats.base import SplitEntry
from depthstream.evaluation.baselines import (
    beats,
    constant_depth_fn,
    constant_pose_fn,
    identity_pose_fn,
    mean_motion,
    mean_relative_motion,
    median_of_depths,
    training_median_depth,
)
from depthstream.evaluation.metrics import compute_depth_metrics
from depthstream.evaluation.trajectory import accumulate_poses, snippet_ate
from depthstream.geometry.pose import pose_from_axis_angle


@dataclass
class FakeLayout:
    """A two-sequence layout with known depths and poses (the SequenceLayout methods used)."""

    depths: dict[str, list[np.ndarray]]
    poses: dict[str, np.ndarray]
    root: str = "fake"

    def num_frames(self, sequence):
        return len(self.depths[sequence])

    def depth(self, sequence, frame, side="l"):
        return self.depths[sequence][frame]

    def pose(self, sequence, frame):
        return self.poses[sequence][frame]


def _motion(n: int, rz: float, t: tuple[float, float, float]) -> np.ndarray:
    rel = pose_from_axis_angle(
        torch.tensor([[0.0, 0.0, rz]] * n, dtype=torch.float64),
        torch.tensor([t] * n, dtype=torch.float64),
    )
    return accumulate_poses(rel).numpy()


def test_median_ignores_pixels_outside_the_range():
    a = np.array([[0.0, 1.0], [2.0, 90.0]])  # 0 invalid, 90 above the cap
    b = np.array([[3.0, 4.0], [5.0, 0.0]])
    assert median_of_depths([a, b], 1e-3, 80.0) == pytest.approx(3.0)  # of 1, 2, 3, 4, 5
    with pytest.raises(ValueError, match="no ground-truth depth"):
        median_of_depths([np.zeros((2, 2))], 1e-3, 80.0)


def test_training_median_reads_the_training_entries_only():
    layout = FakeLayout(
        {"a": [np.full((2, 2), 2.0), np.full((2, 2), 4.0)], "b": [np.full((2, 2), 50.0)]},
        {},
    )
    entries = [SplitEntry("a", 0), SplitEntry("a", 1)]
    assert training_median_depth(layout, entries, 1e-3, 80.0) == pytest.approx(3.0)


def test_constant_depth_fills_the_image_and_median_scaling_makes_its_value_irrelevant():
    predict = constant_depth_fn(7.0)
    image = np.zeros((4, 6, 3), dtype=np.uint8)
    depth = predict(image)
    assert depth.shape == (4, 6) and np.all(depth == 7.0)
    gt = np.linspace(2.0, 20.0, 24).reshape(4, 6)
    a = compute_depth_metrics(constant_depth_fn(7.0)(image), gt, median_scaling=True)
    b = compute_depth_metrics(constant_depth_fn(0.5)(image), gt, median_scaling=True)
    assert a["abs_rel"] == pytest.approx(b["abs_rel"])
    # without scaling the value matters, and the GT median is the better constant here
    med = compute_depth_metrics(constant_depth_fn(float(np.median(gt)))(image), gt)
    far = compute_depth_metrics(constant_depth_fn(40.0)(image), gt)
    assert med["abs_rel"] < far["abs_rel"]
    with pytest.raises(ValueError, match="positive"):
        constant_depth_fn(0.0)


def test_identity_motion_ate_is_the_root_sum_of_displacements_over_n():
    gt = _motion(5, 0.0, (0.0, 0.0, 1.0))  # 6 poses, straight, 1 unit per frame
    rel = np.stack([identity_pose_fn()(None, None) for _ in range(5)])
    ate, _ = snippet_ate(torch.from_numpy(gt), torch.from_numpy(rel))
    # first snippet: 5 positions 0..4 along z; sqrt(0+1+4+9+16)/5; the later ones are shorter
    expected = np.mean([math.sqrt(30) / 5, math.sqrt(30) / 5, math.sqrt(14) / 4, math.sqrt(5) / 3])
    assert ate == pytest.approx(expected)


def test_mean_motion_of_a_constant_motion_is_that_motion_and_its_ate_is_zero():
    gt = _motion(6, 0.02, (0.1, 0.0, 1.5))  # 7 poses
    layout = FakeLayout({"a": [None] * 7}, {"a": gt})
    T = mean_relative_motion(layout, ["a"])
    np.testing.assert_allclose(T, np.linalg.inv(gt[0]) @ gt[1], atol=1e-6)
    rel = np.stack([constant_pose_fn(T)(None, None) for _ in range(6)])
    ate, _ = snippet_ate(torch.from_numpy(gt), torch.from_numpy(rel))
    assert ate < 1e-5
    ident = np.stack([np.eye(4)] * 6)
    ate_identity, _ = snippet_ate(torch.from_numpy(gt), torch.from_numpy(ident))
    assert ate_identity > 0.5


def test_mean_motion_averages_translation_and_axis_angle():
    rel = pose_from_axis_angle(
        torch.tensor([[0.0, 0.1, 0.0], [0.0, 0.3, 0.0]], dtype=torch.float64),
        torch.tensor([[1.0, 0.0, 0.0], [3.0, 0.0, 2.0]], dtype=torch.float64),
    )
    T = mean_motion(rel)
    expected = pose_from_axis_angle(
        torch.tensor([[0.0, 0.2, 0.0]], dtype=torch.float64),
        torch.tensor([[2.0, 0.0, 1.0]], dtype=torch.float64),
    )[0].numpy()
    np.testing.assert_allclose(T, expected, atol=1e-6)


def test_missing_poses_and_bad_inputs_are_named():
    layout = FakeLayout({"a": [None, None]}, {"a": [None, None]})
    with pytest.raises(ValueError, match="'a'.*no ground-truth poses"):
        mean_relative_motion(layout, ["a"])
    with pytest.raises(ValueError, match=r"\(4, 4\)"):
        constant_pose_fn(np.eye(3))


def test_beats_is_strict_in_both_directions():
    assert beats(0.1, 0.2) and not beats(0.2, 0.2)
    assert beats(0.9, 0.8, lower_is_better=False) and not beats(0.8, 0.8, lower_is_better=False)
