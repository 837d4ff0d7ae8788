"""Atrous Spatial Pyramid Pooling (ASPP) between the encoder and the decoder.

"Unsupervised Monocular Depth Estimation Using Atrous Convolutions", sections 3.2 and 3.4:
several atrous convolutions (eq. 2) run in parallel on one feature map, together with a
global-average-pooling branch; their outputs are concatenated and a 1×1 convolution
reduces them to 256 channels. The paper takes the block from DeepLab v3 (Chen et al.
[3, 4]); the details below follow DeepLab v3 and the paper authors' code:

* ``rates`` uses the paper's notation (``1-1-1-1``, ``1-2-3-4``, ``1-6-12-18``): one
  *module* per entry. The first module is the 1×1 convolution of DeepLab v3 (the paper's
  model B "only use[s] the very first 1×1 module", written ``ASPP = 1``), so the first
  rate must be 1; every further entry ``r`` is a 3×3 convolution with dilation ``r`` and
  padding ``r`` (same output size). Table D.3's ~4.8 M parameters per extra module is one
  such 3×3 convolution from 2048 to 256 channels plus its share of the projection.
* every module and the projection are conv → BN → ReLU with bias-free convolutions
  (DeepLab v3); ``use_bn=False`` drops BN and gives the
  convolutions a bias instead, for the BN-free network of Godard et al. (where
  ``activation="elu"`` matches the rest of that network).
* the pooling branch's 1×1 convolution has a bias and no BN, as in detectron2's ASPP
  ("norm is applied to all conv layers except the conv following global average
  pooling"): BN there would normalise one value per image and channel, which fails for a
  training batch of one (torchvision's DeepLab v3) and is degenerate for small batches.
  Its 1×1 map is broadcast back to the input size (DeepLab upsamples it bilinearly, which
  for a 1×1 map is the same constant).
* no dropout after the projection (DeepLab's segmentation head has one; a disparity
  regressor in the paper's setup does not mention it).

Written here rather than taken from ``torchvision.models.segmentation.deeplabv3.ASPP``
because that one always has BN and dropout and a fixed 1×1 + three 3×3 layout, while the
paper varies the number of modules (Table D.3), drops the pooling branch and needs a
BN-free variant.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor, nn

from depthstream.models.registry import register_bottleneck

_ACTIVATIONS = {"relu": nn.ReLU, "elu": nn.ELU}


def _conv_unit(
    in_channels: int,
    out_channels: int,
    kernel_size: int,
    dilation: int,
    use_bn: bool,
    activation: str,
) -> nn.Sequential:
    """conv (k×k, dilation, 'same' padding) → [BN] → activation: ``(B, C_in, H, W) → (B, C_out, H, W)``."""
    padding = dilation if kernel_size == 3 else 0
    layers: list[nn.Module] = [
        nn.Conv2d(
            in_channels,
            out_channels,
            kernel_size,
            padding=padding,
            dilation=dilation,
            bias=not use_bn,
        )
    ]
    if use_bn:
        layers.append(nn.BatchNorm2d(out_channels))
    layers.append(_ACTIVATIONS[activation]())
    return nn.Sequential(*layers)


class ASPP(nn.Module):
    """Parallel 1×1 / atrous 3×3 modules + image pooling, concatenated, projected by a 1×1 conv.

    Args:
        in_channels: channels ``C`` of the input map.
        rates: the paper's module rates, e.g. ``[1, 1, 1, 1]``, ``[1, 6, 12, 18]``; the first
            module is the 1×1 convolution (its rate must be 1), each further rate ``r`` a
            3×3 convolution with dilation ``r`` (eq. 2).
        out_channels: channels of every module and of the output (256 in the paper).
        image_pooling: add the global-average-pooling branch.
        use_bn: BatchNorm after every convolution but the pooling branch's (DeepLab v3);
            False: biases, no BN.
        activation: ``"relu"`` (DeepLab) or ``"elu"`` (Godard et al.'s network).

    Shapes:
        ``(B, C, H, W) → (B, out_channels, H, W)``.
    """

    def __init__(
        self,
        in_channels: int,
        rates: Sequence[int] = (1, 1, 1, 1),
        out_channels: int = 256,
        image_pooling: bool = True,
        use_bn: bool = True,
        activation: str = "relu",
    ):
        super().__init__()
        rates = [int(r) for r in rates]
        if not rates:
            raise ValueError("ASPP rates must list at least one module, e.g. [1, 1, 1, 1].")
        if rates[0] != 1:
            raise ValueError(
                f"the first ASPP module is the 1x1 convolution, so its rate must be 1; got rates={rates} "
                f"(write e.g. [1, 6, 12, 18])."
            )
        if any(r < 1 for r in rates):
            raise ValueError(f"ASPP rates must be positive integers, got {rates}.")
        if activation not in _ACTIVATIONS:
            raise ValueError(
                f"ASPP activation must be one of {sorted(_ACTIVATIONS)}, got {activation!r}."
            )
        if in_channels < 1 or out_channels < 1:
            raise ValueError(
                f"ASPP channels must be positive, got in={in_channels}, out={out_channels}."
            )
        self.in_channels = int(in_channels)
        self.out_channels = int(out_channels)
        self.rates = rates
        self.branches = nn.ModuleList(
            _conv_unit(
                in_channels,
                out_channels,
                1 if i == 0 else 3,
                1 if i == 0 else r,
                use_bn,
                activation,
            )
            for i, r in enumerate(rates)
        )
        self.pooling = (
            nn.Sequential(
                nn.AdaptiveAvgPool2d(1),
                _conv_unit(in_channels, out_channels, 1, 1, False, activation),
            )
            if image_pooling
            else None
        )
        num_maps = len(rates) + (1 if image_pooling else 0)
        self.project = _conv_unit(num_maps * out_channels, out_channels, 1, 1, use_bn, activation)
        for m in self.modules():  # DeepLab v3 / the paper authors' initialisation
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight)
                if m.bias is not None:
                    nn.init.zeros_(m.bias)

    def forward(self, x: Tensor) -> Tensor:
        """ASPP of ``x`` ``(B, C, H, W)``: ``(B, out_channels, H, W)``."""
        maps = [branch(x) for branch in self.branches]
        if self.pooling is not None:
            maps.append(self.pooling(x).expand(-1, -1, x.shape[-2], x.shape[-1]))
        return self.project(torch.cat(maps, dim=1))


class ASPPBottleneck(nn.Module):
    """Bottleneck that replaces one level of the feature pyramid (the deepest by default) by its ASPP.

    Stateless; see :mod:`depthstream.models.bottlenecks.identity` for the interface.

    Args:
        in_channels: channels of the encoder's levels, finest first.
        level: index of the level to transform (``-1``: the deepest, the paper's main
            placement "after the final layer of the ResNet50", section 3.4).
        **aspp_args: :class:`ASPP` arguments (``rates``, ``out_channels``, ...).

    Attributes:
        out_channels: ``in_channels`` with the transformed level set to the ASPP width.
    """

    stateful = False

    def __init__(self, in_channels: Sequence[int], level: int = -1, **aspp_args: Any):
        super().__init__()
        in_channels = [int(c) for c in in_channels]
        if not -len(in_channels) <= level < len(in_channels):
            raise ValueError(
                f"ASPP level {level} is outside the {len(in_channels)} encoder levels."
            )
        self.level = level % len(in_channels)
        self.aspp = ASPP(in_channels[self.level], **aspp_args)
        self.out_channels = list(in_channels)
        self.out_channels[self.level] = self.aspp.out_channels

    def forward(self, features: list[Tensor], state: Any = None) -> tuple[list[Tensor], Any]:
        """Features with ``features[level]`` replaced by its ASPP; the other levels unchanged."""
        features = list(features)
        features[self.level] = self.aspp(features[self.level])
        return features, None


@register_bottleneck("aspp")
def aspp(
    in_channels: list[int],
    rates: Sequence[int] = (1, 1, 1, 1),
    out_channels: int = 256,
    level: int = -1,
    use_bn: bool = True,
    image_pooling: bool = True,
    activation: str = "relu",
) -> ASPPBottleneck:
    """Builder for :class:`ASPPBottleneck` (config ``model.bottleneck: aspp``).

    The paper's model A is ``rates=[1, 1, 1, 1]`` at output stride 16, model B ``rates=[1]``
    (Table 2); Table D.2 varies the rates, Table D.3 their number.
    """
    return ASPPBottleneck(
        in_channels,
        level=level,
        rates=rates,
        out_channels=out_channels,
        image_pooling=image_pooling,
        use_bn=use_bn,
        activation=activation,
    )
