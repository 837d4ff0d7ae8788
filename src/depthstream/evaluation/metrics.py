"""The standard depth-evaluation protocol: Eigen metrics, median scaling, depth caps, crops.

Follows monodepth2's ``evaluate_depth.py`` / ``compute_errors`` (Godard et al. 2019), which
itself follows Eigen et al. (2014) and Garg et al. (2016):

0. the prediction, at the network's resolution, is resized to the ground truth's:
   monodepth2 resizes the *disparity* (bilinear, ``cv2.resize``) and inverts it
   (:func:`resize_prediction`, ``mode="disparity"``; ``mode="depth"`` resizes depth);
1. ``mask = (gt > min_depth) & (gt < max_depth)`` [``& crop``] for the ``eigen`` split, or
   ``mask = gt > 0`` for ``eigen_benchmark`` (``gt_mask="positive"``: GT beyond ``max_depth``
   is kept and only the prediction is clamped);
2. with median scaling (monocular self-supervision, endoscopic paper eq. 14):
   ``ratio = median(gt[mask]) / median(pred[mask])``, ``pred *= ratio``;
3. clip the prediction to ``[min_depth, max_depth]`` (the recurrent paper's "we cap the
   maximum predictions to 80 m");
4. the seven metrics on the masked pixels::

       abs_rel  = mean(|gt - pred| / gt)
       sq_rel   = mean((gt - pred)² / gt)
       rmse     = sqrt(mean((gt - pred)²))
       rmse_log = sqrt(mean((log gt - log pred)²))
       a_k      = mean(max(gt / pred, pred / gt) < 1.25^k),  k = 1, 2, 3

Per-image metrics are averaged over images (not pixels), as the standard protocol does;
:class:`MetricsAccumulator` does that, per sequence too.

Written by hand with numpy: these are a dozen lines whose exact order (mask, scale, clip)
defines the benchmark, and no maintained library implements this protocol.
"""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

METRIC_NAMES: tuple[str, ...] = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")

# fractions (top, bottom, left, right) of the image height / width, as monodepth2
GARG_CROP: tuple[float, float, float, float] = (0.40810811, 0.99189189, 0.03594771, 0.96405229)
EIGEN_CROP: tuple[float, float, float, float] = (0.3324324, 0.91351351, 0.0359477, 0.96405229)
#: Which ground-truth pixels count: ``range`` = ``min_depth < gt < max_depth`` (monodepth2's
#: ``eigen`` split), ``positive`` = ``gt > 0`` (its ``eigen_benchmark`` split).
GT_MASKS: tuple[str, ...] = ("range", "positive")
#: How a prediction is resized to the ground truth: ``disparity`` (monodepth2) or ``depth``.
RESIZE_MODES: tuple[str, ...] = ("disparity", "depth")


class NoValidDepthError(ValueError):
    """An image has no ground-truth pixel inside the evaluation range (the runner skips it)."""


def _as_numpy(array: Any, name: str) -> np.ndarray:
    if hasattr(array, "detach"):
        array = array.detach().cpu().numpy()
    out = np.asarray(array, dtype=np.float64)
    if out.ndim == 3 and out.shape[0] == 1:
        out = out[0]
    if out.ndim != 2:
        raise ValueError(f"{name} must be one (H, W) depth map, got shape {tuple(out.shape)}.")
    return out


def _crop_mask(h: int, w: int, fractions: tuple[float, float, float, float]) -> np.ndarray:
    top, bottom, left, right = (
        np.array([fractions[0] * h, fractions[1] * h, fractions[2] * w, fractions[3] * w]).astype(np.int32)
    )
    mask = np.zeros((h, w), dtype=bool)
    mask[top:bottom, left:right] = True
    return mask


def garg_crop_mask(h: int, w: int) -> np.ndarray:
    """Garg et al. (2016) crop as monodepth2 applies it for the Eigen split.

    Rows ``int(0.40810811 h) : int(0.99189189 h)``, columns
    ``int(0.03594771 w) : int(0.96405229 w)`` (fractions truncated to int as ``astype(np.int32)``).

    Returns:
        ``(H, W)`` bool mask, True inside the crop.
    """
    return _crop_mask(h, w, GARG_CROP)


def eigen_crop_mask(h: int, w: int) -> np.ndarray:
    """Eigen et al. (2014) crop as in Godard et al.'s ``evaluate_kitti.py``.

    Rows ``int(0.3324324 h) : int(0.91351351 h)``, columns
    ``int(0.0359477 w) : int(0.96405229 w)``.

    Returns:
        ``(H, W)`` bool mask, True inside the crop.
    """
    return _crop_mask(h, w, EIGEN_CROP)


def _resolve_crop(crop: Any, h: int, w: int) -> np.ndarray | None:
    """The one place a crop is resolved: a name (``garg``, ``eigen``, ``none``/None) or an
    ``(h, w)`` mask → ``(h, w)`` bool mask, or None for no crop."""
    if crop is None or (isinstance(crop, str) and crop == "none"):
        return None
    if isinstance(crop, str):
        if crop == "garg":
            return garg_crop_mask(h, w)
        if crop == "eigen":
            return eigen_crop_mask(h, w)
        raise ValueError(f"crop must be 'garg', 'eigen', 'none', None or a bool mask, got {crop!r}.")
    mask = np.asarray(crop.detach().cpu().numpy() if hasattr(crop, "detach") else crop, dtype=bool)
    if mask.shape != (h, w):
        raise ValueError(f"crop mask has shape {mask.shape} but the depth maps are {(h, w)}.")
    return mask


def resize_prediction(pred: Any, shape: tuple[int, int], mode: str = "disparity") -> np.ndarray:
    """A predicted depth map resized to the ground truth's ``shape`` (bilinear, half-pixel centres).

    ``mode="disparity"`` is monodepth2's ``evaluate_depth.py``: the disparity ``1 / depth`` is
    resized with ``cv2.resize`` (``INTER_LINEAR``; here ``F.interpolate(align_corners=False)``,
    the same sampling) and inverted. ``mode="depth"`` resizes the depth itself.

    Args:
        pred: ``(h, w)`` positive predicted depth (numpy array or tensor).
        shape: ``(H, W)`` of the ground truth.

    Returns:
        ``(H, W)`` float32 depth; ``pred`` unchanged (as float32) when it already has ``shape``.
    """
    if mode not in RESIZE_MODES:
        raise ValueError(f"resize must be one of {', '.join(RESIZE_MODES)}, got {mode!r}.")
    x = torch.as_tensor(_as_numpy(pred, "pred"), dtype=torch.float32)
    if tuple(x.shape) == tuple(shape):
        return x.numpy()
    if mode == "disparity":
        x = 1.0 / x
    x = F.interpolate(x[None, None], size=tuple(int(s) for s in shape), mode="bilinear", align_corners=False)[0, 0]
    return (1.0 / x if mode == "disparity" else x).numpy()


def gt_valid_mask(gt: np.ndarray, min_depth: float, max_depth: float, gt_mask: str = "range") -> np.ndarray:
    """``(H, W)`` bool: the ground-truth pixels that are scored (see :data:`GT_MASKS`)."""
    if gt_mask not in GT_MASKS:
        raise ValueError(f"gt_mask must be one of {', '.join(GT_MASKS)}, got {gt_mask!r}.")
    with np.errstate(invalid="ignore"):
        if gt_mask == "positive":
            return np.isfinite(gt) & (gt > 0)
        return (gt > min_depth) & (gt < max_depth)


def compute_errors(gt: np.ndarray, pred: np.ndarray) -> dict[str, float]:
    """The seven Eigen metrics on matching 1-D arrays of valid pixels (monodepth2 ``compute_errors``).

    Args:
        gt: ``(N,)`` positive ground-truth depths.
        pred: ``(N,)`` positive predicted depths.

    Returns:
        ``{"abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3"}`` as floats.
    """
    thresh = np.maximum(gt / pred, pred / gt)
    return {
        "abs_rel": float(np.mean(np.abs(gt - pred) / gt)),
        "sq_rel": float(np.mean((gt - pred) ** 2 / gt)),
        "rmse": float(np.sqrt(np.mean((gt - pred) ** 2))),
        "rmse_log": float(np.sqrt(np.mean((np.log(gt) - np.log(pred)) ** 2))),
        "a1": float(np.mean(thresh < 1.25)),
        "a2": float(np.mean(thresh < 1.25**2)),
        "a3": float(np.mean(thresh < 1.25**3)),
    }


def compute_depth_metrics(
    pred: Any,
    gt: Any,
    min_depth: float = 1e-3,
    max_depth: float = 80.0,
    median_scaling: bool = False,
    crop: str | np.ndarray | None = None,
    gt_mask: str = "range",
) -> dict[str, float]:
    """Eigen depth metrics of ONE image, in monodepth2's order: mask by GT range, scale, clip.

    Args:
        pred: ``(H, W)`` (or ``(1, H, W)``) predicted depth, numpy array or tensor.
        gt: ground-truth depth of the same shape, 0 (or anything outside the range) = invalid.
            The caller resizes the prediction to the GT resolution first.
        min_depth: GT pixels must exceed this; predictions are clipped up to it.
        max_depth: GT pixels must be below this; predictions are clipped down to it (80 m cap).
        median_scaling: rescale the prediction by ``median(gt) / median(pred)`` over the valid
            pixels before clipping (monodepth2; endoscopic paper eq. 14).
        crop: ``"garg"``, ``"eigen"``, ``"none"``/None, or an ``(H, W)`` bool mask.
        gt_mask: ``"range"`` (``min_depth < gt < max_depth``, monodepth2's ``eigen``) or
            ``"positive"`` (``gt > 0``, its ``eigen_benchmark``: far GT kept, prediction clamped).

    Returns:
        ``abs_rel, sq_rel, rmse, rmse_log, a1, a2, a3`` and ``valid_pixels`` as floats, plus
        ``scale_ratio`` when ``median_scaling``.

    Raises:
        NoValidDepthError: (a ValueError) no GT pixel is valid; the runner skips the image and
            counts it (chosen over returning None so a silent skip cannot happen by accident).
        ValueError: shapes differ, or the prediction is not finite on the valid pixels.
    """
    pred_np = _as_numpy(pred, "pred")
    gt_np = _as_numpy(gt, "gt")
    if pred_np.shape != gt_np.shape:
        raise ValueError(
            f"prediction shape {pred_np.shape} differs from ground truth {gt_np.shape}; "
            "resize the prediction to the ground-truth resolution first."
        )
    h, w = gt_np.shape
    mask = gt_valid_mask(gt_np, min_depth, max_depth, gt_mask)
    crop_mask = _resolve_crop(crop, h, w)
    if crop_mask is not None:
        mask &= crop_mask
    if not mask.any():
        raise NoValidDepthError(
            f"no ground-truth pixel is valid ({gt_mask} mask, ({min_depth}, {max_depth})) inside the crop; "
            "this image cannot be evaluated."
        )
    gt_v = gt_np[mask]
    pred_v = pred_np[mask].copy()
    if not np.all(np.isfinite(pred_v)):
        raise ValueError("the predicted depth is not finite on some valid pixels.")
    out: dict[str, float] = {}
    if median_scaling:
        med_pred = float(np.median(pred_v))
        if med_pred <= 0:
            raise ValueError("median scaling needs a positive median predicted depth.")
        ratio = float(np.median(gt_v)) / med_pred
        pred_v *= ratio
        out["scale_ratio"] = ratio
    pred_v = np.clip(pred_v, min_depth, max_depth)
    metrics = compute_errors(gt_v, pred_v)
    metrics["valid_pixels"] = float(mask.sum())
    metrics.update(out)
    return metrics


class MetricsAccumulator:
    """Averages per-image metrics over images, overall and per sequence; collects scale ratios.

    The standard KITTI protocol (Eigen; monodepth2) averages the per-image metrics, so every
    image counts once however many valid pixels it has.
    """

    def __init__(self) -> None:
        self._rows: list[tuple[str, dict[str, float]]] = []
        self.skipped: dict[str, int] = defaultdict(int)

    def add(self, metrics: dict[str, float], sequence: str = "") -> None:
        """Record one image's metrics (a :func:`compute_depth_metrics` result) under ``sequence``."""
        missing = [k for k in METRIC_NAMES if k not in metrics]
        if missing:
            raise ValueError(f"metrics dict lacks {', '.join(missing)}.")
        self._rows.append((sequence, dict(metrics)))

    def skip(self, sequence: str = "") -> None:
        """Count an image that could not be evaluated (no valid ground truth)."""
        self.skipped[sequence] += 1

    def __len__(self) -> int:
        return len(self._rows)

    @staticmethod
    def _mean(rows: list[dict[str, float]]) -> dict[str, float]:
        out = {k: float(np.mean([r[k] for r in rows])) for k in METRIC_NAMES}
        out["count"] = float(len(rows))
        return out

    def mean(self) -> dict[str, float]:
        """Mean of each metric over all images, plus ``count`` (number of images)."""
        if not self._rows:
            raise ValueError("no image was evaluated; there is nothing to average.")
        return self._mean([m for _, m in self._rows])

    def per_sequence(self) -> dict[str, dict[str, float]]:
        """``{sequence: mean metrics over its images}``, sequences sorted by name."""
        groups: dict[str, list[dict[str, float]]] = defaultdict(list)
        for seq, m in self._rows:
            groups[seq].append(m)
        return {seq: self._mean(groups[seq]) for seq in sorted(groups)}

    def scale_ratios(self) -> np.ndarray:
        """All recorded median-scaling ratios, ``(N,)``."""
        return np.array([m["scale_ratio"] for _, m in self._rows if "scale_ratio" in m], dtype=np.float64)

    def scale_ratio_stats(self) -> dict[str, float] | None:
        """``{"median": med, "std": std(ratios / med)}`` as monodepth2 prints them, or None."""
        ratios = self.scale_ratios()
        if ratios.size == 0:
            return None
        med = float(np.median(ratios))
        return {"median": med, "std": float(np.std(ratios / med))}

    def summary(self) -> dict[str, Any]:
        """Everything as plain JSON-able dicts: ``all``, ``sequences``, ``scale_ratio``, ``skipped``."""
        return {
            "all": self.mean(),
            "sequences": self.per_sequence(),
            "scale_ratio": self.scale_ratio_stats(),
            "skipped": int(sum(self.skipped.values())),
        }

    def to_json(self, path: str | Path) -> Path:
        """Write :meth:`summary` as indented JSON to ``path`` and return the path."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.summary(), indent=2))
        return path

    def to_markdown(self) -> str:
        """A markdown table ``| sequence | abs_rel | sq_rel | rmse | rmse_log | a1 | a2 | a3 |``.

        First row ``all`` (mean over all images), then one row per sequence; values with 3
        decimals as monodepth2 prints them. With scale ratios, monodepth2's line
        `` Scaling ratios | med: {:0.3f} | std: {:0.3f}`` follows after a blank line.
        """
        header = "| sequence | " + " | ".join(METRIC_NAMES) + " |"
        rule = "|---|" + "---:|" * len(METRIC_NAMES)

        def row(name: str, m: dict[str, float]) -> str:
            return f"| {name} | " + " | ".join(f"{m[k]:.3f}" for k in METRIC_NAMES) + " |"

        lines = [header, rule, row("all", self.mean())]
        lines += [row(seq or "(unnamed)", m) for seq, m in self.per_sequence().items()]
        stats = self.scale_ratio_stats()
        text = "\n".join(lines) + "\n"
        if stats is not None:
            text += f"\n Scaling ratios | med: {stats['median']:0.3f} | std: {stats['std']:0.3f}\n"
        return text


#: KITTI 2015 devkit thresholds (``evaluate_scene_flow.cpp``: ``ABS_THRESH``, ``REL_THRESH``).
D1_ABS_THRESHOLD = 3.0
D1_REL_THRESHOLD = 0.05


def disparity_error_counts(
    gt_disp: Any, pred_disp: Any, abs_threshold: float = D1_ABS_THRESHOLD, rel_threshold: float = D1_REL_THRESHOLD
) -> dict[str, float]:
    """Outlier and error sums of one disparity map, as the KITTI 2015 devkit counts them.

    A pixel is scored where ``gt_disp > 0``; it is an outlier (``D1``) when
    ``|gt - pred| > abs_threshold`` **and** ``|gt - pred| / |gt| > rel_threshold`` (3 px and 5 %,
    ``disparityErrorsOutlier``).

    Args:
        gt_disp: ``(H, W)`` ground-truth disparity in pixels, 0 = invalid.
        pred_disp: ``(H, W)`` predicted disparity in pixels at the same resolution.

    Returns:
        ``{"outliers", "pixels", "abs_error"}``: outlier count, scored pixels and the sum of
        ``|gt - pred|`` over them (for the end-point error).
    """
    gt = _as_numpy(gt_disp, "gt_disp")
    pred = _as_numpy(pred_disp, "pred_disp")
    if gt.shape != pred.shape:
        raise ValueError(f"disparity shapes differ: ground truth {gt.shape}, prediction {pred.shape}.")
    valid = gt > 0
    error = np.abs(gt[valid] - pred[valid])
    outlier = (error > abs_threshold) & (error / np.abs(gt[valid]) > rel_threshold)
    return {"outliers": float(outlier.sum()), "pixels": float(valid.sum()), "abs_error": float(error.sum())}


class DisparityAccumulator:
    """D1-all and EPE over a dataset, pixel-weighted as the KITTI 2015 devkit accumulates them.

    The devkit sums outliers and scored pixels over all images and divides once
    (``errors_disp_occ_0[j] += ...``, then ``errors[8] / errors[9]`` for "all"), so D1-all is
    the share of all scored pixels of the dataset, not a mean of per-image shares; the EPE
    here is accumulated the same way (mean ``|gt - pred|`` over all scored pixels).
    """

    def __init__(self) -> None:
        self.totals: dict[str, float] = {"outliers": 0.0, "pixels": 0.0, "abs_error": 0.0}
        self.per_image: dict[str, dict[str, float]] = {}

    def add(self, counts: dict[str, float], name: str = "") -> None:
        """Add one image's :func:`disparity_error_counts` under ``name``."""
        for key in self.totals:
            self.totals[key] += counts[key]
        if name:
            self.per_image[name] = dict(counts)

    @staticmethod
    def _rates(counts: dict[str, float]) -> dict[str, float]:
        pixels = max(counts["pixels"], 1.0)
        return {"d1_all": 100.0 * counts["outliers"] / pixels, "epe": counts["abs_error"] / pixels}

    def summary(self) -> dict[str, float]:
        """``{"d1_all": % of outliers, "epe": px, "pixels": scored pixels}`` over the dataset."""
        if self.totals["pixels"] <= 0:
            raise ValueError("no ground-truth disparity pixel was scored.")
        return {**self._rates(self.totals), "pixels": self.totals["pixels"]}
