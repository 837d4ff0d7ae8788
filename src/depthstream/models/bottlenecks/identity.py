"""The identity bottleneck (per-frame baseline) and the interface every bottleneck follows.

A bottleneck sits between the encoder and the decoder. It receives the encoder's feature
pyramid (finest first) and may transform any level; it may carry a state across frames.

Interface::

    bottleneck = builder(in_channels=[64, 64, 128, 256, 512], **config_args)
    bottleneck.out_channels          # list[int], channels of each returned level
    bottleneck.stateful              # bool: True when forward uses/returns a state
    features, state = bottleneck(features, state=None)
"""

from __future__ import annotations

from typing import Any

from torch import Tensor, nn

from depthstream.models.registry import register_bottleneck


class IdentityBottleneck(nn.Module):
    """Passes the feature pyramid through unchanged; stateless."""

    stateful = False

    def __init__(self, in_channels: list[int]):
        super().__init__()
        self.out_channels = list(in_channels)

    def forward(self, features: list[Tensor], state: Any = None) -> tuple[list[Tensor], Any]:
        return features, None


@register_bottleneck("identity")
def identity(in_channels: list[int]) -> IdentityBottleneck:
    """Builder for :class:`IdentityBottleneck`."""
    return IdentityBottleneck(in_channels)
