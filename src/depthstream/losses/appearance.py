"""Losses of the appearance (brightness-calibration) module: eqs. 9–11 of the endoscopic paper.

Zhang et al. 2023, "Loss function", after AF-SfMLearner (Shao et al. 2022):

* ``l_rs`` (eq. 9): residual-based smoothness of the appearance flow,
  ``Σ |∇A_δ| · exp(−|∇(I_t − I_reg)|)`` (AF-SfMLearner ``get_smooth_bright``);
* ``l_ax`` (eq. 10): auxiliary loss, ``Σ M · Φ(I_reg, I_t + A_δ)`` with Φ the L1 distance
  (AF-SfMLearner's ``loss_transform``; the paper leaves Φ unnamed);
* ``l_es`` (eq. 11): edge-aware depth smoothness — the shared
  :func:`depthstream.losses.smoothness.edge_aware_smoothness`, not repeated here.

Their weights in eq. 7 are ``λ = (0.1, 0.01, 0.001)`` (:data:`ENDO_LAMBDAS`). Sums over
pixels are written as masked means (AF-SfMLearner's ``(x · M).sum() / M.sum()``), so the
weights do not depend on the image size. ``I_reg`` (the source registered by the
correspondence module) is a target, not trained here: it is detached.
"""

from __future__ import annotations

import torch.nn.functional as F
from torch import Tensor

from depthstream.losses.masked import masked_mean  # Σ M x / (Σ M + 1e-7), AF-SfMLearner's form
from depthstream.losses.smoothness import image_gradients

#: ``(λ1, λ2, λ3)`` of eq. 7 for ``(l_rs, l_ax, l_es)`` (paper, "Training parameter").
ENDO_LAMBDAS: tuple[float, float, float] = (0.1, 0.01, 0.001)


def residual_smoothness(
    appearance_flow: Tensor, target: Tensor, registered: Tensor, mask: Tensor | None = None
) -> Tensor:
    """Residual-based smoothness of the appearance flow (eq. 9).

    ``l_rs = mean_x(|∂x A| e^{−|∂x R|}) + mean_y(|∂y A| e^{−|∂y R|})`` with the residual
    ``R = I_t − I_reg``, gradients averaged over channels and restricted to ``mask``
    (AF-SfMLearner ``get_smooth_bright``): the flow may change where the residual changes.

    Args:
        appearance_flow: ``(B, 3, h, w)`` ``A_δ``; bilinearly upsampled to ``(H, W)`` if smaller.
        target: ``(B, 3, H, W)`` ``I_t``.
        registered: ``(B, 3, H, W)`` ``I_reg`` (detached).
        mask: optional ``(B, 1, H, W)`` occlusion mask.

    Returns:
        scalar loss.
    """
    if appearance_flow.shape[-2:] != target.shape[-2:]:
        appearance_flow = F.interpolate(
            appearance_flow, size=target.shape[-2:], mode="bilinear", align_corners=False
        )
    ax, ay = image_gradients(appearance_flow)
    rx, ry = image_gradients(target - registered.detach())
    wx = ax.abs().mean(1, keepdim=True) * (-rx.abs().mean(1, keepdim=True)).exp()
    wy = ay.abs().mean(1, keepdim=True) * (-ry.abs().mean(1, keepdim=True)).exp()
    mx = my = None
    if mask is not None:
        mx, my = mask[..., :, :-1], mask[..., :-1, :]
    return masked_mean(wx, mx) + masked_mean(wy, my)


def auxiliary_loss(calibrated: Tensor, registered: Tensor, mask: Tensor | None = None) -> Tensor:
    """Auxiliary loss of the appearance module (eq. 10): ``mean_M |(I_t + A_δ) − I_reg|``.

    Φ is the channel-averaged L1 distance (AF-SfMLearner ``loss_transform``).

    Args:
        calibrated: ``(B, 3, H, W)`` the calibrated target ``I_t + A_δ``
            (:func:`depthstream.geometry.brightness.calibrate_brightness`).
        registered: ``(B, 3, H, W)`` ``I_reg``, the flow-registered source (detached).
        mask: optional ``(B, 1, H, W)`` ``M(p)``.

    Returns:
        scalar loss.
    """
    return masked_mean((calibrated - registered.detach()).abs().mean(1, keepdim=True), mask)
