"""The endoscopic paper's DepthNet, as an encoder and a decoder for :class:`DepthNet`.

Zhang et al. 2023, "Depth estimation network" / "Structure of network" (Fig. 2):

* encoder ``endo_resnet18``: an initial block (3×3 conv with 64 filters, batch norm,
  leaky ReLU of slope 0.01), the spatial attention module
  (:class:`~depthstream.models.bottlenecks.nonlocal_attention.SpatialAttention`), max
  pooling, then the four stages of ResNet basic blocks of ResNet-18 — a five-level
  pyramid ``[64, 64, 128, 256, 512]`` at strides ``2 … 32``, finest first;
* decoder ``endo``: monodepth2's up-convolution decoder (each block 3×3 conv, ELU, ×2
  upsampling, skip concatenation from encoder level ``i`` to decoder level ``n − i``,
  3×3 conv, ELU) with an output at *every* decoder level for the inter-layer loss
  (eq. 12, ``n = 5``), each head "two layers interleaved by C3×3 and ELU, and finally
  Sigmoid": 3×3 conv, ELU, 3×3 conv, sigmoid.

``build_depth_net(ModelConfig(encoder="endo_resnet18", decoder="endo", num_scales=5))``
is the paper's network.

Choices where the paper is silent (its cited source is monodepth2 / AF-SfMLearner):

* the initial 3×3 conv has stride 2 (ResNet-18's ``conv1`` stride), so the pyramid has the
  usual strides and decoder;
* ResNet-18 weights (``pretrained``: ``"none"``, ``"imagenet"`` from the torch hub cache, or a
  torchvision state-dict file; never downloaded) fill the four ResNet stages; the
  initial block (3×3 instead of the 7×7 ``conv1``) and the attention start from scratch;
* the paper's text says "four" decoder blocks but uses ``n = 5`` decoder levels in the
  inter-layer loss; monodepth2 (which it follows) has five, and so do we;
* the :class:`EndoDecoder` head width, activation and initialisation are parameters so the
  appearance and correspondence modules (AF-SfMLearner's ``TransformDecoder`` — tanh — and
  ``PositionDecoder`` — linear, near-zero init) reuse the same decoder.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torchvision.models as tvm
from torch import Tensor, nn

from depthstream.models.bottlenecks.nonlocal_attention import SpatialAttention
from depthstream.models.decoders import DECODER_CHANNELS, Conv3x3, DepthDecoder
from depthstream.models.encoders import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    load_state_dict_file,
    resolve_pretrained,
)
from depthstream.models.registry import register_decoder, register_encoder

_ACTIVATIONS = {"sigmoid": torch.sigmoid, "tanh": torch.tanh, "none": lambda x: x}


class EndoResNetEncoder(nn.Module):
    """Initial block + spatial attention + max-pool + ResNet-18 stages → five features.

    Args:
        pretrained: ``"none"``, ``"imagenet"`` or the path of a torchvision ``resnet18``
            state dict (read with ``weights_only=True``); fills ``layer1 … layer4``.
        num_input_images: ``N`` frames concatenated on channels (the motion module of the
            paper uses this encoder without attention on frame pairs).
        attention: include the spatial attention module after the initial block.
        attention_pool: max-pooling factor inside the attention (see
            :class:`SpatialAttention`).

    Attributes:
        num_ch_enc: ``[64, 64, 128, 256, 512]``.
    """

    def __init__(
        self,
        pretrained: str = "none",
        num_input_images: int = 1,
        attention: bool = True,
        attention_pool: int = 2,
    ):
        super().__init__()
        if num_input_images < 1:
            raise ValueError(f"num_input_images must be at least 1, got {num_input_images}.")
        resnet = tvm.resnet18(weights=None)
        path = resolve_pretrained(pretrained, 18)
        if path is not None:
            _load_resnet_stages(resnet, load_state_dict_file(path), path)
        self.init_block = nn.Sequential(
            nn.Conv2d(3 * num_input_images, 64, 3, stride=2, padding=1, bias=False),
            nn.BatchNorm2d(64),
            nn.LeakyReLU(0.01, inplace=True),
        )
        self.attention = SpatialAttention(64, pool=attention_pool) if attention else nn.Identity()
        self.maxpool = resnet.maxpool
        self.layer1, self.layer2, self.layer3, self.layer4 = (
            resnet.layer1,
            resnet.layer2,
            resnet.layer3,
            resnet.layer4,
        )
        self.num_input_images = num_input_images
        self.num_ch_enc = [64, 64, 128, 256, 512]
        self.strides = [2, 4, 8, 16, 32]
        self.register_buffer(
            "mean",
            torch.tensor(IMAGENET_MEAN * num_input_images).view(1, -1, 1, 1),
            persistent=False,
        )
        self.register_buffer(
            "std", torch.tensor(IMAGENET_STD * num_input_images).view(1, -1, 1, 1), persistent=False
        )

    def forward(self, images: Tensor) -> list[Tensor]:
        """Five feature maps of ``images`` ``(B, 3N, H, W)`` in [0, 1], finest first.

        Returns:
            ``[(B, 64, H/2, W/2), (B, 64, H/4, W/4), (B, 128, H/8, W/8), (B, 256, H/16, W/16),
            (B, 512, H/32, W/32)]``.
        """
        x = (images - self.mean) / self.std
        f0 = self.attention(self.init_block(x))
        f1 = self.layer1(self.maxpool(f0))
        f2 = self.layer2(f1)
        f3 = self.layer3(f2)
        f4 = self.layer4(f3)
        return [f0, f1, f2, f3, f4]


def _load_resnet_stages(resnet: nn.Module, state: dict[str, Tensor], path) -> None:
    """Load ``layer1 … layer4`` of a torchvision ResNet-18 state dict into ``resnet``.

    ``conv1``/``bn1`` (replaced by the 3×3 initial block) and ``fc`` are ignored; every
    stage key must be present with the right shape.
    """
    own = {k: v for k, v in resnet.state_dict().items() if k.startswith("layer")}
    missing = [k for k in own if k not in state]
    wrong = [k for k in own if k in state and state[k].shape != own[k].shape]
    if missing or wrong:
        keys = missing or wrong
        what = "missing" if missing else "wrong shape"
        raise ValueError(
            f"weights file '{path}' does not match resnet18 ({what}: {', '.join(keys[:4])}{' ...' if len(keys) > 4 else ''})."
        )
    resnet.load_state_dict({k: state[k] for k in own}, strict=False)


class EndoDecoder(DepthDecoder):
    """monodepth2's decoder with an output head at every one of its ``num_scales`` levels.

    Args:
        in_channels: channels of the five encoder levels, finest first.
        num_scales: output levels (1–5); level ``s`` has resolution ``H / 2^s``.
        num_output_channels: channels per head (1: disparity, 3: appearance flow, 2: flow).
        activation: ``"sigmoid"`` (depth), ``"tanh"`` (appearance flow) or ``"none"`` (flow).
        head_layers: 2 — 3×3 conv, ELU, 3×3 conv (the paper's output layer); 1 — a single
            3×3 conv (monodepth2 / AF-SfMLearner heads).
        head_init_std: if set, the last conv of each head starts with weights
            ``N(0, head_init_std²)`` and zero bias (AF-SfMLearner's flow head uses 1e-5).
        upsample_mode, channels: as :class:`~depthstream.models.decoders.DepthDecoder`.
    """

    def __init__(
        self,
        in_channels: Sequence[int],
        num_scales: int = 5,
        num_output_channels: int = 1,
        activation: str = "sigmoid",
        head_layers: int = 2,
        head_init_std: float | None = None,
        upsample_mode: str = "nearest",
        channels: Sequence[int] = DECODER_CHANNELS,
    ):
        super().__init__(
            in_channels, num_scales, num_output_channels, upsample_mode, channels, use_skips=True
        )
        if activation not in _ACTIVATIONS:
            raise ValueError(
                f"activation must be one of {sorted(_ACTIVATIONS)}, got {activation!r}."
            )
        if head_layers not in (1, 2):
            raise ValueError(f"head_layers must be 1 or 2, got {head_layers}.")
        self.activation = activation
        heads = []
        for s in range(num_scales):
            c = self.channels[s]
            last = Conv3x3(c, num_output_channels)
            if head_init_std is not None:
                nn.init.normal_(last[1].weight, 0.0, head_init_std)
                nn.init.zeros_(last[1].bias)
            heads.append(
                nn.Sequential(Conv3x3(c, c), nn.ELU(inplace=True), last)
                if head_layers == 2
                else last
            )
        self.heads = nn.ModuleList(heads)

    def _head(self, s: int, x: Tensor) -> Tensor:
        """Head of level ``s`` followed by ``activation`` (the trunk is :class:`DepthDecoder`'s;
        the sigmoid head keeps its fp32 handling under autocast)."""
        if self.activation == "sigmoid":
            return super()._head(s, x)
        return _ACTIVATIONS[self.activation](self.heads[s](x))


@register_encoder("endo_resnet18")
def endo_resnet18(
    pretrained: str = "none",
    num_input_images: int = 1,
    attention: bool = True,
    attention_pool: int = 2,
) -> EndoResNetEncoder:
    """Builder for :class:`EndoResNetEncoder` (``model.encoder: endo_resnet18``)."""
    return EndoResNetEncoder(pretrained, num_input_images, attention, attention_pool)


@register_decoder("endo")
def endo(
    in_channels: list[int],
    num_scales: int = 5,
    head_layers: int = 2,
    upsample_mode: str = "nearest",
    channels: Sequence[int] = DECODER_CHANNELS,
) -> EndoDecoder:
    """Builder for the paper's depth decoder: sigmoid disparity at every level (``model.decoder: endo``)."""
    return EndoDecoder(
        in_channels, num_scales, 1, "sigmoid", head_layers, None, upsample_mode, channels
    )
