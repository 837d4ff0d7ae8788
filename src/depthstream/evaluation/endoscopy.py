"""The endoscopic paper's evaluations: SCARED depth (Tables 3, 5), NCC (Tables 2, 6), pose (Tables 4, 7).

Like :mod:`depthstream.evaluation.runner`, these know nothing about networks; they take
plain functions on ``(H0, W0, 3)`` uint8 frames at the dataset's native resolution:

* ``predict(image) -> (H0, W0)`` depth (e.g. :meth:`depthstream.inference.predictor.DepthPredictor.predict`);
* ``pose_fn(prev_image, image) -> (4, 4)`` ``T_prev_cur``, the current camera's pose in the
  previous camera's frame (e.g. :meth:`depthstream.inference.pose.PosePredictor.relative_pose`).

Protocols:

* depth — :func:`evaluate_depth_scared`: per-frame median scaling (eq. 14), ground truth
  and predictions capped at 150 mm ("an upper limit of 150 mms"), 1e-3 mm floor, no crop,
  through :func:`~depthstream.evaluation.runner.evaluate_offline` (the one metrics loop);
* NCC — :func:`evaluate_ncc`: the target ``t`` against ``t̂``, the adjacent frame ``s``
  warped into the target view with the predicted depth and pose (eq. 13); the predicted
  depth and pose share the network's scale, so no scaling is needed. The paper calls it
  "normalized *local* cross-correlation" after the registration papers [41, 42], so the
  default is eq. 13's *squared* local NCC over 9×9 windows (VoxelMorph's window), which
  is sign-invariant; ``form="signed"`` keeps the sign, ``window=None`` gives the global
  Pearson coefficient (:func:`depthstream.evaluation.ncc.ncc`);
* pose — :func:`evaluate_pose`: AF-SfMLearner's protocol of
  :mod:`depthstream.evaluation.trajectory` (``pose[k+1] @ inv(pose[k])`` chained over
  5-frame snippets; the *snippet ATE / RE*, mean and std), the whole-trajectory ATE
  (Umeyama similarity alignment, RMSE; evo's ``--align --correct_scale``) as a second,
  separately named number, trajectories written as TUM files.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from depthstream.config import EvalConfig
from depthstream.core.images import image_to_tensor
from depthstream.data.formats.base import SequenceLayout, SplitEntry
from depthstream.data.formats.scared import (  # the paper's range (mm)
    SCARED_MAX_DEPTH,
    SCARED_MIN_DEPTH,
)
from depthstream.evaluation.ncc import ncc
from depthstream.evaluation.runner import EvaluationReport, evaluate_offline
from depthstream.evaluation.trajectory import (
    accumulate_poses,
    relative_poses,
    rotation_error,
    snippet_ate,
    trajectory_ate,
    write_tum,
)
from depthstream.geometry import invert_transform, warp_by_depth_pose

DepthFn = Callable[[np.ndarray], np.ndarray]
PoseFn = Callable[[np.ndarray, np.ndarray], np.ndarray]

#: local NCC window (VoxelMorph's default, refs. [41, 42] of the paper)
NCC_WINDOW = 9


def scared_eval_config(batch_size: int = 4) -> EvalConfig:
    """``EvalConfig(min_depth=1e-3, max_depth=150, crop="none", median_scaling=True)`` (eq. 14)."""
    return EvalConfig(
        min_depth=SCARED_MIN_DEPTH, max_depth=SCARED_MAX_DEPTH, crop="none",
        median_scaling=True, batch_size=batch_size,
    )


def evaluate_depth_scared(
    predict: DepthFn, layout: SequenceLayout, entries: list[SplitEntry], progress: bool = False
) -> EvaluationReport:
    """Eigen depth metrics on SCARED the paper's way (Tables 3 and 5).

    For each entry the prediction (at the GT resolution) is scaled by
    ``median(D_gt) / median(D_pred)`` over the valid pixels (eq. 14), ground truth outside
    ``(1e-3, 150)`` mm is ignored and the scaled prediction is clipped to ``[1e-3, 150]``;
    no crop. Metrics are averaged over frames (and per sequence in the report).

    Args:
        predict: ``(H0, W0, 3)`` uint8 → ``(H0, W0)`` depth (any scale).
        layout: a layout with ground-truth depth (e.g. :class:`~depthstream.data.formats.scared.ScaredLayout`).
        entries: the frames to score (e.g. ``layout.split("test")``).

    Returns:
        :class:`~depthstream.evaluation.runner.EvaluationReport` (``report.accumulator.mean()``
        holds ``abs_rel, sq_rel, rmse, rmse_log, a1, a2, a3`` and the scale ratio).
    """
    return evaluate_offline(predict, layout, entries, scared_eval_config(), progress=progress)


def _image_tensor(image: np.ndarray) -> torch.Tensor:
    return image_to_tensor(image, torch.float64)[None]


def synthesise_target(
    target: np.ndarray, source: np.ndarray, depth: np.ndarray, T_source_target: np.ndarray, K: np.ndarray
) -> tuple[torch.Tensor, torch.Tensor]:
    """``t̂``: ``source`` warped into the target view with target ``depth`` and ``T_source_target``.

    Args:
        target: ``(H, W, 3)`` uint8 (only its size is used).
        source: ``(H, W, 3)`` uint8.
        depth: ``(H, W)`` predicted target depth.
        T_source_target: ``(4, 4)`` target-camera points into the source camera.
        K: ``(3, 3)`` intrinsics at ``(H, W)``.

    Returns:
        ``(warped, valid)``: ``(1, 3, H, W)`` float64 in [0, 1] and the ``(1, 1, H, W)`` mask
        of pixels that land inside the source in front of its camera
        (:func:`depthstream.geometry.warp_by_depth_pose`).
    """
    h, w = target.shape[:2]
    if depth.shape != (h, w) or source.shape[:2] != (h, w):
        raise ValueError(
            f"synthesise_target: target {target.shape[:2]}, source {source.shape[:2]} and depth "
            f"{depth.shape} must have the same size."
        )
    D = torch.from_numpy(np.asarray(depth, dtype=np.float64))[None, None]
    T = torch.as_tensor(np.asarray(T_source_target, dtype=np.float64))[None]
    Kt = torch.as_tensor(np.asarray(K, dtype=np.float64))[None]
    return warp_by_depth_pose(_image_tensor(source), D, T, Kt)


def evaluate_ncc(
    predict: DepthFn,
    pose_fn: PoseFn,
    layout: SequenceLayout,
    entries: list[SplitEntry],
    offset: int = -1,
    window: int | None = NCC_WINDOW,
    progress: bool = False,
    form: str | None = None,
) -> dict[str, float]:
    """Mean NCC per sequence between each target frame and its synthesised frame (Tables 2, 6).

    For every entry ``t`` the source is frame ``t + offset``; ``t̂`` is the source warped by
    the predicted depth of ``t`` and the predicted pose (:func:`synthesise_target`): for
    ``offset < 0`` ``T_source_target = pose_fn(source, target)``, for ``offset > 0`` its
    inverse ``pose_fn(target, source)⁻¹``. The NCC (:func:`depthstream.evaluation.ncc.ncc`,
    local ``window`` or global for ``None``) is taken over the pixels that land inside the
    source; entries whose source frame falls outside the sequence are skipped. ``form``:
    ``"squared"`` (the default with a window: eq. 13's squared local NCC, sign-invariant)
    or ``"signed"`` (:data:`depthstream.evaluation.ncc.NCC_FORMS`).

    Returns:
        ``{sequence: mean NCC}`` in the order the sequences first appear in ``entries``.

    Raises:
        ValueError: ``offset`` is 0, or no entry has a source frame.
    """
    if offset == 0:
        raise ValueError("evaluate_ncc: offset must name another frame (e.g. -1, the previous one).")
    scores: dict[str, list[float]] = {}
    iterator = entries
    if progress:
        from tqdm.auto import tqdm

        iterator = tqdm(entries, desc="ncc", unit="img", leave=False)
    for entry in iterator:
        s = entry.frame + offset
        if not 0 <= s < layout.num_frames(entry.sequence):
            continue
        target = layout.image(entry.sequence, entry.frame, entry.side)
        source = layout.image(entry.sequence, s, entry.side)
        if offset < 0:
            T = np.asarray(pose_fn(source, target), dtype=np.float64)
        else:
            T_ts = torch.as_tensor(np.asarray(pose_fn(target, source), dtype=np.float64))[None]
            T = invert_transform(T_ts)[0].numpy()
        depth = np.asarray(predict(target), dtype=np.float64)
        K = layout.intrinsics(entry.sequence, entry.side)
        warped, valid = synthesise_target(target, source, depth, T, K)
        value = ncc(_image_tensor(target), warped, valid, window=window, form=form)
        scores.setdefault(entry.sequence, []).append(float(value[0]))
    if not scores:
        raise ValueError(f"evaluate_ncc: no entry has a frame at offset {offset} inside its sequence.")
    return {seq: float(np.mean(v)) for seq, v in scores.items()}


@dataclass
class PoseReport:
    """Trajectory metrics of one sequence (Tables 4 and 7) and the TUM files written.

    ``ate_*`` / ``re_*`` are the *snippet* ATE / RE of ``protocol`` (the paper's Table 4
    numbers under the default ``"af_sfmlearner"``); ``trajectory_ate`` is the
    whole-trajectory ATE (RMSE after a similarity alignment), a different number.
    """

    sequence: str
    ate_mean: float
    ate_std: float
    re_mean: float
    re_std: float
    num_frames: int
    trajectory_ate: float = float("nan")
    protocol: str = "af_sfmlearner"
    paths: dict[str, Path] = field(default_factory=dict)

    def as_dict(self) -> dict[str, float | int | str]:
        """The numbers under the names they are reported with (``metrics.json``, the CLI)."""
        return {
            "protocol": self.protocol,
            "snippet_ate_mean": self.ate_mean,
            "snippet_ate_std": self.ate_std,
            "snippet_re_mean": self.re_mean,
            "snippet_re_std": self.re_std,
            "trajectory_ate": self.trajectory_ate,
            "num_frames": self.num_frames,
        }

    def summary(self) -> str:
        """One line: ``<sequence>: snippet ATE m ± s, snippet RE m ± s rad, trajectory ATE x``."""
        return (
            f"{self.sequence}: snippet ATE {self.ate_mean:.4f} ± {self.ate_std:.4f}, "
            f"snippet RE {self.re_mean:.4f} ± {self.re_std:.4f} rad ({self.protocol}), "
            f"trajectory ATE {self.trajectory_ate:.4f} (Sim(3)-aligned RMSE)"
        )


def _gt_poses(layout: SequenceLayout, sequence: str) -> np.ndarray:
    """``(F, 4, 4)`` ground-truth ``T_world_cam`` of every frame of ``sequence``."""
    gt = []
    for f in range(layout.num_frames(sequence)):
        pose = layout.pose(sequence, f)
        if pose is None:
            raise ValueError(
                f"the dataset at '{layout.root}' has no ground-truth pose for frame {f} of '{sequence}'."
            )
        gt.append(np.asarray(pose, dtype=np.float64))
    return np.stack(gt)


def evaluate_pose(
    pose_fn: PoseFn,
    layout: SequenceLayout,
    sequence: str,
    out_dir: str | Path | None = None,
    snippet: int = 5,
    progress: bool = False,
    protocol: str = "af_sfmlearner",
) -> PoseReport:
    """AF-SfMLearner's pose evaluation of one sequence (Tables 4, 7).

    ``rel[i] = pose_fn(frame_i, frame_i+1) = T_i_(i+1)`` for every consecutive pair. The
    snippet ATE / RE (:func:`~depthstream.evaluation.trajectory.snippet_errors`): under the
    default ``protocol="af_sfmlearner"`` ground truth and predictions are both scored as
    ``T_(i+1)_i`` (AF-SfMLearner's ``pose[k+1] @ inv(pose[k])``) chained over 5-frame
    snippets as its ``dump_xyz`` / ``dump_r`` chain them; the ATE after aligning the first
    position and fitting one scale, the rotation error in radians, each as mean and
    population std over the snippets. ``protocol="first_camera_frame"`` chains ``T_i_(i+1)``
    instead (see :mod:`~depthstream.evaluation.trajectory`). ``trajectory_ate``: the chained
    predictions against the whole ground-truth trajectory after a similarity alignment
    (:func:`~depthstream.evaluation.trajectory.trajectory_ate`). Errors are in the layout's
    unit (mm for SCARED).

    With ``out_dir``, writes ``<sequence>_pred.tum`` (the chained predictions, network
    scale) and ``<sequence>_gt.tum`` (ground truth), both relative to the sequence's first
    camera (``/`` in the sequence name becomes ``_``); ``evo_ape tum <gt> <pred> --align
    --correct_scale`` on them prints ``trajectory_ate`` as its ``rmse``.

    Raises:
        ValueError: the layout has no ground-truth poses, the sequence has fewer than 3
            frames, or ``protocol`` is unknown.
    """
    n = layout.num_frames(sequence)
    if n < 3:
        raise ValueError(f"evaluate_pose: sequence '{sequence}' has {n} frames; at least 3 are needed.")
    gt_poses = torch.from_numpy(_gt_poses(layout, sequence))
    frames = range(n - 1)
    if progress:
        from tqdm.auto import tqdm

        frames = tqdm(frames, desc=f"pose {sequence}", unit="pair", leave=False)
    previous = layout.image(sequence, 0)
    rel = []
    for f in frames:
        current = layout.image(sequence, f + 1)
        rel.append(np.asarray(pose_fn(previous, current), dtype=np.float64))
        previous = current
    pred_rel = torch.from_numpy(np.stack(rel))
    ate_mean, ate_std = snippet_ate(gt_poses, pred_rel, snippet, protocol)
    re_mean, re_std = rotation_error(gt_poses, pred_rel, snippet, protocol)
    pred_poses = accumulate_poses(pred_rel)
    gt_local = accumulate_poses(relative_poses(gt_poses))
    report = PoseReport(
        sequence, ate_mean, ate_std, re_mean, re_std, n,
        trajectory_ate=trajectory_ate(gt_local, pred_poses), protocol=protocol,
    )
    if out_dir is not None:
        out = Path(out_dir)
        stem = sequence.replace("/", "_")
        stamps = np.arange(n, dtype=np.float64)
        report.paths["pred"] = write_tum(out / f"{stem}_pred.tum", stamps, pred_poses)
        report.paths["gt"] = write_tum(out / f"{stem}_gt.tum", stamps, gt_local)
    return report
