"""Correspondence module: optical flow that registers a source frame onto the target.

The endoscopic paper's "correspondence module" is AF-SfMLearner's ``position`` network
(Shao et al. 2022): a ResNet encoder on ``(source, target)`` concatenated on channels and
the same decoder as the appearance module with a linear 2-channel estimation layer
(initialised near zero: normal weights of std 1e-5, zero bias, so training starts from zero
flow). What the flow means and the operations on it (registration, upsampling, the
occlusion mask of eq. 10) are pure tensor functions in :mod:`depthstream.geometry.flow`.

Channel order is ``(du, dv)`` (depthstream's pixel convention); AF-SfMLearner's
``SpatialTransformer`` stores ``(dv, du)`` — a relabelling the network learns either way.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor, nn

from depthstream.models.endo_depth import EndoDecoder
from depthstream.models.pose import pair_encoder


class CorrespondenceNet(nn.Module):
    """Optical flow target → source at ``num_scales`` levels (AF-SfMLearner ``PositionDecoder``).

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
            self.encoder.num_ch_enc,
            num_scales,
            2,
            activation="none",
            head_layers=1,
            head_init_std=1e-5,
        )

    def forward(self, source: Tensor, target: Tensor) -> list[Tensor]:
        """Flow fields for the pair, both ``(B, 3, H, W)`` in [0, 1].

        Returns:
            ``num_scales`` tensors ``(B, 2, H / 2^s, W / 2^s)``, finest first: ``(du, dv)`` in
            full-resolution pixels from each target pixel to its source position.
        """
        return self.decoder(self.encoder(torch.cat([source, target], dim=1)))
