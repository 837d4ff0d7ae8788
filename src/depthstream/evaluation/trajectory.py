"""Trajectory metrics (paper Tables 4 and 7) and TUM trajectory files.

Pose evaluation follows the code the paper compares against, AF-SfMLearner's
``evaluate_pose.py`` (itself monodepth2's / SfMLearner's); :data:`POSE_PROTOCOLS` names it
and the one departure offered:

* ``"af_sfmlearner"`` (default) — *snippet ATE / RE* exactly as AF-SfMLearner computes
  them. Its relative poses are ``pose[k+1] @ inv(pose[k])`` of SCARED's world-to-camera
  ``camera-pose`` (``export_gt_pose.py``), i.e. ``T_(k+1)_k``, the pose of frame ``k`` in
  frame ``k+1`` (monodepth2's KITTI ground truth ``inv(inv(G_(k-1)) G_k)`` is the same
  quantity), and the predictions are the same quantity (AF-SfMLearner's motion module is
  trained as ``T_source_target`` on the input ``(source, target)`` and fed
  ``(frame k+1, frame k)``). Its ground truth is stored in float32; we keep float64
  (a ~1e-7 relative difference, far below the printed digits). Each snippet chains them
  from the identity by right multiplication, ``C_(j+1) = C_j · T_(j+1)_j`` (``dump_xyz`` /
  ``dump_r``, SfMLearner's ``cam_to_world @ T``). This product is *not* the snippet's
  camera trajectory (the factors are in the wrong order for that); it is the reference's
  definition, kept so that numbers can be put beside AF-SfMLearner's.
* ``"first_camera_frame"`` — the same snippets, but chaining ``T_k_(k+1)`` (the pose of
  frame ``k+1`` in frame ``k``), so ``C_j = T_0_j`` is the snippet's true trajectory in its
  first camera's frame. Chained over a snippet the two protocols give different numbers for
  the same predictions (the rotations of the two products differ), so numbers from this
  one must not be put beside the paper's.

In both, the sequence of ``F`` frames is cut into overlapping snippets of ``snippet = 5``
frames, one starting at every frame ``i = 0 … F-3`` (AF-SfMLearner's loop
``for i in range(num_frames - 1)`` over its ``F-1`` relative poses: the last snippets are
shorter, down to 3 frames); the trajectory error is SfMLearner's ``compute_ate`` (align the
first positions, fit one least-squares scale, report ``sqrt(Σ‖s·p̂ - p‖²) / N``: the square
root of the *sum* divided by N, as in the reference code, not a root-mean-square); the
rotation error is AF-SfMLearner's ``compute_re`` (the mean over the snippet's frames of the
angle of ``R_a R_b⁻¹``); both are reported as mean and population std over the snippets.

The whole-trajectory ATE (:func:`trajectory_ate`) is the second, separately named number:
the predicted relative poses chained into one camera-to-world trajectory, aligned to the
ground truth by Umeyama's similarity transform (rotation, translation and scale) and
scored as the root-mean-square position error — evo's ``evo_ape tum gt.tum pred.tum
--align --correct_scale`` (translation part, ``rmse``).

Relative-pose convention of the inputs (depthstream's ``T_a_b`` maps frame-``b`` points
into frame ``a``): callers pass ``rel[i] = T_i_(i+1)``, the pose of camera ``i+1`` in camera
``i`` (what :meth:`depthstream.inference.pose.PosePredictor.relative_pose` returns);
:func:`accumulate_poses` turns them into camera-to-world poses
``T_world_(i+1) = T_world_i · rel[i]``. The AF protocol inverts them itself.

TUM RGB-D files hold one camera-to-world pose per line, ``timestamp tx ty tz qx qy qz qw``
(``#`` starts a comment). Quaternions come from kornia, whose order is ``(w, x, y, z)``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch
from kornia.geometry.conversions import quaternion_to_rotation_matrix, rotation_matrix_to_quaternion
from torch import Tensor

from depthstream.data.formats.base import DataFormatError
from depthstream.geometry.pose import make_transform, relative_pose

_DTYPE = torch.float64


def _poses(x, name: str) -> Tensor:
    """``(N, 4, 4)`` float64 tensor from a tensor / array, with a clear error on bad shapes."""
    t = torch.as_tensor(np.asarray(x) if not isinstance(x, Tensor) else x).to(_DTYPE)
    if t.dim() != 3 or t.shape[-2:] != (4, 4):
        raise ValueError(f"{name} must be (N, 4, 4) homogeneous poses, got {tuple(t.shape)}")
    return t


def relative_poses(poses) -> Tensor:
    """Consecutive relative poses ``rel[i] = T_i_(i+1) = T_world_i⁻¹ · T_world_(i+1)``.

    Inverse of :func:`accumulate_poses` (up to the first pose).

    Args:
        poses: ``(F, 4, 4)`` camera-to-world poses ``T_world_cam``.

    Returns:
        ``(F-1, 4, 4)`` float64 relative poses.
    """
    p = _poses(poses, "poses")
    return relative_pose(p[1:], p[:-1])


def accumulate_poses(rel_poses, start=None) -> Tensor:
    """Chain relative poses into absolute ones: ``T_world_(i+1) = T_world_i · rel[i]``.

    SfMLearner's ``dump_xyz`` / AF-SfMLearner's ``dump_r`` accumulation, keeping the whole
    pose (``C_0 = start``, ``C_(j+1) = C_j · rel[j]``).

    Args:
        rel_poses: ``(F-1, 4, 4)`` relative poses ``T_i_(i+1)``.
        start: optional ``(4, 4)`` pose of the first camera (default identity).

    Returns:
        ``(F, 4, 4)`` float64 camera-to-world poses, the first one ``start``.
    """
    rel = _poses(rel_poses, "rel_poses")
    current = torch.eye(4, dtype=_DTYPE) if start is None else torch.as_tensor(start, dtype=_DTYPE)
    out = [current]
    for T in rel:
        current = current @ T
        out.append(current)
    return torch.stack(out)


def compute_ate(gt_xyz, pred_xyz) -> float:
    """SfMLearner's absolute trajectory error of one snippet (Table 4 "Trajectory").

    Translates ``pred`` so the first positions coincide, fits the least-squares scale
    ``s = Σ gt·pred / Σ pred²`` and returns ``sqrt(Σ_i ‖s·pred_i - gt_i‖²) / N`` (the
    reference code's normalisation). A prediction that does not move gets ``s = 0``.

    Args:
        gt_xyz: ``(N, 3)`` ground-truth camera positions.
        pred_xyz: ``(N, 3)`` predicted camera positions (any scale).

    Returns:
        The error, in the units of ``gt_xyz``.
    """
    gt = torch.as_tensor(np.asarray(gt_xyz) if not isinstance(gt_xyz, Tensor) else gt_xyz).to(
        _DTYPE
    )
    pred = torch.as_tensor(
        np.asarray(pred_xyz) if not isinstance(pred_xyz, Tensor) else pred_xyz
    ).to(_DTYPE)
    if gt.shape != pred.shape or gt.dim() != 2 or gt.shape[1] != 3:
        raise ValueError(
            f"compute_ate: expected two (N, 3) arrays, got {tuple(gt.shape)} and {tuple(pred.shape)}"
        )
    pred = pred + (gt[0] - pred[0])
    denom = (pred**2).sum()
    scale = (gt * pred).sum() / denom if denom > 0 else torch.zeros((), dtype=_DTYPE)
    err = pred * scale - gt
    return float(torch.sqrt((err**2).sum()) / gt.shape[0])


def rotation_angle(R_a, R_b) -> Tensor:
    """Angle of the residual rotation ``R_a R_b⁻¹`` (radians, in ``[0, π]``).

    AF-SfMLearner's ``compute_re`` formula ``atan2(‖skew(R)‖, tr(R) - 1)``, stable at 0
    and π. Symmetric in its arguments and equal to the angle of ``R_aᵀ R_b``.

    Args:
        R_a: ``(N, 3, 3)`` rotations (or ``(N, 4, 4)`` poses; their rotation is used).
        R_b: ``(N, 3, 3)`` rotations (or poses).

    Returns:
        ``(N,)`` float64 angles.
    """
    A = torch.as_tensor(np.asarray(R_a) if not isinstance(R_a, Tensor) else R_a).to(_DTYPE)[
        ..., :3, :3
    ]
    B = torch.as_tensor(np.asarray(R_b) if not isinstance(R_b, Tensor) else R_b).to(_DTYPE)[
        ..., :3, :3
    ]
    R = A @ B.transpose(-1, -2)
    s = torch.stack(
        [R[..., 0, 1] - R[..., 1, 0], R[..., 1, 2] - R[..., 2, 1], R[..., 0, 2] - R[..., 2, 0]], -1
    )
    c = R.diagonal(dim1=-2, dim2=-1).sum(-1) - 1.0
    return torch.atan2(torch.linalg.norm(s, dim=-1), c)


#: the snippet protocols of :func:`snippet_errors` (see the module); the first is the default
POSE_PROTOCOLS = ("af_sfmlearner", "first_camera_frame")


def snippet_relative_poses(rel_poses, protocol: str = "af_sfmlearner") -> Tensor:
    """The relative poses a snippet protocol chains, from depthstream's ``T_i_(i+1)``.

    Args:
        rel_poses: ``(F-1, 4, 4)`` relative poses ``T_i_(i+1)`` (camera ``i+1`` in camera ``i``).
        protocol: ``"af_sfmlearner"`` returns their inverses ``T_(i+1)_i`` (AF-SfMLearner's
            ``pose[k+1] @ inv(pose[k])``, ``export_gt_pose.py``); ``"first_camera_frame"``
            returns them unchanged.

    Returns:
        ``(F-1, 4, 4)`` float64.
    """
    rel = _poses(rel_poses, "rel_poses")
    if protocol == "af_sfmlearner":
        return torch.linalg.inv(rel)  # a general inverse, as AF-SfMLearner's pinv
    if protocol == "first_camera_frame":
        return rel
    raise ValueError(f"pose protocol must be one of {', '.join(POSE_PROTOCOLS)}, got {protocol!r}.")


def snippet_errors(
    gt_poses, pred_rel_poses, snippet: int = 5, protocol: str = "af_sfmlearner"
) -> tuple[Tensor, Tensor]:
    """Per-snippet trajectory and rotation errors (AF-SfMLearner ``evaluate_pose.py``).

    Args:
        gt_poses: ``(F, 4, 4)`` ground-truth camera-to-world poses.
        pred_rel_poses: ``(F-1, 4, 4)`` predicted relative poses ``T_i_(i+1)``.
        snippet: frames per snippet (5 in the paper, AF-SfMLearner's ``track_length``).
        protocol: one of :data:`POSE_PROTOCOLS` (see the module).

    Returns:
        ``(ate, re)``: ``(S,)`` float64 errors of the ``S = F-2`` snippets; ``ate`` from
        :func:`compute_ate`, ``re`` the mean :func:`rotation_angle` over the snippet's
        frames (radians; the first frame, identity in both, counts with error 0).
    """
    gt_rel = relative_poses(gt_poses)
    pred_rel = _poses(pred_rel_poses, "pred_rel_poses")
    if pred_rel.shape[0] != gt_rel.shape[0]:
        raise ValueError(
            f"pred_rel_poses must hold F-1 = {gt_rel.shape[0]} relative poses for {gt_rel.shape[0] + 1} "
            f"ground-truth poses, got {pred_rel.shape[0]}"
        )
    if snippet < 2:
        raise ValueError(f"snippet must be at least 2 frames, got {snippet}")
    n_rel = gt_rel.shape[0]
    if n_rel < 2:
        raise ValueError(f"trajectory evaluation needs at least 3 frames, got {n_rel + 1}")
    gt_rel = snippet_relative_poses(gt_rel, protocol)
    pred_rel = snippet_relative_poses(pred_rel, protocol)
    ates, res = [], []
    for i in range(n_rel - 1):
        gt_local = accumulate_poses(gt_rel[i : i + snippet - 1])
        pred_local = accumulate_poses(pred_rel[i : i + snippet - 1])
        ates.append(compute_ate(gt_local[:, :3, 3], pred_local[:, :3, 3]))
        res.append(float(rotation_angle(pred_local, gt_local).mean()))
    return torch.tensor(ates, dtype=_DTYPE), torch.tensor(res, dtype=_DTYPE)


def snippet_ate(
    gt_poses, pred_rel_poses, snippet: int = 5, protocol: str = "af_sfmlearner"
) -> tuple[float, float]:
    """Mean and population std of the snippet ATE (Table 4 "Trajectory Error / Std").

    See :func:`snippet_errors` for the arguments and the snippet protocol.
    """
    ate, _ = snippet_errors(gt_poses, pred_rel_poses, snippet, protocol)
    return float(ate.mean()), float(ate.std(correction=0))


def rotation_error(
    gt_poses, pred_rel_poses, snippet: int = 5, protocol: str = "af_sfmlearner"
) -> tuple[float, float]:
    """Mean and population std (radians) of the snippet rotation error, AF-SfMLearner's RE
    (Table 4 "Rotation Error / Std").

    See :func:`snippet_errors` for the arguments and the snippet protocol.
    """
    _, re = snippet_errors(gt_poses, pred_rel_poses, snippet, protocol)
    return float(re.mean()), float(re.std(correction=0))


def umeyama_alignment(
    source, target, with_scale: bool = True
) -> tuple[Tensor, Tensor, float]:
    """Least-squares similarity ``target ≈ s · R · source + t`` (Umeyama 1991, eqs. 34-43).

    The covariance's SVD with the reflection fix ``S = diag(1, 1, -1)`` when
    ``det(U) det(V) < 0``; scale ``s = tr(D S) / σ²_source`` (1 without ``with_scale``).
    The same estimator as evo's ``geometry.umeyama_alignment``; collinear points have many
    optimal rotations and one of them is returned (the aligned error is the same).

    Args:
        source: ``(N, 3)`` points to move (e.g. predicted positions).
        target: ``(N, 3)`` points to reach (e.g. ground-truth positions).
        with_scale: fit the scale too (monocular predictions).

    Returns:
        ``(R, t, s)``: ``(3, 3)`` and ``(3,)`` float64 tensors and the scale.
    """
    x = torch.as_tensor(np.asarray(source) if not isinstance(source, Tensor) else source).to(_DTYPE)
    y = torch.as_tensor(np.asarray(target) if not isinstance(target, Tensor) else target).to(_DTYPE)
    if x.shape != y.shape or x.dim() != 2 or x.shape[1] != 3 or x.shape[0] < 2:
        raise ValueError(
            f"umeyama_alignment: expected two (N >= 2, 3) arrays, got {tuple(x.shape)} and {tuple(y.shape)}"
        )
    mx, my = x.mean(0), y.mean(0)
    xc, yc = x - mx, y - my
    var_x = (xc**2).sum() / x.shape[0]
    cov = yc.T @ xc / x.shape[0]
    U, D, Vh = torch.linalg.svd(cov)
    S = torch.eye(3, dtype=_DTYPE)
    if torch.det(U) * torch.det(Vh) < 0:
        S[2, 2] = -1.0
    R = U @ S @ Vh
    s = float((D * S.diagonal()).sum() / var_x) if with_scale and var_x > 0 else 1.0
    return R, my - s * (R @ mx), s


def trajectory_ate(gt_poses, pred_poses, correct_scale: bool = True) -> float:
    """Whole-trajectory ATE: RMSE of the positions after Umeyama alignment.

    ``sqrt(mean_i ‖s R p̂_i + t - p_i‖²)`` with ``(R, t, s)`` from :func:`umeyama_alignment`
    of the predicted camera centres onto the ground truth's — evo's APE (translation part,
    ``rmse``) with ``align=True, correct_scale=True``.

    Args:
        gt_poses: ``(F, 4, 4)`` ground-truth camera-to-world poses.
        pred_poses: ``(F, 4, 4)`` predicted camera-to-world poses (any scale and world frame,
            e.g. :func:`accumulate_poses` of the predicted relative poses).
        correct_scale: fit the scale (``False``: a rigid alignment, SE(3)).

    Returns:
        The error, in the units of ``gt_poses``.
    """
    gt = _poses(gt_poses, "gt_poses")[:, :3, 3]
    pred = _poses(pred_poses, "pred_poses")[:, :3, 3]
    if gt.shape != pred.shape:
        raise ValueError(f"trajectory_ate: {gt.shape[0]} ground-truth poses for {pred.shape[0]} predictions")
    R, t, s = umeyama_alignment(pred, gt, with_scale=correct_scale)
    aligned = s * pred @ R.T + t
    return float(((aligned - gt) ** 2).sum(-1).mean().sqrt())


def write_tum(path: str | Path, timestamps, poses) -> Path:
    """Write camera-to-world poses as a TUM RGB-D trajectory file.

    One line per pose: ``timestamp tx ty tz qx qy qz qw`` (Hamilton quaternion, real part
    last as TUM wants; kornia returns ``(w, x, y, z)`` and is reordered here).

    Args:
        path: output file (parent folders are created).
        timestamps: ``(F,)`` times in seconds (or frame indices).
        poses: ``(F, 4, 4)`` ``T_world_cam``.

    Returns:
        The path written.
    """
    p = _poses(poses, "poses")
    ts = np.asarray(timestamps, dtype=np.float64).reshape(-1)
    if ts.shape[0] != p.shape[0]:
        raise ValueError(f"write_tum: {ts.shape[0]} timestamps for {p.shape[0]} poses")
    q = rotation_matrix_to_quaternion(p[:, :3, :3].contiguous())  # (F, 4) w, x, y, z
    q = torch.where(q[:, :1] < 0, -q, q)  # canonical sign, w >= 0
    rows = torch.cat([p[:, :3, 3], q[:, 1:], q[:, :1]], dim=1).numpy()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = ["# timestamp tx ty tz qx qy qz qw"]
    lines += [
        " ".join([f"{t:.9f}"] + [f"{v:.12g}" for v in row]) for t, row in zip(ts, rows, strict=True)
    ]
    path.write_text("\n".join(lines) + "\n")
    return path


def read_tum(path: str | Path) -> tuple[np.ndarray, Tensor]:
    """Read a TUM RGB-D trajectory file (``timestamp tx ty tz qx qy qz qw`` per line).

    Blank lines and lines starting with ``#`` are skipped; quaternions are normalised.

    Args:
        path: the file.

    Returns:
        ``(timestamps, poses)``: ``(F,)`` float64 array and ``(F, 4, 4)`` float64
        ``T_world_cam``.

    Raises:
        DataFormatError: the file is missing, or a line does not hold 8 numbers or holds a
            zero quaternion (the message names the file and line).
    """
    path = Path(path)
    if not path.is_file():
        raise DataFormatError(f"TUM trajectory file not found: {path}")
    rows = []
    for lineno, line in enumerate(path.read_text().splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        fields = line.replace(",", " ").split()
        try:
            values = [float(f) for f in fields]
        except ValueError:
            values = []
        if len(values) != 8 or not all(math.isfinite(v) for v in values):
            raise DataFormatError(
                f"{path}:{lineno}: expected 8 numbers 'timestamp tx ty tz qx qy qz qw', got {line!r}"
            )
        if math.hypot(*values[4:]) < 1e-12:
            raise DataFormatError(f"{path}:{lineno}: zero quaternion")
        rows.append(values)
    if not rows:
        raise DataFormatError(f"{path}: no poses in TUM trajectory file")
    data = torch.tensor(rows, dtype=_DTYPE)
    q_wxyz = torch.cat([data[:, 7:8], data[:, 4:7]], dim=1)
    R = quaternion_to_rotation_matrix(q_wxyz)
    return data[:, 0].numpy(), make_transform(R, data[:, 1:4])
