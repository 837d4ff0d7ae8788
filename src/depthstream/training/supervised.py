"""The supervised objective: depth regression against ground truth (LiDAR or dense).

The recurrent-attention paper's baseline: masked L1 (or berHu / L2) on valid ground truth
plus 0.001 × edge-aware smoothness of mean-normalised inverse depth (eq. 2). Clip batches
(``(B, T, 3, H, W)``, for recurrent models) are run frame by frame carrying the state and
scored on every frame.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor, nn

from depthstream.config import EvalConfig, ExperimentConfig
from depthstream.data import sample as keys
from depthstream.geometry.depth import disp_to_depth
from depthstream.losses.supervised import supervised_depth_loss
from depthstream.models.sequence import clip_maps_batched, forward_clip


def forward_frames(model: nn.Module, images: Tensor) -> dict[str, Any]:
    """Run ``model`` on ``(B, 3, H, W)`` frames, or on ``(B, T, 3, H, W)`` clips frame by frame
    carrying the recurrent state; clip outputs are flattened to ``B·T`` in the order of
    :func:`flatten_clip`. A ``DepthNet`` runs its encoder and decoder over the clip's ``B·T``
    frames at once (:func:`depthstream.models.sequence.clip_maps_batched`: batch norm over
    every frame of the batch, as for the per-frame baseline); a wrapped one (DDP) frame by
    frame through its wrapper (:func:`depthstream.models.sequence.forward_clip`)."""
    if images.dim() == 4:
        return model(images)
    if all(hasattr(model, part) for part in ("encoder", "bottleneck", "decoder", "depth_from_disp")):
        disp, states = clip_maps_batched(model, images)
        return {"disp": disp, "depth": model.depth_from_disp(disp[0]), "state": states[-1]}
    depths, per_step, state = forward_clip(model, images)
    disp = [torch.stack([o["disp"][s] for o in per_step], dim=1).flatten(0, 1) for s in range(len(per_step[0]["disp"]))]
    return {"disp": disp, "depth": depths.flatten(0, 1), "state": state}


def flatten_clip(x: Tensor) -> Tensor:
    """``(B, T, ...)`` → ``(B·T, ...)``; frames pass through unchanged."""
    return x.flatten(0, 1)


class SupervisedObjective:
    """Masked depth loss + edge-aware smoothness over every decoder scale."""

    def __init__(self, cfg: ExperimentConfig):
        self.loss_name = cfg.objective.depth_loss
        self.smoothness_weight = cfg.objective.smoothness_weight
        self.min_depth = cfg.model.min_depth
        self.max_depth = cfg.model.max_depth

    def __call__(self, model: nn.Module, batch: dict[str, Any]) -> tuple[dict[str, Tensor], dict[str, Any]]:
        images = batch[keys.IMAGE]
        outputs = forward_frames(model, images)
        gt = batch[keys.DEPTH]
        if images.dim() == 5:
            images, gt = flatten_clip(images), flatten_clip(gt)
        depths = [disp_to_depth(d[:, :1], self.min_depth, self.max_depth)[1] for d in outputs["disp"]]
        losses = supervised_depth_loss(
            depths, gt, images, loss=self.loss_name, smoothness_weight=self.smoothness_weight
        )
        return losses, {"depth": depths[0], "image": images, "gt": gt}


def depth_panel(batch: dict[str, Any], outputs: dict[str, Any]) -> Tensor:
    """TensorBoard panel (input / prediction / GT / error) of the first sample."""
    from depthstream.viz import tensorboard_panel

    gt = outputs.get("gt")
    return torch.as_tensor(
        tensorboard_panel(
            outputs["image"][0].detach().float().cpu(),
            outputs["depth"][0, 0].detach().float().cpu(),
            None if gt is None else gt[0, 0].detach().float().cpu(),
        )
    )


def _depth_metrics(outputs: dict[str, Any], eval_cfg: EvalConfig, acc: Any) -> None:
    """Add each sample's Eigen metrics (no crop, training-resolution GT) to ``acc``."""
    from depthstream.evaluation import compute_depth_metrics

    for pred, gt in zip(outputs["depth"][:, 0], outputs["gt"][:, 0]):
        valid = (gt > eval_cfg.min_depth) & (gt < eval_cfg.max_depth)
        if int(valid.sum()) == 0:
            continue
        metrics = compute_depth_metrics(
            pred.float().cpu().numpy(), gt.float().cpu().numpy(),
            min_depth=eval_cfg.min_depth, max_depth=eval_cfg.max_depth, median_scaling=eval_cfg.median_scaling,
        )
        acc.add(metrics, "val")


def _ncc(batch: dict[str, Any], outputs: dict[str, Any]) -> Tensor:
    """Per-sample NCC (eq. 13, the evaluation's window) of the target and the frame
    synthesised from the first context frame (``outputs["warped"]``) over its valid pixels."""
    from depthstream.evaluation.endoscopy import NCC_WINDOW
    from depthstream.evaluation.ncc import ncc

    target = batch.get(keys.IMAGE_RAW, batch[keys.IMAGE]).float()
    return ncc(target, outputs["warped"].float(), outputs["warped_valid"], window=NCC_WINDOW)


def make_validator(objective, eval_cfg: EvalConfig, score: str = "abs_rel"):
    """A ``validate(model, loader)`` for :func:`depthstream.training.trainer.fit`.

    Over the validation set, from one forward of ``objective`` per batch: the mean
    objective ``loss``; where the batch has ground truth, the Eigen metrics ``abs_rel``,
    ``rmse``, ``a1`` (training-resolution GT, no crop, median scaling as configured); the
    objective's own per-sample terms (``objective.validation_terms(batch, outputs)``, e.g.
    the photometric reprojection error ``photometric``), averaged over samples; and, where
    the outputs hold a frame synthesised from a context frame (the monocular objectives),
    its NCC with the target (eq. 13, ``ncc``, higher is better).

    Args:
        objective: the training objective.
        eval_cfg: depth bounds and median scaling of the metrics.
        score: the metric that picks ``best.pt`` (lower is better); stored as ``validate.score``.
    """
    from depthstream.evaluation import MetricsAccumulator

    terms_of = getattr(objective, "validation_terms", None)

    def validate(model: nn.Module, loader) -> dict[str, float]:
        from depthstream.training.trainer import move_to_device

        device = next(model.parameters()).device
        acc = MetricsAccumulator()
        loss_sum, batches, samples = 0.0, 0, 0
        sums: dict[str, float] = {}
        for batch in loader:
            batch = move_to_device(batch, device)
            losses, outputs = objective(model, batch)
            loss_sum += float(losses["loss"])
            batches += 1
            terms = dict(terms_of(batch, outputs)) if terms_of is not None else {}
            if outputs.get("warped") is not None:
                terms["ncc"] = _ncc(batch, outputs)
            for name, values in terms.items():
                sums[name] = sums.get(name, 0.0) + float(values.float().sum())
            samples += int(outputs["depth"].shape[0])
            if outputs.get("gt") is not None:
                _depth_metrics(outputs, eval_cfg, acc)
        result = {"loss": loss_sum / max(batches, 1)}
        result.update({k: v / max(samples, 1) for k, v in sums.items()})
        if len(acc) > 0:  # some validation frame had ground truth
            result.update({k: float(v) for k, v in acc.mean().items() if k in ("abs_rel", "rmse", "a1")})
        return result

    validate.score = score
    return validate
