"""Supervised depth losses against sparse ground truth (LiDAR), masked to valid pixels.

The recurrent-attention paper's objective ("Supervised depth estimation"): an L1 loss on
pixels with valid ground truth (binary mask ``M``, following Ma & Karaman 2018) plus
``0.001 ×`` the edge-aware smoothness of mean-normalised inverse depth (eq. 2). L2 and the
reverse Huber (berHu, Laina et al. 2016) are the alternatives the paper discusses.

The masked means are :func:`~depthstream.losses.masked.masked_mean`'s selecting form (``eps=None``:
``torch.where`` sums, not boolean indexing), so they need
no host-device synchronisation and give 0, not NaN, for a batch without valid pixels.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor

from depthstream.core.images import resize_antialiased
from depthstream.losses.masked import masked_mean
from depthstream.losses.smoothness import edge_aware_smoothness


def _check(pred: Tensor, gt: Tensor, mask: Tensor) -> None:
    if pred.shape != gt.shape or mask.shape != gt.shape:
        raise ValueError(
            f"pred, gt and mask must have one shape, got {tuple(pred.shape)}, {tuple(gt.shape)} "
            f"and {tuple(mask.shape)}."
        )


def masked_l1(pred: Tensor, gt: Tensor, mask: Tensor) -> Tensor:
    """Mean absolute error over the valid pixels of the whole batch: ``Σ M |ŷ - y| / Σ M``.

    Ma & Karaman 2018's ``MaskedL1Loss``, the recurrent-attention paper's depth term.

    Args:
        pred, gt: ``(B, 1, H, W)`` depth.
        mask: ``(B, 1, H, W)`` bool (or 0/1), true where ``gt`` is valid.

    Returns:
        scalar; 0 when no pixel is valid.
    """
    _check(pred, gt, mask)
    return masked_mean((pred - gt).abs(), mask, eps=None)


def masked_l2(pred: Tensor, gt: Tensor, mask: Tensor) -> Tensor:
    """Mean squared error over the valid pixels of the batch: ``Σ M (ŷ - y)² / Σ M``.

    Args, returns: as :func:`masked_l1`.
    """
    _check(pred, gt, mask)
    return masked_mean((pred - gt) ** 2, mask, eps=None)


def masked_berhu(pred: Tensor, gt: Tensor, mask: Tensor, threshold: float = 0.2) -> Tensor:
    """Reverse Huber loss over the valid pixels (Laina et al. 2016, eq. 1).

    ``B(r) = |r|`` for ``|r| ≤ c`` and ``(r² + c²) / 2c`` otherwise, with
    ``c = threshold · max |r|`` over all valid pixels of the batch (Laina: "c = 1/5 of the
    maximal per-batch absolute error"). ``c`` is treated as a constant (no gradient flows
    through the max), as in Laina's formulation where it is chosen per batch.

    Args:
        pred, gt, mask: as :func:`masked_l1`.
        threshold: the fraction of the largest residual (0.2).

    Returns:
        scalar; 0 when no pixel is valid or every residual is 0.
    """
    _check(pred, gt, mask)
    # residuals outside the mask are set to 0 first, so they neither set c nor reach the loss
    r = torch.where(mask.bool(), (pred - gt).abs(), pred.new_zeros(()))
    c = (threshold * r.amax()).detach()
    quadratic = (r**2 + c**2) / (2 * c).clamp_min(torch.finfo(r.dtype).tiny)
    return masked_mean(torch.where(r <= c, r, quadratic), mask, eps=None)


DEPTH_LOSSES: dict[str, Callable[[Tensor, Tensor, Tensor], Tensor]] = {
    "l1": masked_l1,
    "l2": masked_l2,
    "berhu": masked_berhu,
}


def supervised_depth_loss(
    pred_depth_scales: Sequence[Tensor],
    gt: Tensor,
    image: Tensor,
    loss: str = "l1",
    smoothness_weight: float = 1e-3,
    mask: Tensor | None = None,
    upsample_mode: str = "bilinear",
) -> dict[str, Tensor]:
    """The recurrent-attention paper's supervised objective, monodepth2-style over scales.

    ``L = 1/S Σ_s [ L_depth(up(D_s), Y; M) + w · L_smooth(1/D_s, X_s) / 2^s ]`` where
    ``up`` upsamples scale ``s``'s depth to the ground truth's resolution (as monodepth2
    does for its photometric loss), ``M = (Y > 0)`` (and ``mask`` if given), ``L_smooth`` is
    eq. 2 (:func:`~depthstream.losses.smoothness.edge_aware_smoothness` on mean-normalised
    inverse depth) at scale ``s``'s own resolution against the image resized to it
    (antialiased bilinear), weighted by ``1/2^s`` as in monodepth2, and ``w = 0.001``.

    Args:
        pred_depth_scales: ``S`` depth maps ``(B, 1, H_s, W_s)``, finest first.
        gt: ``(B, 1, H, W)`` ground-truth depth, 0 where invalid.
        image: ``(B, 3, H_i, W_i)`` the input image (any resolution; resized per scale).
        loss: ``"l1"``, ``"l2"`` or ``"berhu"``.
        smoothness_weight: ``w``; 0 skips the smoothness term.
        mask: optional ``(B, 1, H, W)`` bool, further restricting the valid pixels.
        upsample_mode: interpolation of the predicted depth to the ground truth's size.

    Returns:
        ``{"depth_loss": mean over scales of the masked depth loss,
        "smoothness_loss": mean over scales of L_smooth / 2^s (unweighted),
        "loss": depth_loss + w · smoothness_loss}``, all scalars.
    """
    if loss not in DEPTH_LOSSES:
        raise ValueError(f"unknown depth loss {loss!r}; choose one of {', '.join(DEPTH_LOSSES)}.")
    if len(pred_depth_scales) == 0:
        raise ValueError("supervised_depth_loss needs at least one predicted scale.")
    if gt.dim() != 4 or gt.shape[1] != 1:
        raise ValueError(f"gt must be (B, 1, H, W), got {tuple(gt.shape)}.")
    depth_fn = DEPTH_LOSSES[loss]
    valid = gt > 0
    if mask is not None:
        valid = valid & mask.bool()
    align = False if upsample_mode in ("bilinear", "bicubic") else None
    depth_terms, smooth_terms = [], []
    for s, depth in enumerate(pred_depth_scales):
        full = depth
        if depth.shape[-2:] != gt.shape[-2:]:
            full = F.interpolate(depth, size=gt.shape[-2:], mode=upsample_mode, align_corners=align)
        depth_terms.append(depth_fn(full, gt, valid))
        if smoothness_weight != 0:
            img = resize_antialiased(image, tuple(depth.shape[-2:]))
            smooth_terms.append(edge_aware_smoothness(1.0 / depth, img) / 2**s)
    depth_loss = torch.stack(depth_terms).mean()
    smoothness = torch.stack(smooth_terms).mean() if smooth_terms else depth_loss.new_zeros(())
    return {
        "depth_loss": depth_loss,
        "smoothness_loss": smoothness,
        "loss": depth_loss + smoothness_weight * smoothness,
    }
