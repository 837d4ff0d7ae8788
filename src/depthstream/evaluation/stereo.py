"""Evaluation of stereo-trained networks: predicted disparity → metric depth with each image's calibration.

The atrous-convolution paper (section 4) evaluates on the 200 KITTI stereo 2015 images
"by converting both, the predicted disparities, as well as the sparse ground truth
disparities into depth space and capping depth to 80 meters", with Godard et al.'s flip
post-processing for its final models (Table 2), and on dense synthetic ground truth
(Virtual KITTI, section 4.6). Here:

* the network's left disparity ``d`` (a fraction of the image width, at the image's own
  resolution) becomes depth ``fx · B / (d · W)`` with the focal length ``fx`` and baseline
  ``B`` of *that* image's calibration (:func:`depthstream.geometry.depth.disparity_to_depth`;
  monodepth's ``width_to_focal[W] · 0.54 / (d · W)``);
* the ground truth is the layout's depth: for KITTI 2015, ``fx · B / disparity`` of
  ``disp_noc_0`` (Godard's ``load_gt_disp_kitti``) computed by
  :class:`~depthstream.data.formats.kitti_stereo2015.KittiStereo2015Layout`; for the VKITTI
  role the dense depth of a KITTI raw tree (``depth_source="dense"``, the synthetic trees);
* scoring is the one :func:`depthstream.evaluation.runner.evaluate_offline` (Eigen metrics,
  per-image means, the prediction clamped to ``(min_depth, max_depth)`` = ``(1e-3, 80)``),
  with ``crop="none"`` for these full-image benchmarks and, as monodepth's
  ``evaluate_kitti.py`` (``mask = gt_disp > 0``, then the clamp), every pixel with ground truth
  scored, also beyond 80 m (``gt_mask="positive"``): the paper's "capping depth to 80 meters"
  is that clamp. ``EvalConfig(gt_mask="range")`` is the named variant that drops GT outside
  the range (depthstream's default before).

KITTI 2015's own leaderboard metric is scored too (:func:`evaluate_kitti_stereo2015`, and
:func:`evaluate_stereo` on any layout with ``disparity_map``): **D1-all**, the percentage of
ground-truth pixels whose disparity error exceeds 3 px *and* 5 % of the true disparity, over
``disp_occ_0`` (all pixels) and ``disp_noc_0`` (non-occluded), pixel-weighted over the
dataset as the devkit's ``evaluate_scene_flow.cpp`` accumulates it, beside the end-point
error (EPE, mean ``|d_gt - d|`` in pixels). The predicted disparity is the network's width
fraction at the image's resolution times the width (monodepth's ``width * cv2.resize(...)``).
KITTI scores full images, so no crop here (:data:`STEREO_EVAL`, and ``depthstream evaluate``'s
default for ``--format kitti_stereo2015``).

``evaluate_offline`` hands its ``predict`` only the image, so the layout is wrapped in a
thin view that remembers which entry's image was read last (:class:`_EntryCalibration`);
the prediction then uses that entry's intrinsics and stereo rig.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from depthstream.config import EvalConfig
from depthstream.data.formats.base import DataFormatError, SequenceLayout, SplitEntry
from depthstream.evaluation.metrics import DisparityAccumulator, disparity_error_counts
from depthstream.evaluation.runner import EvaluationReport, FrameCallback, evaluate_offline
from depthstream.geometry.depth import disparity_to_depth
from depthstream.geometry.postprocess import post_process_disparity

#: The protocol of the stereo benchmarks (monodepth's ``evaluate_kitti.py``): every GT pixel,
#: the prediction clamped to 80 m, full image (no Garg crop), metric depth.
STEREO_EVAL = EvalConfig(min_depth=1e-3, max_depth=80.0, crop="none", median_scaling=False, gt_mask="positive")

DisparityFn = Callable[[np.ndarray], np.ndarray]


class _EntryCalibration:
    """A layout view that records ``(fx, baseline)`` of the image it returned last.

    Every other attribute is the wrapped layout's. ``fx`` is at the image's native
    resolution (``intrinsics[0, 0]``), ``baseline`` from ``layout.stereo(sequence)``.
    """

    def __init__(self, layout: SequenceLayout):
        self._layout = layout
        self.current: tuple[float, float] | None = None
        self.entry: tuple[str, int, str] | None = None

    def __getattr__(self, name: str) -> Any:
        return getattr(self._layout, name)

    def image(self, sequence: str, frame: int, side: str = "l") -> np.ndarray:
        rig = self._layout.stereo(sequence)
        if rig is None:
            raise DataFormatError(
                f"sequence '{sequence}' in '{self._layout.root}' has no stereo rig, so a predicted "
                "disparity cannot be turned into depth."
            )
        fx = float(self._layout.intrinsics(sequence, side)[0, 0])
        self.current = (fx, float(rig.baseline))
        self.entry = (sequence, frame, side)
        return self._layout.image(sequence, frame, side)


def flip_post_processed(predict_disparity: DisparityFn) -> DisparityFn:
    """Godard's flip post-processing around any ``image (H, W, 3) → disparity (H, W)`` function.

    Runs ``predict_disparity`` on the image and on its mirror and blends them with
    :func:`~depthstream.geometry.postprocess.post_process_disparity` (monodepth's
    ``post_process_disparity``; Godard et al. 2017, section 4).
    """

    def predict(image: np.ndarray) -> np.ndarray:
        d = torch.as_tensor(np.asarray(predict_disparity(image), dtype=np.float32))
        d_flip = torch.as_tensor(
            np.asarray(predict_disparity(np.ascontiguousarray(image[:, ::-1])), dtype=np.float32)
        )
        return post_process_disparity(d[None, None], d_flip[None, None])[0, 0].numpy()

    return predict


def _disparity_fn(predictor: Any, post_process: bool) -> DisparityFn:
    """``image → (H, W) disparity`` (fraction of the width) from a predictor or a function."""
    if hasattr(predictor, "predict_disparity"):
        return lambda image: predictor.predict_disparity(image, post_process=post_process)
    if not callable(predictor):
        raise ValueError(
            "predictor must be a stereo DepthPredictor or a function image -> disparity (fraction of the width)."
        )
    return flip_post_processed(predictor) if post_process else predictor


def evaluate_stereo(
    predictor: Any,
    layout: SequenceLayout,
    entries: list[SplitEntry],
    cfg: EvalConfig = STEREO_EVAL,
    post_process: bool | None = None,
    progress: bool = False,
    on_frame: FrameCallback | None = None,
) -> EvaluationReport:
    """Eigen metrics of a stereo network's depth on ``entries`` of any layout with a stereo rig.

    Args:
        predictor: a stereo :class:`~depthstream.inference.predictor.DepthPredictor` (its
            ``predict_disparity``), or a function ``(H, W, 3) uint8 → (H, W)`` left disparity
            as a fraction of the image width.
        layout, entries: the images and their ground-truth depth (``layout.depth``).
        cfg: depth range, crop and scaling (default :data:`STEREO_EVAL`).
        post_process: Godard's flip post-processing of every prediction; ``None``: the
            config's ``post_process`` field when it has one, else off.
        progress: show a progress bar.
        on_frame: called with every scored image, as :func:`~depthstream.evaluation.runner.evaluate_offline`
            calls it (the HTML report's worst frames).

    Returns:
        the runner's :class:`~depthstream.evaluation.runner.EvaluationReport`; on a layout with
        ``disparity_map`` (KITTI 2015) its ``extra`` holds ``d1_all_occ``, ``d1_all_noc`` (%),
        ``epe_occ``, ``epe_noc`` (px) and their pixel counts (module docstring).

    Raises:
        DataFormatError: an entry's sequence has no stereo rig.
    """
    if post_process is None:
        post_process = bool(getattr(cfg, "post_process", False))
    view = _EntryCalibration(layout)
    predict_disparity = _disparity_fn(predictor, post_process)
    d1 = {"occ": DisparityAccumulator(), "noc": DisparityAccumulator()} if hasattr(layout, "disparity_map") else {}

    def predict(image: np.ndarray) -> np.ndarray:
        fx, baseline = view.current  # set by view.image() for this entry
        disp = torch.as_tensor(np.asarray(predict_disparity(image), dtype=np.float32))
        if disp.shape != image.shape[:2]:
            raise ValueError(
                f"the disparity must have the image's size {image.shape[:2]}, got {tuple(disp.shape)}."
            )
        sequence, frame, side = view.entry
        if d1 and frame == 0 and side == "l":  # KITTI 2015 has disparity GT for frame 10, left
            for which, acc in d1.items():
                gt = layout.disparity_map(sequence, which)
                acc.add(disparity_error_counts(gt, disp.numpy() * image.shape[1]), sequence)
        return disparity_to_depth(disp, image.shape[1], fx, baseline).numpy()

    report = evaluate_offline(predict, view, entries, cfg, progress=progress, on_frame=on_frame)
    if d1 and all(acc.totals["pixels"] > 0 for acc in d1.values()):
        report.extra = {}
        for which, acc in d1.items():
            summary = acc.summary()
            report.extra[f"d1_all_{which}"] = summary["d1_all"]
            report.extra[f"epe_{which}"] = summary["epe"]
            report.extra[f"disparity_pixels_{which}"] = int(summary["pixels"])
    return report


def evaluate_kitti_stereo2015(
    predictor: Any,
    root: str | Path,
    cfg: EvalConfig = STEREO_EVAL,
    post_process: bool | None = None,
    disparity: str = "noc",
    split_dir: str | Path | None = None,
    progress: bool = False,
) -> EvaluationReport:
    """The paper's test: a stereo network on the KITTI stereo 2015 ``training`` images (Tables 1, 2, D.*).

    Args:
        predictor: as in :func:`evaluate_stereo`.
        root: the KITTI 2015 folder (holding ``training/``), e.g. ``<synth>/kitti_stereo2015``.
        cfg: protocol (default :data:`STEREO_EVAL`); ``cfg.split`` names the split (``test``:
            every image id, frame 10, unless ``<split_dir>/test_files.txt`` exists).
        post_process: Godard's flip post-processing (the paper's Table 2); ``None``: as
            :func:`evaluate_stereo`.
        disparity: ``"noc"`` (Godard's ``disp_noc_0``) or ``"occ"``.
        split_dir: folder of split files (default ``<root>/splits``).
    """
    from depthstream.data.formats import open_layout

    layout = open_layout("kitti_stereo2015", root, disparity=disparity, split_dir=split_dir)
    return evaluate_stereo(predictor, layout, layout.split(cfg.split), cfg, post_process, progress)


def evaluate_dense(
    predictor: Any,
    root: str | Path,
    cfg: EvalConfig = STEREO_EVAL,
    post_process: bool | None = None,
    split_dir: str | Path | None = None,
    progress: bool = False,
) -> EvaluationReport:
    """A stereo network against dense ground truth: the KITTI raw layout with ``depth_source="dense"``.

    The role Virtual KITTI plays in the paper (section 4.6: exact depth at every pixel, also at
    object boundaries); the synthetic driving trees of :func:`depthstream.data.synth.synthesize`
    hold dense depth in ``proj_depth``. ``cfg.split`` names the split file (default ``test``).
    """
    from depthstream.data.formats import open_layout

    layout = open_layout("kitti_raw", root, depth_source="dense", split_dir=split_dir)
    return evaluate_stereo(predictor, layout, layout.split(cfg.split), cfg, post_process, progress)
