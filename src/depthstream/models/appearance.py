"""Appearance module: appearance flow for brightness calibration.

The endoscopic paper's "appearance module" is AF-SfMLearner's ``transform`` network (Shao
et al. 2022): a ResNet encoder on the registered source and the target concatenated on
channels (``(I_reg, I_t)``, AF-SfMLearner's ``transform_input``) and the shared decoder
with a 3-channel tanh estimation layer at every level. Its output ``A_δ`` ("appearance
flow") is a per-pixel brightness change in image units, applied to the target by
:func:`depthstream.geometry.brightness.calibrate_brightness` (eq. 10).
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor, nn

from depthstream.models.endo_depth import EndoDecoder
from depthstream.models.pose import pair_encoder


class AppearanceNet(nn.Module):
    """Appearance flow ``A_δ`` in (-1, 1) at ``num_scales`` levels (AF-SfMLearner ``TransformDecoder``).

    Args:
        encoder_name: registered encoder accepting ``num_input_images`` (default ``resnet18``).
        pretrained: passed to the encoder.
        num_scales: output levels (1–5), finest first.
        encoder_args: further encoder keyword arguments.
    """

    def __init__(
        self,
        encoder_name: str = "resnet18",
        pretrained: str = "none",
        num_scales: int = 5,
        encoder_args: dict[str, Any] | None = None,
    ):
        super().__init__()
        self.encoder = pair_encoder(encoder_name, pretrained, encoder_args)
        self.decoder = EndoDecoder(
            self.encoder.num_ch_enc, num_scales, 3, activation="tanh", head_layers=1
        )

    def forward(self, registered: Tensor, target: Tensor) -> list[Tensor]:
        """Appearance flow from the registered source and the target, both ``(B, 3, H, W)``.

        Returns:
            ``num_scales`` tensors ``(B, 3, H / 2^s, W / 2^s)`` in (-1, 1), finest first.
        """
        return self.decoder(self.encoder(torch.cat([registered, target], dim=1)))
