"""Trivial baselines that every table row must beat: a constant depth and two pose guesses.

A row that scores no better than these has not learned anything from the images:

* **constant depth** — one value everywhere, the median of the training set's valid
  ground-truth depth (:func:`training_median_depth`, :func:`constant_depth_fn`). Under
  per-image median scaling the value does not matter (it is rescaled to each image's GT
  median), so there it is the "each frame's median depth everywhere" predictor;
* **identity motion** — every relative pose is the identity (:func:`identity_pose_fn`).
  Under the snippet ATE of :func:`~depthstream.evaluation.trajectory.compute_ate`, whose
  least-squares scale of a trajectory that does not move is 0, it scores
  ``sqrt(Σ‖p_i − p_0‖²) / N``;
* **constant velocity** — every relative pose is the training sequences' mean relative
  motion (:func:`mean_relative_motion`, :func:`constant_pose_fn`): the mean translation and
  the rotation of the mean axis-angle vector of ``T_i_(i+1)``.

The functions have the shapes the evaluators take: ``predict(image) -> (H0, W0)`` depth for
:func:`~depthstream.evaluation.runner.evaluate_offline` and ``pose_fn(prev, cur) -> (4, 4)``
``T_prev_cur`` for :func:`~depthstream.evaluation.endoscopy.evaluate_pose`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence

import numpy as np
import torch
from kornia.geometry.conversions import axis_angle_to_rotation_matrix, rotation_matrix_to_axis_angle

from depthstream.data.formats.base import SequenceLayout, SplitEntry
from depthstream.evaluation.trajectory import relative_poses

DepthFn = Callable[[np.ndarray], np.ndarray]
PoseFn = Callable[[np.ndarray, np.ndarray], np.ndarray]


def median_of_depths(depths: Iterable[np.ndarray], min_depth: float, max_depth: float) -> float:
    """Median of the pixels of ``depths`` (each ``(H, W)``) inside ``(min_depth, max_depth)``.

    Raises:
        ValueError: no pixel lies in the range.
    """
    values = [np.asarray(d, dtype=np.float64) for d in depths]
    valid = [d[(d > min_depth) & (d < max_depth)] for d in values]
    pooled = np.concatenate([v.ravel() for v in valid]) if valid else np.zeros(0)
    if pooled.size == 0:
        raise ValueError(f"no ground-truth depth lies in ({min_depth}, {max_depth}).")
    return float(np.median(pooled))


def training_median_depth(
    layout: SequenceLayout,
    entries: Sequence[SplitEntry],
    min_depth: float,
    max_depth: float,
    max_frames: int = 200,
) -> float:
    """The constant-depth baseline's value: the median valid GT depth of training frames.

    Args:
        layout: the dataset reader.
        entries: the training split (every ``len(entries) // max_frames``-th entry is read,
            so at most about ``max_frames`` frames).
        min_depth, max_depth: the evaluation range (pixels outside it are not GT).

    Raises:
        ValueError: no entry has ground-truth depth in the range.
    """
    if not entries:
        raise ValueError("training_median_depth needs at least one training entry.")
    step = max(1, len(entries) // max(1, max_frames))
    depths = []
    for e in entries[::step]:
        d = layout.depth(e.sequence, e.frame, e.side)
        if d is not None:
            depths.append(d)
    if not depths:
        raise ValueError(f"the training frames in '{layout.root}' have no ground-truth depth.")
    return median_of_depths(depths, min_depth, max_depth)


def constant_depth_fn(value: float) -> DepthFn:
    """``predict(image) -> (H0, W0)`` float32 map of ``value`` everywhere (the image's size)."""
    if not value > 0:
        raise ValueError(f"a constant depth must be positive, got {value}.")

    def predict(image: np.ndarray) -> np.ndarray:
        return np.full(np.asarray(image).shape[:2], value, dtype=np.float32)

    return predict


def identity_pose_fn() -> PoseFn:
    """``pose_fn(prev, cur) -> I₄``: the camera never moves."""

    def pose_fn(prev: np.ndarray, cur: np.ndarray) -> np.ndarray:
        return np.eye(4)

    return pose_fn


def constant_pose_fn(T_prev_cur: np.ndarray) -> PoseFn:
    """``pose_fn(prev, cur) -> T_prev_cur`` whatever the frames (a constant-velocity guess)."""
    T = np.asarray(T_prev_cur, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"a relative pose must be (4, 4), got {T.shape}.")

    def pose_fn(prev: np.ndarray, cur: np.ndarray) -> np.ndarray:
        return T.copy()

    return pose_fn


def mean_motion(rel_poses: torch.Tensor) -> np.ndarray:
    """``(4, 4)`` mean of ``(N, 4, 4)`` relative poses: mean translation, and the rotation
    of the mean axis-angle vector (exact for motions about one axis, close for small ones)."""
    rel = torch.as_tensor(rel_poses, dtype=torch.float64)
    if rel.dim() != 3 or rel.shape[0] == 0 or rel.shape[-2:] != (4, 4):
        raise ValueError(f"mean_motion needs (N, 4, 4) poses with N >= 1, got {tuple(rel.shape)}.")
    axis_angle = rotation_matrix_to_axis_angle(rel[:, :3, :3].float()).double().mean(0)
    T = np.eye(4)
    T[:3, :3] = axis_angle_to_rotation_matrix(axis_angle[None].float())[0].double().numpy()
    T[:3, 3] = rel[:, :3, 3].mean(0).numpy()
    return T


def mean_relative_motion(layout: SequenceLayout, sequences: Iterable[str]) -> np.ndarray:
    """The constant-velocity guess: :func:`mean_motion` of every consecutive ``T_i_(i+1)`` of
    the (training) ``sequences``' ground-truth poses.

    Raises:
        ValueError: a sequence has no poses, or there are no consecutive pairs at all.
    """
    rel = []
    for seq in sequences:
        n = layout.num_frames(seq)
        poses = [layout.pose(seq, f) for f in range(n)]
        if any(p is None for p in poses):
            raise ValueError(f"sequence '{seq}' in '{layout.root}' has no ground-truth poses.")
        if n >= 2:
            rel.append(relative_poses(np.stack(poses)))
    if not rel:
        raise ValueError("mean_relative_motion needs a sequence with at least two posed frames.")
    return mean_motion(torch.cat(rel))


def beats(score: float, baseline: float, lower_is_better: bool = True) -> bool:
    """Whether a row's ``score`` is strictly better than the ``baseline``'s."""
    return score < baseline if lower_is_better else score > baseline


__all__ = [
    "beats",
    "constant_depth_fn",
    "constant_pose_fn",
    "identity_pose_fn",
    "mean_motion",
    "mean_relative_motion",
    "median_of_depths",
    "training_median_depth",
]
