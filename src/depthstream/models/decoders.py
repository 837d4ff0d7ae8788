"""The multi-scale DispNet / U-Net decoder (monodepth2's ``DepthDecoder``).

Up-convolution blocks in the manner of DispNet (Mayer et al. 2016) as monodepth2 writes
them: at each level ``i = 4 … 0`` a 3×3 conv + ELU, ×2 upsampling, concatenation with the
encoder's level ``i-1`` (skip connection), another 3×3 conv + ELU, and at the output
scales a 3×3 conv + sigmoid head. All 3×3 convs use reflection padding.

One generalisation of monodepth2: each level is upsampled *to the size of its skip
feature* (×2 at the last level), not by a fixed factor 2. For the usual stride-32 pyramid
that is the same thing (and the same values); it also lets the decoder follow a dilated
encoder (output stride 16 or 8), whose coarse levels share one resolution, and inputs
whose size is not a multiple of 32.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from depthstream.models.registry import register_decoder

DECODER_CHANNELS = (16, 32, 64, 128, 256)


class Conv3x3(nn.Sequential):
    """3×3 convolution with reflection padding (monodepth2 ``Conv3x3``): ``(B, C_in, H, W) → (B, C_out, H, W)``."""

    def __init__(self, in_channels: int, out_channels: int):
        super().__init__(nn.ReflectionPad2d(1), nn.Conv2d(in_channels, out_channels, 3))


class ConvBlock(nn.Sequential):
    """:class:`Conv3x3` followed by ELU (monodepth2 ``ConvBlock``)."""

    def __init__(self, in_channels: int, out_channels: int):
        super().__init__(Conv3x3(in_channels, out_channels), nn.ELU(inplace=True))


class DepthDecoder(nn.Module):
    """monodepth2's ``DepthDecoder``: sigmoid maps at scales ``0 … num_scales-1``.

    Args:
        in_channels: channels of the input levels, finest first (the encoder's
            ``num_ch_enc`` or the bottleneck's ``out_channels``): five for the usual
            stride-32 pyramid, one more level per extra stride (e.g. six for monodepth's
            ResNet-50 at output stride 64).
        num_scales: number of output scales (1 … number of levels); scale ``s`` has
            resolution ``H / 2^s``.
        num_output_channels: channels of each head (1 for depth; 2 for stereo methods that
            predict left and right disparities).
        upsample_mode: ``"nearest"`` (monodepth2) or ``"bilinear"``.
        channels: decoder channels per level, finest first, ``[16, 32, 64, 128, 256]`` as in
            monodepth2: one per input level, or one fewer, and then the finest level gets half
            the width of the next (the way the widths halve level by level), so one list fits
            every output stride: ``[32, 64, 128, 256, 512]`` becomes monodepth's six-level
            ``[16, 32, ..., 512]`` on a six-level (output stride 64) pyramid.
        use_skips: concatenate encoder levels (U-Net skips).
        head_sigmoid_start: ``None`` (monodepth2: the heads start near ``σ = 0.5``) or ``σ0``
            in (0, 1): every head's bias is shifted by ``logit(σ0)`` after the usual
            initialisation (no extra random draw), so the heads start near ``σ0`` and the depth
            ``1 / (a σ + b)`` near ``1 / (a σ0 + b)``. A named departure: with ``σ = 0.5`` the
            depth floor ``min_depth`` is only a factor 2 below the initial depth, and a
            monocular scale that stays near its start pins the near field there (issue 17).
    """

    def __init__(
        self,
        in_channels: Sequence[int],
        num_scales: int = 4,
        num_output_channels: int = 1,
        upsample_mode: str = "nearest",
        channels: Sequence[int] = DECODER_CHANNELS,
        use_skips: bool = True,
        head_sigmoid_start: float | None = None,
    ):
        super().__init__()
        in_channels, channels = [int(c) for c in in_channels], [int(c) for c in channels]
        levels = len(in_channels)
        if len(channels) == levels - 1 and channels:
            channels = [max(1, channels[0] // 2), *channels]
        if levels < 2 or len(channels) != levels:
            raise ValueError(
                f"the decoder needs one width per encoder level (at least two), got "
                f"in_channels={in_channels} and channels={channels}."
            )
        if not 1 <= num_scales <= levels:
            raise ValueError(f"num_scales must be between 1 and {levels}, got {num_scales}.")
        if upsample_mode not in ("nearest", "bilinear"):
            raise ValueError(
                f"upsample_mode must be 'nearest' or 'bilinear', got {upsample_mode!r}."
            )
        if num_output_channels < 1:
            raise ValueError(f"num_output_channels must be at least 1, got {num_output_channels}.")
        if head_sigmoid_start is not None and not 0.0 < head_sigmoid_start < 1.0:
            raise ValueError(f"head_sigmoid_start must lie in (0, 1), got {head_sigmoid_start}.")
        self.in_channels = in_channels
        self.channels = channels
        self.num_scales = num_scales
        self.num_output_channels = num_output_channels
        self.upsample_mode = upsample_mode
        self.use_skips = use_skips
        self.upconv0 = nn.ModuleList()
        self.upconv1 = nn.ModuleList()
        for i in range(levels):  # index i = decoder level i (resolution of encoder level i - 1)
            c_in = in_channels[-1] if i == levels - 1 else channels[i + 1]
            self.upconv0.append(ConvBlock(c_in, channels[i]))
            c_in = channels[i] + (in_channels[i - 1] if use_skips and i > 0 else 0)
            self.upconv1.append(ConvBlock(c_in, channels[i]))
        self.heads = nn.ModuleList(
            Conv3x3(channels[s], num_output_channels) for s in range(num_scales)
        )
        if head_sigmoid_start is not None:
            _shift_head_biases(self.heads, head_sigmoid_start)

    def _upsample(self, x: Tensor, size: torch.Size | None) -> Tensor:
        align = False if self.upsample_mode == "bilinear" else None
        if size is None:
            return F.interpolate(x, scale_factor=2.0, mode=self.upsample_mode, align_corners=align)
        if x.shape[-2:] == size:
            return x
        return F.interpolate(x, size=size, mode=self.upsample_mode, align_corners=align)

    def forward(self, features: list[Tensor]) -> list[Tensor]:
        """Sigmoid maps from the pyramid ``features`` (finest first, one per input level).

        Returns:
            ``num_scales`` tensors ``(B, num_output_channels, H / 2^s, W / 2^s)`` in (0, 1),
            index ``s`` = scale ``s`` (finest first), where ``H / 2`` is the size of ``features[0]``.
        """
        levels = len(self.in_channels)
        if len(features) != levels:
            raise ValueError(f"the decoder needs {levels} feature levels, got {len(features)}.")
        outputs: list[Tensor] = [features[0]] * self.num_scales  # placeholders, all replaced
        x = features[-1]
        for i in range(levels - 1, -1, -1):
            x = self.upconv0[i](x)
            skip = features[i - 1] if i > 0 else None
            x = self._upsample(x, skip.shape[-2:] if skip is not None else None)
            if self.use_skips and skip is not None:
                x = torch.cat([x, skip], 1)
            x = self.upconv1[i](x)
            if i < self.num_scales:
                outputs[i] = self._head(i, x)
        return outputs

    def _head(self, s: int, x: Tensor) -> Tensor:
        """Sigmoid head of scale ``s``, always in fp32.

        Under bf16/fp16 autocast a rounded logit ``x`` moves ``σ`` by ``(1 - σ)·|x|·2^-8``
        relatively, and depth ``1/(aσ+b)`` by about as much: ~1 % at KITTI depths
        (logits near -5). The head is one small conv, so it runs in fp32.
        """
        with torch.autocast(device_type=x.device.type, enabled=False):
            return torch.sigmoid(self.heads[s](x.float()))


def _shift_head_biases(heads: nn.Module, sigmoid_start: float) -> None:
    """Add ``logit(sigmoid_start)`` to the bias of every conv in ``heads``.

    A head whose input contributes ``z`` then gives ``σ(z + logit(σ0))``, i.e. ``σ0`` at ``z = 0``.
    """
    shift = math.log(sigmoid_start / (1.0 - sigmoid_start))
    with torch.no_grad():
        for conv in heads.modules():
            if isinstance(conv, nn.Conv2d) and conv.bias is not None:
                conv.bias.add_(shift)


@register_decoder("unet")
def unet(
    in_channels: list[int],
    num_scales: int = 4,
    num_output_channels: int = 1,
    upsample_mode: str = "nearest",
    channels: Sequence[int] = DECODER_CHANNELS,
    use_skips: bool = True,
    head_sigmoid_start: float | None = None,
) -> DepthDecoder:
    """Builder for :class:`DepthDecoder` (config ``model.decoder: unet``, args in ``model.decoder_args``)."""
    return DepthDecoder(
        in_channels, num_scales, num_output_channels, upsample_mode, channels, use_skips,
        head_sigmoid_start,
    )
