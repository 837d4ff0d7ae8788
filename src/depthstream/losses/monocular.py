"""Self-supervised monocular objectives: monodepth2 and the endoscopic paper's.

Both synthesise the target from source frames with the predicted depth and pose — the
one warp, :func:`depthstream.geometry.warp_by_depth_pose` — and compare with the one
photometric error, :func:`depthstream.losses.photometric.photometric_error`
(``α (1 − SSIM)/2 + (1 − α) L1``, α = 0.85). Every decoder level's disparity is
bilinearly upsampled to the input resolution before the warp (monodepth2's
"full-resolution multi-scale"); depth is :func:`depthstream.geometry.depth.disp_to_depth`.

* :func:`monodepth2_loss` — Godard et al. 2019: per-pixel minimum reprojection over the
  sources, auto-masking of pixels that the un-warped source explains better (with the
  ``1e-5`` Gaussian tie-break), edge-aware smoothness ``1e-3 / 2^s``, averaged over scales.
* :func:`endoscopic_loss` — Zhang et al. 2023 (after AF-SfMLearner): photometric loss
  against the brightness-calibrated target, ``λ1 l_rs + λ2 l_ax + λ3 l_es`` (eq. 7,
  :mod:`depthstream.losses.appearance`) at each of the ``n = 5`` decoder levels, summed
  with weights ``k_i = 0.2`` (the inter-layer loss, eq. 12).
* :func:`correspondence_loss` — the first training stage of each step (paper, "Training
  parameter"; AF-SfMLearner ``compute_losses_0``): the correspondence module alone.

Poses are ``T_source_target`` ``(B, 4, 4)`` (target-camera points into the source camera).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor

# each scale's image for its smoothness term (monodepth2's ``transforms.Resize`` pyramid, bilinear here)
from depthstream.core.images import resize_antialiased as resize_image
from depthstream.geometry import warp_by_depth_pose
from depthstream.geometry.brightness import calibrate_brightness
from depthstream.geometry.depth import disp_to_depth
from depthstream.geometry.flow import register
from depthstream.losses.appearance import (
    ENDO_LAMBDAS,
    auxiliary_loss,
    masked_mean,
    residual_smoothness,
)
from depthstream.losses.photometric import photometric_error, photometric_errors, ssim_target
from depthstream.losses.smoothness import edge_aware_smoothness


def full_resolution_depth(
    disp: Tensor, size: tuple[int, int], min_depth: float, max_depth: float
) -> Tensor:
    """Depth ``(B, 1, H, W)`` from a sigmoid map of any level, upsampled to ``size`` first.

    monodepth2's full-resolution multi-scale: ``disp_to_depth(upsample(σ_s))``.
    """
    disp = disp[:, :1]
    if tuple(disp.shape[-2:]) != tuple(size):
        disp = F.interpolate(disp, size=size, mode="bilinear", align_corners=False)
    return disp_to_depth(disp, min_depth, max_depth)[1]


def warp_sources(
    sources: Sequence[Tensor], depth: Tensor, poses: Sequence[Tensor], K: Tensor
) -> list[Tensor]:
    """Each source warped into the target view: ``I_{s→t}`` of eq. 1 (border padding).

    Args:
        sources: ``S`` images ``(B, 3, H, W)``.
        depth: ``(B, 1, H, W)`` target depth.
        poses: ``S`` transforms ``T_source_target`` ``(B, 4, 4)``.
        K: ``(B, 3, 3)`` intrinsics at ``(H, W)``.

    Returns:
        ``S`` synthesised targets ``(B, 3, H, W)``.
    """
    if len(sources) != len(poses):
        raise ValueError(f"got {len(sources)} source frames but {len(poses)} poses.")
    return [warp_by_depth_pose(src, depth, T, K)[0] for src, T in zip(sources, poses, strict=True)]


def min_reprojection(errors: Tensor) -> Tensor:
    """Per-pixel minimum over the sources (monodepth2 eq. 4): ``(B, S, H, W) → (B, 1, H, W)``."""
    return errors.min(dim=1, keepdim=True).values


def automask(
    reprojection: Tensor,
    identity: Tensor,
    noise_std: float = 1e-5,
    generator: torch.Generator | None = None,
) -> tuple[Tensor, Tensor]:
    """monodepth2 auto-masking: minimum over reprojection *and* identity errors.

    ``identity`` (the un-warped sources against the target) gets Gaussian noise of std
    ``noise_std`` to break ties; the per-pixel minimum over all ``2S`` errors is the loss,
    and the mask ``μ`` (monodepth2 eq. 5) is 1 where a reprojection error won, i.e. where
    ``min reprojection < min identity``. Pixels a static camera or an object moving with
    it explains better are thus trained on their identity error, which carries no gradient
    to depth or pose.

    Args:
        reprojection: ``(B, S, H, W)`` errors of the warped sources.
        identity: ``(B, S, H, W)`` errors of the raw sources.

    Returns:
        ``(per_pixel, mask)``: ``(B, 1, H, W)`` the loss to average and the ``(B, 1, H, W)``
        float auto-mask.
    """
    noise = torch.randn(
        identity.shape, generator=generator, device=identity.device, dtype=identity.dtype
    )
    combined = torch.cat([identity + noise * noise_std, reprojection], dim=1)
    per_pixel, index = combined.min(dim=1, keepdim=True)
    return per_pixel, (index >= identity.shape[1]).to(reprojection.dtype)


def monodepth2_loss(
    target: Tensor,
    sources: Sequence[Tensor],
    disps: Sequence[Tensor],
    poses: Sequence[Tensor],
    K: Tensor,
    min_depth: float = 0.1,
    max_depth: float = 100.0,
    smoothness_weight: float = 1e-3,
    alpha: float = 0.85,
    automasking: bool = True,
    noise_std: float = 1e-5,
    generator: torch.Generator | None = None,
) -> dict[str, Tensor]:
    """monodepth2's monocular loss (Godard et al. 2019, ``Trainer.compute_losses``).

    For each scale ``s``: the disparity upsampled to ``(H, W)`` gives depth, each source
    (``t−1``, ``t+1``) is warped with its pose, the per-pixel minimum reprojection error
    (eq. 4) — with auto-masking (eq. 5) against the identity errors — is averaged, and
    ``smoothness_weight / 2^s`` times the edge-aware smoothness of the mean-normalised
    scale-``s`` disparity against the target resized to scale ``s`` is added. The total
    is the mean over scales.

    Args:
        target: ``(B, 3, H, W)`` frame ``t`` in [0, 1].
        sources: ``S`` frames ``(B, 3, H, W)`` (e.g. ``t−1``, ``t+1``).
        disps: sigmoid maps ``(B, 1, H / 2^s, W / 2^s)``, finest first (``DepthNet``'s ``"disp"``).
        poses: ``S`` transforms ``T_source_target`` ``(B, 4, 4)``.
        K: ``(B, 3, 3)`` intrinsics at ``(H, W)``.
        min_depth, max_depth: bounds of :func:`~depthstream.geometry.depth.disp_to_depth`.
        smoothness_weight: 1e-3 in monodepth2.
        alpha: SSIM weight of the photometric error.
        automasking: use auto-masking (else the plain per-pixel minimum).
        noise_std, generator: the identity tie-break noise.

    Returns:
        ``{"loss", "reprojection", "smoothness", "loss/<s>"}`` and, with auto-masking,
        ``"automask"`` (the fraction of pixels kept at scale 0); all scalars.
    """
    if not disps:
        raise ValueError("monodepth2_loss needs at least one disparity scale.")
    size = tuple(target.shape[-2:])
    identity = None
    stats = ssim_target(target) if alpha != 0 else None  # the target's SSIM half, once for all scales
    if automasking:
        identity = photometric_errors(sources, target, alpha, stats)
    out: dict[str, Tensor] = {}
    total = reproj_total = smooth_total = 0.0
    for s, disp in enumerate(disps):
        depth = full_resolution_depth(disp, size, min_depth, max_depth)
        warped = warp_sources(sources, depth, poses, K)
        errors = photometric_errors(warped, target, alpha, stats)
        if automasking:
            per_pixel, mask = automask(errors, identity, noise_std, generator)
            if s == 0:
                out["automask"] = mask.mean().detach()
        else:
            per_pixel = min_reprojection(errors)
        reprojection = per_pixel.mean()
        smooth = edge_aware_smoothness(disp[:, :1], resize_image(target, tuple(disp.shape[-2:])))
        level = reprojection + smoothness_weight * smooth / (2**s)
        out[f"loss/{s}"] = level
        total = total + level
        reproj_total = reproj_total + reprojection
        smooth_total = smooth_total + smooth
    n = len(disps)
    out["reprojection"] = reproj_total / n
    out["smoothness"] = smooth_total / n
    out["loss"] = total / n
    return out


def endoscopic_loss(
    target: Tensor,
    sources: Sequence[Tensor],
    disps: Sequence[Tensor],
    poses: Sequence[Tensor],
    K: Tensor,
    appearance: Sequence[Sequence[Tensor]] | None = None,
    registered: Sequence[Tensor] | None = None,
    masks: Sequence[Tensor] | None = None,
    min_depth: float = 0.1,
    max_depth: float = 150.0,
    alpha: float = 0.85,
    lambdas: Sequence[float] = ENDO_LAMBDAS,
    level_weights: Sequence[float] | None = None,
) -> dict[str, Tensor]:
    """The endoscopic paper's objective with its inter-layer loss (eqs. 7–12).

    At each decoder level ``i`` (disparity upsampled to ``(H, W)``, then depth) every source
    is warped with depth and pose (``I_{s→t}``) and :func:`endoscopic_level_terms` gives the
    level's ``l_ph``, ``l_rs``, ``l_ax`` (averaged over sources, AF-SfMLearner) and ``l_es``
    (eqs. 8–11); the level loss is
    ``L_i = l_ph + λ1 l_rs + λ2 l_ax + λ3 l_es`` (eq. 7 plus the photometric term it
    calibrates) and ``loss = Σ_i k_i L_i`` (eq. 12). The paper's ``k_i = 0.2`` for
    ``n = 5`` levels is the default ``level_weights`` (``1 / n`` each). Unlike
    AF-SfMLearner, ``l_es`` is not divided by ``2^i``: eq. 12 weights the levels only by
    ``k_i``. ``M`` (occlusion masks from the correspondence module) defaults to all ones.

    Args:
        target: ``(B, 3, H, W)`` frame ``t`` in [0, 1].
        sources: ``S`` frames ``(B, 3, H, W)``.
        disps: ``n`` sigmoid maps ``(B, 1, h_i, w_i)``, finest first.
        poses: ``S`` transforms ``T_source_target`` ``(B, 4, 4)``.
        K: ``(B, 3, 3)`` intrinsics at ``(H, W)``.
        appearance: per source, ``n`` appearance flows ``(B, 3, h_i, w_i)`` (one per level);
            ``None`` disables the calibration and ``l_rs``, ``l_ax``.
        registered: per source, ``(B, 3, H, W)`` the source registered by the finest flow
            (:func:`depthstream.geometry.flow.register`); needed by ``l_rs`` and ``l_ax``.
        masks: per source, ``(B, 1, H, W)`` occlusion masks
            (:func:`depthstream.geometry.flow.occlusion_mask`), or ``None``.
        min_depth, max_depth: depth bounds (AF-SfMLearner: 0.1, 150).
        alpha: SSIM weight (0.85).
        lambdas: ``(λ1, λ2, λ3)`` for ``(l_rs, l_ax, l_es)``, default ``(0.1, 0.01, 0.001)``.
        level_weights: ``k_i``, one per level; default ``1 / n`` (0.2 for ``n = 5``).

    Returns:
        ``{"loss", "photometric", "residual_smoothness", "auxiliary", "depth_smoothness"}``
        (terms summed over levels with ``k_i``, before ``λ``), per level ``"level/<i>"``
        (``L_i``) and ``"<term>/<i>"``; all scalars.
    """
    n = len(disps)
    weights = _check_endoscopic_inputs(
        n, len(sources), appearance, registered, masks, lambdas, level_weights
    )
    masks = list(masks) if masks is not None else [None] * len(sources)
    l1, l2, l3 = (float(x) for x in lambdas)
    size = tuple(target.shape[-2:])
    zero = target.new_zeros(())
    out: dict[str, Tensor] = {}
    totals = dict.fromkeys(
        ("photometric", "residual_smoothness", "auxiliary", "depth_smoothness"), zero
    )
    loss = zero
    for i, (disp, k) in enumerate(zip(disps, weights, strict=True)):
        warped = warp_sources(
            sources, full_resolution_depth(disp, size, min_depth, max_depth), poses, K
        )
        level_flows = None if appearance is None else [a[i] for a in appearance]
        terms = endoscopic_level_terms(target, warped, disp, level_flows, registered, masks, alpha)
        level = terms["photometric"] + l1 * terms["residual_smoothness"]  # eq. 7 + l_ph
        level = level + l2 * terms["auxiliary"] + l3 * terms["depth_smoothness"]
        for name, value in terms.items():
            out[f"{name}/{i}"] = value
            totals[name] = totals[name] + k * value
        out[f"level/{i}"] = level
        loss = loss + k * level
    out.update(totals)
    out["loss"] = loss
    return out


def _check_endoscopic_inputs(
    n: int,
    num_sources: int,
    appearance: Sequence[Sequence[Tensor]] | None,
    registered: Sequence[Tensor] | None,
    masks: Sequence[Tensor] | None,
    lambdas: Sequence[float],
    level_weights: Sequence[float] | None,
) -> list[float]:
    """The level weights ``k_i`` of :func:`endoscopic_loss` (default ``1 / n``), after one
    clear error for inputs that do not fit together."""
    if n == 0:
        raise ValueError("endoscopic_loss needs at least one decoder level.")
    weights = [1.0 / n] * n if level_weights is None else [float(k) for k in level_weights]
    if len(weights) != n:
        raise ValueError(f"level_weights has {len(weights)} entries for {n} decoder levels.")
    if len(lambdas) != 3:
        raise ValueError(f"lambdas must be (λ1, λ2, λ3), got {tuple(lambdas)}.")
    if appearance is not None:
        if len(appearance) != num_sources or any(len(a) != n for a in appearance):
            raise ValueError(
                f"appearance must hold {n} levels for each of the {num_sources} sources."
            )
        if registered is None or len(registered) != num_sources:
            raise ValueError(
                "endoscopic_loss: the appearance terms need one registered source per source frame."
            )
    if masks is not None and len(masks) != num_sources:
        raise ValueError(f"got {len(masks)} masks for {num_sources} source frames.")
    return weights


def endoscopic_level_terms(
    target: Tensor,
    warped: Sequence[Tensor],
    disp: Tensor,
    appearance: Sequence[Tensor] | None,
    registered: Sequence[Tensor] | None,
    masks: Sequence[Tensor | None],
    alpha: float = 0.85,
) -> dict[str, Tensor]:
    """The terms of one decoder level of :func:`endoscopic_loss` (eqs. 8–11), unweighted.

    For each source ``j`` the target is calibrated by the level's appearance flow,
    ``I_t' = clip(I_t + A_δ M, 0, 1)``
    (:func:`~depthstream.geometry.brightness.calibrate_brightness`); then

    * ``l_ph = mean_M(α (1−SSIM(I_{s→t}, I_t'))/2 + (1−α)|I_{s→t} − I_t'|)``,
    * ``l_rs`` (eq. 9) and ``l_ax`` (eq. 10) against the registered source ``I_reg``,
    * ``l_es`` (eq. 11): edge-aware smoothness of the mean-normalised level disparity
      against the target resized to the level.

    Args:
        target: ``(B, 3, H, W)`` frame ``t``.
        warped: per source, ``(B, 3, H, W)`` ``I_{s→t}`` warped with this level's depth.
        disp: ``(B, 1, h, w)`` this level's sigmoid map.
        appearance: per source, this level's appearance flow ``(B, 3, h, w)``; ``None``
            disables the calibration, ``l_rs`` and ``l_ax`` (they are 0).
        registered: per source, ``(B, 3, H, W)`` the registered source (with ``appearance``).
        masks: per source, ``(B, 1, H, W)`` occlusion mask or ``None``.
        alpha: SSIM weight.

    Returns:
        ``{"photometric", "residual_smoothness", "auxiliary"}`` averaged over the sources
        (against the calibrated target ``clip(I_t + A_δ M, 0, 1)``) and
        ``"depth_smoothness"`` (``l_es`` of the mean-normalised disparity against the
        target resized to the level); scalars.
    """
    num_sources = len(warped)
    ph = rs = ax = target.new_zeros(())
    for j, (w, mask) in enumerate(zip(warped, masks, strict=True)):
        calibrated = target
        if appearance is not None:
            calibrated = calibrate_brightness(target, appearance[j], mask)
            rs = rs + residual_smoothness(appearance[j], target, registered[j], mask)
            ax = ax + auxiliary_loss(calibrated, registered[j], mask)
        ph = ph + masked_mean(photometric_error(w, calibrated, alpha), mask)
    return {
        "photometric": ph / num_sources,
        "residual_smoothness": rs / num_sources,
        "auxiliary": ax / num_sources,
        "depth_smoothness": edge_aware_smoothness(
            disp[:, :1], resize_image(target, tuple(disp.shape[-2:]))
        ),
    }


def correspondence_loss(
    target: Tensor,
    sources: Sequence[Tensor],
    flows: Sequence[Sequence[Tensor]],
    calibrated: Sequence[Tensor],
    masks: Sequence[Tensor] | None = None,
    smoothness_weight: float = 1e-3,
    alpha: float = 0.85,
) -> dict[str, Tensor]:
    """Loss of the correspondence module's training stage (AF-SfMLearner ``compute_losses_0``).

    For each flow level ``s`` and source ``j``: the source registered by that level's flow
    is compared photometrically with the (detached) calibrated target over the mask, plus
    ``smoothness_weight / 2^s`` times the edge-aware smoothness of the raw flow against
    the target at level ``s`` (the paper: "we trained the correspondence module network
    using edge-aware smoothness loss"; AF-SfMLearner ``position_smoothness = 1e-3``).
    Terms are averaged over sources and levels.

    Args:
        target: ``(B, 3, H, W)``.
        sources: ``S`` frames ``(B, 3, H, W)``.
        flows: per source, the levels of :class:`~depthstream.models.flow.CorrespondenceNet`.
        calibrated: per source, ``(B, 3, H, W)`` calibrated target (detached here).
        masks: per source, ``(B, 1, H, W)`` occlusion masks, or ``None``.

    Returns:
        ``{"loss", "registration", "flow_smoothness", "loss/<s>"}``, scalars.
    """
    num_sources = len(sources)
    if len(flows) != num_sources or len(calibrated) != num_sources:
        raise ValueError(
            "correspondence_loss needs flows and a calibrated target for every source frame."
        )
    n = len(flows[0])
    if n == 0 or any(len(f) != n for f in flows):
        raise ValueError(
            "correspondence_loss: every source needs the same, non-zero number of flow levels."
        )
    masks = list(masks) if masks is not None else [None] * num_sources
    out: dict[str, Tensor] = {}
    total = reg_total = smooth_total = target.new_zeros(())
    for s in range(n):
        reg = smooth = target.new_zeros(())
        for j in range(num_sources):
            flow = flows[j][s]
            registered, _ = register(sources[j], flow)
            reg = reg + masked_mean(
                photometric_error(registered, calibrated[j].detach(), alpha), masks[j]
            )
            smooth = smooth + edge_aware_smoothness(
                flow, resize_image(target, tuple(flow.shape[-2:])), normalize=False
            )
        reg, smooth = reg / num_sources, smooth / num_sources
        level = reg + smoothness_weight * smooth / (2**s)
        out[f"loss/{s}"] = level
        total, reg_total, smooth_total = total + level, reg_total + reg, smooth_total + smooth
    out["registration"] = reg_total / n
    out["flow_smoothness"] = smooth_total / n
    out["loss"] = total / n
    return out
