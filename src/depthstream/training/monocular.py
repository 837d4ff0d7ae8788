"""Self-supervised monocular objectives: monodepth2's and the endoscopic paper's two-stage one.

Both are ``nn.Module`` objectives (``objective(model, batch) -> (losses, outputs)``) that
own the networks besides the depth net; :func:`depthstream.training.trainer.fit` trains
their parameters with the depth net and saves them under ``checkpoint["objective"]``.

* :class:`MonocularObjective` — Godard et al. 2019: a :class:`~depthstream.models.pose.PoseNet`
  per context frame and :func:`~depthstream.losses.monocular.monodepth2_loss`.
* :class:`EndoscopicObjective` — Zhang et al. 2023 after AF-SfMLearner (Shao et al. 2022):
  motion (``PoseNet``), appearance (:class:`~depthstream.models.appearance.AppearanceNet`) and
  correspondence (:class:`~depthstream.models.flow.CorrespondenceNet`) modules and the
  paper's two-stage step (section "Training parameter"): stage 1 trains the
  correspondence module alone (:func:`~depthstream.losses.monocular.correspondence_loss`,
  with its own Adam optimiser), stage 2 the depth, motion and appearance modules
  (:func:`~depthstream.losses.monocular.endoscopic_loss`, eqs. 7–12).

Images: the networks see the (colour-jittered) ``image`` / ``context``; the losses compare
the un-jittered ``image_raw`` / ``context_raw`` when the batch has them (monodepth2 and
AF-SfMLearner: ``color_aug`` in, ``color`` in the loss).

Pose-pair conventions (:func:`pose_source_target`), one per cited source:

* ``"time"`` (monodepth2): the pose net always sees the earlier frame first and predicts
  ``T_later_earlier``; for a context frame before the target it sees ``(context, target)``
  and the result is inverted, after the target ``(target, context)``, as is.
* ``"pairs"`` (AF-SfMLearner): the net sees ``(context, target)`` for every context frame
  and its transform is ``T_source_target`` directly.

Output scale of the pose decoder (:data:`POSE_OUTPUT_SCALE`): monodepth2's 0.01.

Both objectives use monodepth2's ``"time"`` order and 0.01 scale. AF-SfMLearner's ``"pairs"``
and 0.001 (:data:`AF_SFMLEARNER_POSE`) made the endoscopic objective learn no depth on the
renderer's data (issue 17), for two reasons found by overfitting one sequence:

* with ``"pairs"`` a freshly initialised pose net gives ``(t−1, t)`` and ``(t+1, t)`` nearly
  the same output, but their true motions are opposite; the loss averages the two sources
  (no per-pixel minimum in eq. 7), so one of the two stays reversed (cosine −0.99 to the
  truth after 75 steps) and the depth compromises between them (median-scaled abs_rel no
  better than a constant depth). With ``"time"`` both pairs are ``T_later_earlier``, equal at the start as the
  true motions are (cosine +0.98 after 25 steps);
* with 0.001 the initial translation is ~40× too small for the initial depth (σ = 0.5, i.e.
  twice ``min_depth``): the photometric gradient drives the depth to its lower bound, where
  the sigmoid saturates (a flat ``min_depth`` map that no gradient leaves).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import torch
from torch import Tensor, nn

from depthstream.config import ConfigError, ExperimentConfig
from depthstream.data import sample as keys
from depthstream.geometry import warp_by_depth_pose
from depthstream.geometry.brightness import calibrate_brightness
from depthstream.geometry.flow import occlusion_mask, register, upsample_flow
from depthstream.losses.monocular import (
    correspondence_loss,
    endoscopic_loss,
    min_reprojection,
    monodepth2_loss,
    warp_sources,
)
from depthstream.losses.photometric import photometric_error
from depthstream.models.appearance import AppearanceNet
from depthstream.models.flow import CorrespondenceNet
from depthstream.models.pose import POSE_ORDER, _pair_module, build_pose_net, pose_source_target
from depthstream.training.trainer import (
    Stage,
    build_optimizer,
    lr_factor,
    run_stage,
    set_stage_epoch,
)

#: flow levels of the correspondence module (AF-SfMLearner trains every decoder level of its
#: position net); fixed, so the Table 5 ablations (depth levels) leave it unchanged
CORRESPONDENCE_SCALES = 5


def _context_offsets(cfg: ExperimentConfig) -> list[int]:
    offsets = [int(o) for o in cfg.data.frame_offsets if o != 0]
    if not offsets or 0 not in cfg.data.frame_offsets:
        raise ConfigError(
            "config field 'data.frame_offsets' must hold the target 0 and at least one context "
            f"frame for monocular training (e.g. [0, -1, 1]), got {cfg.data.frame_offsets}."
        )
    return offsets


def _frames(batch: dict[str, Any], num_context: int) -> tuple[Tensor, Tensor, list[Tensor], list[Tensor]]:
    """``(image, target, sources_in, sources)``: network inputs (jittered) and loss images (raw)."""
    image = batch[keys.IMAGE]
    if image.dim() != 4:
        raise ValueError(
            f"monocular objectives take single-frame batches (B, 3, H, W), got {tuple(image.shape)}; "
            "set data.sequence_length to 1."
        )
    if keys.CONTEXT not in batch:
        raise ValueError("the batch has no 'context' frames; set data.frame_offsets, e.g. [0, -1, 1].")
    context = batch[keys.CONTEXT]
    if context.shape[1] != num_context:
        raise ValueError(
            f"the batch has {context.shape[1]} context frames but data.frame_offsets names {num_context}."
        )
    target = batch.get(keys.IMAGE_RAW, image)
    context_raw = batch.get(keys.CONTEXT_RAW, context)
    return image, target, list(context.unbind(1)), list(context_raw.unbind(1))


def _synthesised(source: Tensor, depth: Tensor, T: Tensor, K: Tensor) -> tuple[Tensor, Tensor]:
    with torch.no_grad():
        warped, valid = warp_by_depth_pose(source, depth.detach(), T.detach(), K)
    return warped, valid


def reprojection_score(batch: dict[str, Any], outputs: dict[str, Any], alpha: float) -> dict[str, Tensor]:
    """The photometric reprojection error of each validation sample: the validation score
    of the monocular objectives where the frames have no ground truth.

    Every context frame is warped into the target view with the predicted depth and pose
    (:func:`~depthstream.losses.monocular.warp_sources`), the per-pixel minimum over the
    sources of ``α (1 − SSIM)/2 + (1 − α) L1`` (monodepth2 eqs. 1 and 4, no auto-mask, no
    smoothness) is averaged over the image.

    Args:
        batch: the validation batch (``image`` or ``image_raw``, ``context`` or ``context_raw``
            ``(B, S, 3, H, W)``, ``K``).
        outputs: the objective's outputs on it (``depth`` ``(B, 1, H, W)``, ``poses``).
        alpha: the SSIM weight.

    Returns:
        ``{"photometric": (B,)}``, lower is better.
    """
    target = batch.get(keys.IMAGE_RAW, batch[keys.IMAGE]).float()
    sources = list(batch.get(keys.CONTEXT_RAW, batch[keys.CONTEXT]).float().unbind(1))
    warped = warp_sources(sources, outputs["depth"].float(), outputs["poses"], batch[keys.INTRINSICS])
    errors = torch.cat([photometric_error(w, target, alpha) for w in warped], dim=1)
    return {"photometric": min_reprojection(errors).mean(dim=(1, 2, 3))}


class MonocularObjective(nn.Module):
    """monodepth2's monocular objective (Godard et al. 2019) with its own :class:`PoseNet`.

    For each context frame at offset ``o`` (``data.frame_offsets`` without 0) the pose is
    :func:`pose_source_target` with the ``"time"`` order; the loss is
    :func:`~depthstream.losses.monocular.monodepth2_loss` (minimum reprojection, auto-masking
    per ``objective.automasking`` (from epoch ``objective.automask_start_epoch``), smoothness ``objective.smoothness_weight``, SSIM weight
    ``objective.ssim_weight``, depth bounds ``model.min_depth``/``max_depth``).

    Outputs: ``"depth"`` ``(B, 1, H, W)`` finest depth, ``"image"``, ``"gt"`` (``batch["depth"]``
    or None), ``"warped"`` / ``"warped_valid"`` (the target synthesised from the first context
    frame and its validity mask, detached), ``"poses"`` (``T_source_target`` per context frame).
    """

    pose_order = "time"
    #: the metric of :meth:`validation_terms` that picks ``best.pt`` without ground truth
    validation_score = "photometric"

    def __init__(self, cfg: ExperimentConfig):
        super().__init__()
        self.offsets = _context_offsets(cfg)
        self.pose_net = build_pose_net(cfg)
        self.min_depth = float(cfg.model.min_depth)
        self.max_depth = float(cfg.model.max_depth)
        self.smoothness_weight = float(cfg.objective.smoothness_weight)
        self.alpha = float(cfg.objective.ssim_weight)
        self.automasking = bool(cfg.objective.automasking)
        self.automask_start_epoch = int(cfg.objective.automask_start_epoch)
        if self.automask_start_epoch < 0:
            raise ValueError(f"objective.automask_start_epoch must be >= 0, got {self.automask_start_epoch}.")
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        """The trainer's 0-based epoch, called at every epoch start (the auto-mask warm-up)."""
        self.epoch = int(epoch)

    @property
    def automask_active(self) -> bool:
        """Auto-masking this epoch: ``objective.automasking`` and, with the warm-up
        ``objective.automask_start_epoch = N`` (a departure; 0 = monodepth2), from epoch N
        (0-based) on; before it the plain per-pixel minimum reprojection (eq. 4)."""
        return self.automasking and self.epoch >= self.automask_start_epoch

    def forward(self, model: nn.Module, batch: dict[str, Any]) -> tuple[dict[str, Tensor], dict[str, Any]]:
        """Losses and outputs of one batch (see the class docstring)."""
        image, target, sources_in, sources = _frames(batch, len(self.offsets))
        K = batch[keys.INTRINSICS]
        out = model(image)
        poses = [
            pose_source_target(self.pose_net, src, image, o, self.pose_order)
            for src, o in zip(sources_in, self.offsets, strict=True)
        ]
        losses = monodepth2_loss(
            target, sources, out["disp"], poses, K,
            min_depth=self.min_depth, max_depth=self.max_depth,
            smoothness_weight=self.smoothness_weight, alpha=self.alpha, automasking=self.automask_active,
        )
        warped, valid = _synthesised(sources[0], out["depth"], poses[0], K)
        outputs = {
            "depth": out["depth"], "image": image, "gt": batch.get(keys.DEPTH),
            "warped": warped, "warped_valid": valid, "poses": [p.detach() for p in poses],
        }
        return losses, outputs

    def validation_terms(self, batch: dict[str, Any], outputs: dict[str, Any]) -> dict[str, Tensor]:
        """Per-sample validation scores from one forward's outputs (:func:`reprojection_score`)."""
        return reprojection_score(batch, outputs, self.alpha)


class EndoscopicObjective(nn.Module):
    """The endoscopic paper's two-stage objective (Zhang et al. 2023; AF-SfMLearner's trainer).

    Modules: ``pose_net`` (motion, :func:`build_pose_net`), ``appearance_net`` (if
    ``objective.appearance``; ``model.num_scales`` levels, one per depth level as eq. 12
    needs) and ``correspondence_net`` (if ``objective.correspondence``;
    :data:`CORRESPONDENCE_SCALES` levels). All three pair encoders are
    ``objective.pose_encoder`` with ``objective.pose_pretrained`` (AF-SfMLearner builds the
    same ResNet encoder for each; the paper: "a structure similar to the depth network").

    **Stage 1** (declared by :meth:`stages`, run by the trainer before stage 2 in every
    training step; :meth:`correspondence_step` runs it alone): the correspondence net is
    trained alone with :func:`~depthstream.losses.monocular.correspondence_loss` and its own
    Adam optimiser (``optim.lr``, ``betas``, ``eps``, ``weight_decay``, the lr following the
    trainer's schedule, gradients clipped at ``optim.grad_clip``). As in
    AF-SfMLearner's ``set_train_0`` the other modules are in eval mode here, and the
    calibrated target it registers onto comes from the appearance net without gradient
    (the finest level's ``clip(I_t + A_δ M, 0, 1)``; AF-SfMLearner pairs each flow level with
    its own level, :func:`correspondence_loss` takes one target per source). Stage 1 runs in
    float32 (autocast off): it has no gradient scaler.

    **How its parameters stay out of the trainer's optimiser** (the choice asked for): they
    have ``requires_grad=False`` at all times except inside stage 1, and
    :func:`~depthstream.training.trainer.build_optimizer` keeps only parameters that require
    grad. They remain ordinary submodule parameters, so ``state_dict`` (and so every
    checkpoint) holds the correspondence weights under ``"correspondence_net."``, and the
    flow optimiser's state rides along as the module's extra state
    (:meth:`get_extra_state` / :meth:`set_extra_state`): a resumed run continues exactly
    (``best.pt`` leaves it out). Under DDP the trainer averages the flow gradients over the
    processes by hand before the step.

    **Stage 2** (:meth:`depth_losses`): with the updated correspondence net in eval mode and
    without gradient (AF-SfMLearner's ``set_train``), each source is registered onto the
    target by the finest flow and the occlusion mask comes from the reverse flow
    (:func:`~depthstream.geometry.flow.occlusion_mask`); registered images and masks are
    detached. The appearance net sees ``(registered, target)``; poses use the ``"time"``
    order (:data:`POSE_ORDER`; AF-SfMLearner's ``"pairs"`` is :data:`AF_SFMLEARNER_POSE`);
    the loss is :func:`~depthstream.losses.monocular.endoscopic_loss` with
    ``objective.lambdas``, ``objective.level_weights`` (empty: ``1/n``), ``ssim_weight`` and
    the model's depth bounds. Without the correspondence module the source stands in for its
    registration (zero flow) and there is no mask; without the appearance module the target
    is not calibrated.

    Outputs: ``"depth"`` ``(B, 1, H, W)`` finest depth, ``"image"``, ``"gt"`` (``batch["depth"]`` or
    None), ``"warped"`` / ``"warped_valid"`` (the target synthesised from the first context
    frame, for NCC; detached), ``"poses"`` and, with the correspondence module,
    ``"registered"`` / ``"masks"`` per source.
    """

    pose_order = POSE_ORDER["endoscopic"]
    #: the metric of :meth:`validation_terms` that picks ``best.pt`` without ground truth
    validation_score = "photometric"

    def __init__(self, cfg: ExperimentConfig):
        super().__init__()
        self.offsets = _context_offsets(cfg)
        obj = cfg.objective
        self.num_scales = int(cfg.model.num_scales)
        if obj.level_weights and len(obj.level_weights) != self.num_scales:
            raise ConfigError(
                f"config field 'objective.level_weights' has {len(obj.level_weights)} entries, but "
                f"model.num_scales is {self.num_scales} (one k_i per decoder level, eq. 12)."
            )
        if len(obj.lambdas) != 3:
            raise ConfigError(
                f"config field 'objective.lambdas' must hold (λ1, λ2, λ3) of eq. 7, got {obj.lambdas}."
            )
        self.level_weights = [float(k) for k in obj.level_weights] or None
        self.lambdas = tuple(float(x) for x in obj.lambdas)
        self.alpha = float(obj.ssim_weight)
        self.position_smoothness = float(obj.position_smoothness)
        self.min_depth = float(cfg.model.min_depth)
        self.max_depth = float(cfg.model.max_depth)
        self.optim_cfg = cfg.optim
        self.pose_net = build_pose_net(cfg)
        self.appearance_net = (
            _pair_module(AppearanceNet, cfg, None, num_scales=self.num_scales) if obj.appearance else None
        )
        self.correspondence_net: CorrespondenceNet | None = None
        self.flow_optimizer: torch.optim.Optimizer | None = None
        if obj.correspondence:
            self.correspondence_net = _pair_module(
                CorrespondenceNet, cfg, None, num_scales=CORRESPONDENCE_SCALES
            )
            self.flow_optimizer = build_optimizer(self.correspondence_net.parameters(), cfg.optim)
            self.correspondence_net.requires_grad_(False)
            self.correspondence_net.eval()

    # ------------------------------------------------------------------ modes and state

    def train(self, mode: bool = True) -> EndoscopicObjective:
        """Set the training mode; the correspondence net stays in eval mode outside stage 1."""
        super().train(mode)
        if self.correspondence_net is not None:
            self.correspondence_net.eval()
        return self

    def set_epoch(self, epoch: int) -> None:
        """Set the flow optimiser's lr to ``optim.lr · lr_factor(epoch)``, the trainer's schedule
        (the paper: both stages start at 1e-4 and drop ×0.1 after 10 epochs); the trainer does
        the same through :meth:`stages` at every epoch start."""
        for stage in self.stages():
            set_stage_epoch(stage, epoch)

    def get_extra_state(self) -> dict[str, Any]:
        """The flow optimiser's ``state_dict`` (stored in the module's ``state_dict``)."""
        if self.flow_optimizer is None:
            return {}
        return {"flow_optimizer": self.flow_optimizer.state_dict()}

    def set_extra_state(self, state: dict[str, Any]) -> None:
        """Restore the flow optimiser saved by :meth:`get_extra_state`."""
        if self.flow_optimizer is not None and state and "flow_optimizer" in state:
            self.flow_optimizer.load_state_dict(state["flow_optimizer"])

    # ------------------------------------------------------------------ the two stages

    def _register(
        self, sources_in: list[Tensor], image: Tensor, sources: list[Tensor], with_grad: bool
    ) -> tuple[list[list[Tensor]], list[Tensor], list[Tensor]]:
        """Flows (per source, every level), registered sources and occlusion masks."""
        net = self.correspondence_net
        flows, registered, masks = [], [], []
        size = tuple(image.shape[-2:])
        for src_in, src in zip(sources_in, sources, strict=True):
            with torch.set_grad_enabled(with_grad):
                levels = net(src_in, image)
            with torch.no_grad():
                reverse = net(image, src_in)[0]
                masks.append(occlusion_mask(upsample_flow(reverse, size)))
                registered.append(register(src, levels[0])[0])
            flows.append(levels)
        return flows, registered, masks

    def _calibrated(self, target: Tensor, registered: list[Tensor], masks: list[Tensor | None]) -> list[Tensor]:
        if self.appearance_net is None:
            return [target] * len(registered)
        with torch.no_grad():
            return [
                calibrate_brightness(target, self.appearance_net(reg, target)[0], mask)
                for reg, mask in zip(registered, masks, strict=True)
            ]

    def stages(self) -> list[Stage]:
        """Stage 1 for the trainer (:class:`~depthstream.training.trainer.Stage`): the
        correspondence net alone, with its own optimiser, schedule (the trainer's, from
        ``optim``) and ``optim.grad_clip``; none without the correspondence module."""
        if self.correspondence_net is None or self.flow_optimizer is None:
            return []
        return [
            Stage(
                "correspondence",
                self.correspondence_losses,
                self.flow_optimizer,
                mode=self._correspondence_mode,
                lr_at=lambda epoch: self.optim_cfg.lr * lr_factor(epoch, self.optim_cfg),
                grad_clip=self.optim_cfg.grad_clip,
            )
        ]

    @contextmanager
    def _correspondence_mode(self) -> Iterator[None]:
        """Stage 1's modes (AF-SfMLearner ``set_train_0``): the correspondence net trains and
        requires grad, the appearance net is in eval mode; both are restored afterwards."""
        net = self.correspondence_net
        appearance_mode = self.appearance_net.training if self.appearance_net is not None else False
        net.requires_grad_(True)
        net.train()
        if self.appearance_net is not None:
            self.appearance_net.eval()
        try:
            yield
        finally:
            net.requires_grad_(False)
            net.eval()
            if self.appearance_net is not None:
                self.appearance_net.train(appearance_mode)

    def correspondence_losses(self, batch: dict[str, Any]) -> dict[str, Tensor]:
        """Stage 1's losses (:func:`~depthstream.losses.monocular.correspondence_loss`), to be
        computed inside :meth:`_correspondence_mode` (the trainer's :func:`run_stage` does)."""
        image, target, sources_in, sources = _frames(batch, len(self.offsets))
        flows, registered, masks = self._register(sources_in, image, sources, with_grad=True)
        calibrated = self._calibrated(target, registered, masks)
        return correspondence_loss(
            target, sources, flows, calibrated, masks,
            smoothness_weight=self.position_smoothness, alpha=self.alpha,
        )

    def correspondence_step(self, batch: dict[str, Any]) -> dict[str, Tensor]:
        """Stage 1 alone: one step of the correspondence net through the trainer's
        :func:`~depthstream.training.trainer.run_stage`; returns its losses (``"correspondence/…"``).

        Raises:
            NonFiniteLossError: before the step, if the stage-1 loss is not finite.
        """
        stages = self.stages()
        return run_stage(stages[0], batch) if stages else {}

    def depth_losses(self, model: nn.Module, batch: dict[str, Any]) -> tuple[dict[str, Tensor], dict[str, Any]]:
        """Stage 2: ``endoscopic_loss`` for the depth, motion and appearance modules."""
        image, target, sources_in, sources = _frames(batch, len(self.offsets))
        K = batch[keys.INTRINSICS]
        out = model(image)
        disps = out["disp"]
        if len(disps) != self.num_scales:
            raise ValueError(
                f"the depth net returns {len(disps)} levels but model.num_scales is {self.num_scales}."
            )
        masks: list[Tensor] | None = None
        registered = [s.detach() for s in sources]
        if self.correspondence_net is not None:
            with torch.no_grad():
                _, registered, masks = self._register(sources_in, image, sources, with_grad=False)
        appearance = None
        if self.appearance_net is not None:
            appearance = [self.appearance_net(reg, target) for reg in registered]
        poses = [
            pose_source_target(self.pose_net, src, image, o, self.pose_order)
            for src, o in zip(sources_in, self.offsets, strict=True)
        ]
        losses = endoscopic_loss(
            target, sources, disps, poses, K,
            appearance=appearance, registered=registered, masks=masks,
            min_depth=self.min_depth, max_depth=self.max_depth, alpha=self.alpha,
            lambdas=self.lambdas, level_weights=self.level_weights,
        )
        warped, valid = _synthesised(sources[0], out["depth"], poses[0], K)
        outputs: dict[str, Any] = {
            "depth": out["depth"], "image": image, "gt": batch.get(keys.DEPTH),
            "warped": warped, "warped_valid": valid, "poses": [p.detach() for p in poses],
        }
        if masks is not None:
            outputs["registered"], outputs["masks"] = registered, masks
        return losses, outputs

    def forward(self, model: nn.Module, batch: dict[str, Any]) -> tuple[dict[str, Tensor], dict[str, Any]]:
        """Stage 2's losses and outputs (:meth:`depth_losses`); stage 1 is the trainer's
        (:meth:`stages`), run before this in every training step."""
        return self.depth_losses(model, batch)

    def validation_terms(self, batch: dict[str, Any], outputs: dict[str, Any]) -> dict[str, Tensor]:
        """Per-sample validation scores from one forward's outputs (:func:`reprojection_score`,
        against the uncalibrated target); the validator adds the NCC of eq. 13 from ``warped``."""
        return reprojection_score(batch, outputs, self.alpha)
