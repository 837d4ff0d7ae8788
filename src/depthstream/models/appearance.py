"""Appearance module: appearance flow for brightness calibration.

The endoscopic paper's "appearance module" is AF-SfMLearner's ``transform`` network (Shao
et al. 2022): a ResNet encoder on the registered source and the target concatenated on
channels (``(I_reg, I_t)``, AF-SfMLearner's ``transform_input``) and the shared decoder
with a 3-channel tanh estimation layer at every level. Its output ``A_δ`` ("appearance
flow") is a per-pixel brightness change in image units.

Where the calibration is applied, following AF-SfMLearner's code and the paper's eq. 10
(``Φ(I^{s→t}, I^t + A_δ)``): to the **target**, not to the warped source —
``I_t' = clip(I_t + A_δ · M, 0, 1)`` (AF-SfMLearner's ``refined``), and the photometric
loss compares the source warped by depth and pose with ``I_t'``. A source brighter than
the target by ``c`` is matched when ``A_δ = c``.
"""

from __future__ import annotations

import torch.nn.functional as F
from torch import Tensor

from depthstream.models.pose import PairMapNet


class AppearanceNet(PairMapNet):
    """Appearance flow ``A_δ`` in (-1, 1) at ``num_scales`` levels (AF-SfMLearner ``TransformDecoder``)
    of ``(registered, target)``, both ``(B, 3, H, W)``: ``(B, 3, H / 2^s, W / 2^s)`` maps, finest
    first. Arguments: :class:`~depthstream.models.pose.PairMapNet`'s.
    """

    out_channels = 3
    activation = "tanh"


def calibrate_brightness(
    target: Tensor, appearance_flow: Tensor, mask: Tensor | None = None
) -> Tensor:
    """Brightness-calibrated target ``clip(I_t + up(A_δ) · M, 0, 1)`` (AF-SfMLearner ``refined``).

    The term ``I^t + A_δ`` of the paper's eq. 10; ``A_δ`` of a coarse level is bilinearly
    upsampled to the target resolution first, as AF-SfMLearner does.

    Args:
        target: ``(B, C, H, W)`` target image in [0, 1].
        appearance_flow: ``(B, C, h, w)`` brightness change.
        mask: optional ``(B, 1, H, W)`` occlusion mask ``M`` (where 0 the target is kept);
            it is not differentiated through.

    Returns:
        ``(B, C, H, W)`` calibrated target in [0, 1].
    """
    if appearance_flow.shape[-2:] != target.shape[-2:]:
        appearance_flow = F.interpolate(
            appearance_flow, size=target.shape[-2:], mode="bilinear", align_corners=False
        )
    if mask is not None:
        appearance_flow = appearance_flow * mask.detach()
    return (target + appearance_flow).clamp(0.0, 1.0)
