"""ResNet feature-pyramid encoders (monodepth2's ``ResnetEncoder`` on torchvision ResNets).

The encoder returns five feature maps, finest first: after ``relu`` (stride 2), ``layer1``
(4), ``layer2`` (8), ``layer3`` (16) and ``layer4`` (32). With ``output_stride`` 16 or 8
(ResNet-50 only) the last one or two levels keep the resolution of the level before them
and use dilated convolutions instead (torchvision's ``replace_stride_with_dilation``).

The networks themselves are torchvision's; what is written here is what torchvision does
not do: the pyramid outputs, input normalisation, multi-frame input (monodepth2's
``resnet_multiimage_input``) and loading weights only from files already on disk —
nothing is ever downloaded.
"""

from __future__ import annotations

import os
from pathlib import Path
from urllib.parse import urlparse

import torch
import torchvision.models as tvm
from torch import Tensor, nn

from depthstream.models.registry import register_encoder

_ARCHS = {
    18: (tvm.resnet18, tvm.ResNet18_Weights.IMAGENET1K_V1),
    34: (tvm.resnet34, tvm.ResNet34_Weights.IMAGENET1K_V1),
    50: (tvm.resnet50, tvm.ResNet50_Weights.IMAGENET1K_V1),
}
# The statistics the weights were trained with, from torchvision's own preset
# ((0.485, 0.456, 0.406) / (0.229, 0.224, 0.225)); monodepth2 rounds them to 0.45 / 0.225.
_PRESET = tvm.ResNet18_Weights.IMAGENET1K_V1.transforms()
IMAGENET_MEAN: tuple[float, ...] = tuple(_PRESET.mean)
IMAGENET_STD: tuple[float, ...] = tuple(_PRESET.std)
_DILATION = {32: [False, False, False], 16: [False, False, True], 8: [False, True, True]}


def imagenet_weights_path(num_layers: int) -> Path:
    """Where torch's hub cache keeps torchvision's ImageNet weights of ResNet-``num_layers``.

    ``torch.hub.get_dir()/checkpoints/<file name of the weight enum's url>``, e.g.
    ``~/.cache/torch/hub/checkpoints/resnet18-f37072fd.pth`` (``$TORCH_HOME`` moves it).
    """
    if num_layers not in _ARCHS:
        raise ValueError(f"ResNet depth must be one of {sorted(_ARCHS)}, got {num_layers}.")
    url = _ARCHS[num_layers][1].url
    return Path(torch.hub.get_dir()) / "checkpoints" / os.path.basename(urlparse(url).path)


def resolve_pretrained(pretrained: str, num_layers: int) -> Path | None:
    """The weights file that ``pretrained`` names for ResNet-``num_layers``, or ``None``.

    Args:
        pretrained: ``"none"`` (gives ``None``), ``"imagenet"`` (torchvision's
            ``ResNet<N>_Weights.IMAGENET1K_V1`` file, only if it already is in the torch hub
            cache, see :func:`imagenet_weights_path`) or the path of a state-dict file.
        num_layers: 18, 34 or 50.

    Raises:
        FileNotFoundError: the file is not there; the message says where to put it.
    """
    if pretrained == "none":
        return None
    if pretrained == "imagenet":
        path = imagenet_weights_path(num_layers)
        if not path.is_file():
            url = _ARCHS[num_layers][1].url
            raise FileNotFoundError(
                f"ImageNet weights for resnet{num_layers} are not in the torch hub cache: put "
                f"{url} at '{path}' (or point TORCH_HOME elsewhere), or set model.pretrained to the "
                f"path of a torchvision state-dict file, or to none; nothing is downloaded."
            )
        return path
    path = Path(pretrained).expanduser()
    if not path.is_file():
        raise FileNotFoundError(
            f"pretrained weights file '{path}' does not exist (model.pretrained must be none, "
            f"imagenet or the path of a torchvision state-dict file)."
        )
    return path


def load_state_dict_file(path: str | Path) -> dict[str, Tensor]:
    """Read a state dict (``{name: tensor}``, optionally under ``"state_dict"``) without pickled code.

    Raises:
        ValueError: naming the file, when it is not a readable state dict.
    """
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # noqa: BLE001 - every unreadable file gets the same clear message
        raise ValueError(f"weights file '{path}' is not a readable state dict: {err}") from None
    if isinstance(state, dict) and isinstance(state.get("state_dict"), dict):
        state = state["state_dict"]
    if not isinstance(state, dict) or not all(isinstance(v, Tensor) for v in state.values()):
        raise ValueError(f"weights file '{path}' does not hold a state dict of tensors.")
    return dict(state)


class ResnetEncoder(nn.Module):
    """ResNet-18/34/50 feature pyramid (monodepth2 ``ResnetEncoder``), ImageNet-normalised.

    Args:
        num_layers: 18, 34 or 50.
        pretrained: ``"none"``, ``"imagenet"`` or a local torchvision state-dict file; see
            :func:`resolve_pretrained`. Never downloads.
        num_input_images: ``N`` frames concatenated on channels; the first convolution's
            pretrained weights are repeated ``N`` times and divided by ``N`` (monodepth2's
            ``resnet_multiimage_input``), so ``N`` copies of one image give the single-image
            features.
        output_stride: 32, 16 or 8; below 32 only for ResNet-50 (torchvision supports
            dilation only in bottleneck blocks).

    Attributes:
        num_ch_enc: channels of the five levels: ``[64, 64, 128, 256, 512]`` (18/34) or
            ``[64, 256, 512, 1024, 2048]`` (50).
        strides: the stride of each level with respect to the input.
    """

    def __init__(
        self,
        num_layers: int = 18,
        pretrained: str = "none",
        num_input_images: int = 1,
        output_stride: int = 32,
    ):
        super().__init__()
        if num_layers not in _ARCHS:
            raise ValueError(f"ResNet depth must be one of {sorted(_ARCHS)}, got {num_layers}.")
        if output_stride not in _DILATION:
            raise ValueError(f"output_stride must be 32, 16 or 8, got {output_stride}.")
        if output_stride != 32 and num_layers != 50:
            raise ValueError(
                f"output_stride {output_stride} needs dilated convolutions, which torchvision's "
                f"resnet{num_layers} (basic blocks) does not support; use resnet50 or output_stride 32."
            )
        if num_input_images < 1:
            raise ValueError(f"num_input_images must be at least 1, got {num_input_images}.")
        build, _ = _ARCHS[num_layers]
        net = build(weights=None, replace_stride_with_dilation=_DILATION[output_stride])
        if num_input_images > 1:
            net.conv1 = nn.Conv2d(
                3 * num_input_images, 64, kernel_size=7, stride=2, padding=3, bias=False
            )
        path = resolve_pretrained(pretrained, num_layers)
        if path is not None:
            _load_into(
                net, load_state_dict_file(path), num_input_images, f"resnet{num_layers}", path
            )
        # the classifier is never used; dropping it keeps every parameter trained (DDP-safe)
        self.conv1, self.bn1, self.relu, self.maxpool = net.conv1, net.bn1, net.relu, net.maxpool
        self.layer1, self.layer2, self.layer3, self.layer4 = (
            net.layer1,
            net.layer2,
            net.layer3,
            net.layer4,
        )
        self.num_layers = num_layers
        self.num_input_images = num_input_images
        self.output_stride = output_stride
        self.num_ch_enc = [64, 64, 128, 256, 512] if num_layers < 50 else [64, 256, 512, 1024, 2048]
        self.strides = [2, 4, 8, min(16, output_stride), output_stride]
        mean = torch.tensor(IMAGENET_MEAN * num_input_images).view(1, -1, 1, 1)
        std = torch.tensor(IMAGENET_STD * num_input_images).view(1, -1, 1, 1)
        self.register_buffer("mean", mean, persistent=False)
        self.register_buffer("std", std, persistent=False)

    def forward(self, images: Tensor) -> list[Tensor]:
        """Five feature maps of ``images`` ``(B, 3N, H, W)`` in [0, 1], finest first.

        Returns:
            ``[(B, C_i, H / s_i, W / s_i)]`` with ``C_i = num_ch_enc[i]``, ``s_i = strides[i]``.
        """
        x = (images - self.mean) / self.std
        f0 = self.relu(self.bn1(self.conv1(x)))
        f1 = self.layer1(self.maxpool(f0))
        f2 = self.layer2(f1)
        f3 = self.layer3(f2)
        f4 = self.layer4(f3)
        return [f0, f1, f2, f3, f4]


def _load_into(
    net: nn.Module, state: dict[str, Tensor], num_input_images: int, arch: str, path: Path
) -> None:
    """Load a torchvision ResNet state dict into ``net``, repeating conv1 for ``N`` frames.

    The classifier (``fc.*``) may be absent or of another size; every other key must match.
    """
    conv1 = state.get("conv1.weight")
    if conv1 is not None and num_input_images > 1 and conv1.shape[1] == 3:
        state["conv1.weight"] = torch.cat([conv1] * num_input_images, 1) / num_input_images
    state = {k: v for k, v in state.items() if not k.startswith("fc.")}
    own = {k: v for k, v in net.state_dict().items() if not k.startswith("fc.")}
    missing = [k for k in own if k not in state]
    unexpected = [k for k in state if k not in own]
    wrong = [k for k in state if k in own and state[k].shape != own[k].shape]
    if missing or unexpected or wrong:
        parts = [
            f"{what}: {', '.join(keys[:4])}{' ...' if len(keys) > 4 else ''}"
            for what, keys in (
                ("missing", missing),
                ("unexpected", unexpected),
                ("wrong shape", wrong),
            )
            if keys
        ]
        raise ValueError(f"weights file '{path}' does not match {arch} ({'; '.join(parts)}).")
    net.load_state_dict(state, strict=False)


@register_encoder("resnet18")
def resnet18(
    pretrained: str = "none", num_input_images: int = 1, output_stride: int = 32
) -> ResnetEncoder:
    """Builder: ResNet-18 pyramid, ``num_ch_enc = [64, 64, 128, 256, 512]``."""
    return ResnetEncoder(18, pretrained, num_input_images, output_stride)


@register_encoder("resnet34")
def resnet34(
    pretrained: str = "none", num_input_images: int = 1, output_stride: int = 32
) -> ResnetEncoder:
    """Builder: ResNet-34 pyramid, ``num_ch_enc = [64, 64, 128, 256, 512]``."""
    return ResnetEncoder(34, pretrained, num_input_images, output_stride)


@register_encoder("resnet50")
def resnet50(
    pretrained: str = "none", num_input_images: int = 1, output_stride: int = 32
) -> ResnetEncoder:
    """Builder: ResNet-50 pyramid, ``num_ch_enc = [64, 256, 512, 1024, 2048]``; OS 32/16/8."""
    return ResnetEncoder(50, pretrained, num_input_images, output_stride)
