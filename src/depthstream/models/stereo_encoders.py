"""ResNet-50 encoders of "Unsupervised Monocular Depth Estimation Using Atrous Convolutions".

Two encoders, both with a variable output stride (section 3.3, Table D.1), atrous rates
inside the ResNet blocks (Table D.5) and an optional ASPP after ResNet block 1 (section
4.5, Table D.4):

* ``resnet50_os`` — torchvision's ResNet-50 (:class:`~depthstream.models.encoders.ResnetEncoder`,
  ImageNet-normalised input, optional ImageNet weights from a local file).
* ``godard_resnet50`` — the ResNet-50 of Godard et al. 2017 (monodepth's ``build_resnet50``),
  which the paper found necessary (section 4.1): no batch normalisation, biases and ELU
  after every convolution, and in each of the four ResNet blocks (stages) the stride sits
  on the 3×3 convolution of the *last* bottleneck unit (monodepth's ``resblock`` runs
  ``num_blocks - 1`` units with stride 1, then one with stride 2), where torchvision puts
  it on the 3×3 convolution of the *first* unit. That is the paper's "switching the order
  of convolutions with stride = 1 and stride = 2 inside a ResNet block". It is trained
  from scratch (Xavier-uniform weights, zero biases: TensorFlow-slim's defaults) on raw
  ``[0, 1]`` images. The paper's third difference, nearest-neighbour upsampling, is the
  decoder's: use it with ``decoder_args: {upsample_mode: nearest}`` (the ``unet``
  decoder's default) and ``num_output_channels: 2`` for the left and right disparities.

Output stride (the paper's and its authors' code's convention). The stem (7×7 conv,
stride 2, then a stride-2 3×3 max-pool) is followed by four stages whose strides are

====  ================  ================================================
 OS   stage strides     note
====  ================  ================================================
 64   2, 2, 2, 2        Godard et al.'s default (every block strides)
 32   1, 2, 2, 2        torchvision's ResNet-50
 16   1, 2, 2, 1
  8   1, 2, 1, 1
====  ================  ================================================

Where a stride is removed, ``resnet50_os`` dilates the following 3×3 convolutions instead
(torchvision's ``replace_stride_with_dilation``, as DeepLab does); ``godard_resnet50``
just removes it, as the paper's authors did, unless ``dilate=True``.

Feature pyramid (finest first, as the ``unet`` decoder takes it; the decoder upsamples each
level to the size of the next skip): five levels, six at output stride 64:

====  ===================================================  ========================  ================================
 OS   levels                                               strides                   channels
====  ===================================================  ========================  ================================
 64   stem, max-pool, stage 1, stage 2, stage 3, stage 4     2, 4, 8, 16, 32, 64       64, 64, 256, 512, 1024, 2048
 32   stem, stage 1, stage 2, stage 3, stage 4               2, 4, 8, 16, 32           64, 256, 512, 1024, 2048
 16   stem, stage 1, stage 2, stage 3, stage 4               2, 4, 8, 16, 16           64, 256, 512, 1024, 2048
  8   stem, stage 1, stage 2, stage 3, stage 4               2, 4, 8, 8, 8             64, 256, 512, 1024, 2048
====  ===================================================  ========================  ================================

At OS 64 this is monodepth's own pyramid: its decoder has six levels (``iconv6`` … ``iconv1``,
skips at strides 2, 4, 8, 16 and 32), so the ``unet`` decoder gets six widths there
(``[16, 32, 64, 128, 256, 512]`` for monodepth's); its output scale ``s`` stays at
``H / 2^s`` for every output stride.

Atrous rates inside the blocks (Table D.5, ``block_rates``, e.g. ``[1, 2, 1, 2]``): one rate
per stage, multiplying the dilation of the stage's *main* convolution, the 3×3 convolution
of the unit that carries (or, at a lower output stride, would carry) the stage's stride —
the last unit in ``godard_resnet50`` (the authors' code), the first in ``resnet50_os``. It
adds no parameters.

"The authors' code" above is the paper authors' PyTorch port of monodepth (package
``monolab``: ``networks/resnet.py``, ``networks/deeplab/aspp.py``), read for the choices the
paper leaves open.

Shortcuts: monodepth's ``resconv`` decides ``do_proj = tf.shape(x)[3] != num_layers or
stride == 2``. In TensorFlow 1 that compares a symbolic tensor with a Python int, which is
always true (read as values, it would compare the channels with ``num_layers`` instead of
``4 * num_layers``, also true for all but stage 1's first unit, which projects anyway), so
in the network Godard et al. trained *every* unit has a 1×1 projection shortcut. That is where the paper's footnote-1 count of
58.4 M parameters (not the 48 M Godard et al. state) comes from, and why Table D.1 gives
58.4 M at every output stride. ``godard_resnet50`` does the same by default
(``always_project=True``); ``always_project=False`` keeps identity shortcuts where the
channels and resolution allow (what the authors' port computes at run time). With every
unit projecting, ``godard_resnet50`` at output stride 32 + the ``aspp`` bottleneck with
``n`` rate-1 modules + the ``unet`` decoder with two disparity heads has the parameter
counts of Table D.3 (44.1 M for ``n = 1`` ... 72.8 M for ``n = 7``) and, with
``aspp_after="block1"`` added, Table D.4's 60.7 M. (The no-ASPP baseline's 58.4 M is
monodepth's own, larger decoder: 38.0 M encoder + 20.4 M.)

ASPP after block 1 (``aspp_after="block1"``, Figure A.1): an :class:`~depthstream.models.bottlenecks.aspp.ASPP`
with 256 output channels (``aspp_args`` sets its rates etc.) runs on the output of stage 1
and stages 2–4 run on its output; the pyramid's skip keeps stage 1's own output (as in the
authors' code).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from torch import Tensor, nn

from depthstream.models.bottlenecks.aspp import ASPP
from depthstream.models.encoders import ResnetEncoder
from depthstream.models.registry import register_encoder

STAGE_STRIDES: dict[int, tuple[int, int, int, int]] = {
    64: (2, 2, 2, 2),
    32: (1, 2, 2, 2),
    16: (1, 2, 2, 1),
    8: (1, 2, 1, 1),
}
RESNET50_UNITS = (3, 4, 6, 3)
RESNET50_PLANES = (64, 128, 256, 512)
_ASPP_PLACES = ("none", "block1")


def _check_output_stride(output_stride: int) -> int:
    if output_stride not in STAGE_STRIDES:
        raise ValueError(
            f"output_stride must be one of {sorted(STAGE_STRIDES)}, got {output_stride}."
        )
    return int(output_stride)


def _check_block_rates(block_rates: Sequence[int] | None) -> list[int]:
    """The four per-stage atrous rates (Table D.5 notation), ``[1, 1, 1, 1]`` when ``None``."""
    if block_rates is None:
        return [1, 1, 1, 1]
    rates = [int(r) for r in block_rates]
    if len(rates) != 4 or any(r < 1 for r in rates):
        raise ValueError(
            f"block_rates must be four positive integers (one per ResNet block), got {list(block_rates)}."
        )
    return rates


def _block1_aspp(
    aspp_after: str, aspp_args: Mapping[str, Any] | None, channels: int
) -> ASPP | None:
    """The ASPP placed after ResNet block 1, or ``None`` (``aspp_after="none"``)."""
    if aspp_after not in _ASPP_PLACES:
        raise ValueError(f"aspp_after must be one of {list(_ASPP_PLACES)}, got {aspp_after!r}.")
    args = dict(aspp_args or {})
    if aspp_after == "none":
        if args:
            raise ValueError(
                "aspp_args is set but aspp_after is 'none'; set aspp_after: block1 or drop aspp_args."
            )
        return None
    if args.setdefault("out_channels", channels) != channels:
        raise ValueError(
            f"an ASPP after block 1 feeds block 2, which takes {channels} channels; got aspp_args.out_channels={args['out_channels']}."
        )
    return ASPP(channels, **args)


def _pyramid_strides(stage_strides: Sequence[int]) -> list[int]:
    """Strides of the pyramid levels (see the module docstring's table)."""
    cumulative, s = [], 4
    for stride in stage_strides:
        s *= stride
        cumulative.append(s)
    if stage_strides[0] == 2:  # stem, max-pool, stages 1-4
        return [2, 4, *cumulative]
    return [2, *cumulative]


def _select_levels(
    stem: Tensor, pooled: Tensor, stages: Sequence[Tensor], layer1_strided: bool
) -> list[Tensor]:
    """The pyramid levels from the stem, max-pool and four stage outputs (six with a
    strided stage 1, i.e. output stride 64; else five)."""
    if layer1_strided:
        return [stem, pooled, *stages]
    return [stem, *stages]
def _pyramid_channels(layer1_strided: bool) -> list[int]:
    """Channels of the returned levels (see :func:`_select_levels`)."""
    return [64, 64, 256, 512, 1024, 2048] if layer1_strided else [64, 256, 512, 1024, 2048]


def _record_pyramid(
    encoder: nn.Module, output_stride: int, rates: list[int], aspp_after: str, stage_strides: Sequence[int]
) -> None:
    """Set the attributes both ResNet-50 encoders expose: ``output_stride``, ``block_rates``,
    ``aspp_after``, the pyramid's ``strides`` and ``num_ch_enc``."""
    encoder.output_stride = output_stride
    encoder.block_rates = rates
    encoder.aspp_after = aspp_after
    encoder._layer1_strided = stage_strides[0] == 2
    encoder.strides = _pyramid_strides(stage_strides)
    encoder.num_ch_enc = _pyramid_channels(encoder._layer1_strided)


def _run_stages(encoder: nn.Module, stem: Tensor) -> list[Tensor]:
    """Max-pool, the four ResNet stages (ASPP after stage 1 when the encoder has one), and
    the pyramid levels; shared by both ResNet-50 encoders."""
    pooled = encoder.maxpool(stem)
    f1 = encoder.layer1(pooled)
    f2 = encoder.layer2(f1 if encoder.aspp is None else encoder.aspp(f1))
    f3 = encoder.layer3(f2)
    f4 = encoder.layer4(f3)
    return _select_levels(stem, pooled, (f1, f2, f3, f4), encoder._layer1_strided)




class DilatedResnet50Encoder(ResnetEncoder):
    """torchvision ResNet-50 with output stride 8, 16, 32 or 64, block rates and ASPP after block 1.

    A :class:`~depthstream.models.encoders.ResnetEncoder` (same weights, same ImageNet input
    normalisation); OS 64 additionally strides stage 1 (its first unit's 3×3 convolution and
    projection shortcut), so every ResNet block halves the resolution as in Godard et al.

    Args:
        pretrained: ``"none"``, ``"imagenet"`` (only from the torch hub cache) or the path of a
            torchvision ResNet-50 state-dict file; never downloads.
        num_input_images: frames concatenated on channels.
        output_stride: 8, 16, 32 or 64.
        block_rates: four atrous rates for the stages' main convolutions (Table D.5).
        aspp_after: ``"none"`` or ``"block1"``.
        aspp_args: :class:`~depthstream.models.bottlenecks.aspp.ASPP` arguments for ``"block1"``.

    Attributes:
        num_ch_enc, strides: channels and strides of the levels (module docstring).
    """

    def __init__(
        self,
        pretrained: str = "none",
        num_input_images: int = 1,
        output_stride: int = 32,
        block_rates: Sequence[int] | None = None,
        aspp_after: str = "none",
        aspp_args: Mapping[str, Any] | None = None,
    ):
        output_stride = _check_output_stride(output_stride)
        rates = _check_block_rates(block_rates)
        aspp = _block1_aspp(aspp_after, aspp_args, 256)
        super().__init__(50, pretrained, num_input_images, output_stride=min(output_stride, 32))
        stage_strides = STAGE_STRIDES[output_stride]
        if stage_strides[0] == 2:
            first = self.layer1[0]
            first.conv2.stride = (2, 2)
            first.downsample[0].stride = (2, 2)
        for layer, rate in zip(
            (self.layer1, self.layer2, self.layer3, self.layer4), rates, strict=True
        ):
            main = layer[0].conv2  # the 3x3 convolution that carries the stage's stride
            d = main.dilation[0] * rate
            main.dilation, main.padding = (d, d), (d, d)
        self.aspp = aspp
        _record_pyramid(self, output_stride, rates, aspp_after, stage_strides)

    def forward(self, images: Tensor) -> list[Tensor]:
        """The feature pyramid of ``images`` ``(B, 3N, H, W)`` in [0, 1], finest first.

        Returns:
            ``[(B, num_ch_enc[i], H / strides[i], W / strides[i])]``.
        """
        x = (images - self.mean) / self.std
        stem = self.relu(self.bn1(self.conv1(x)))
        return _run_stages(self, stem)


class GodardBottleneck(nn.Module):
    """monodepth's ``resconv``: ``ELU(conv3(ELU(conv2(ELU(conv1(x))))) + shortcut(x))``.

    ``conv1`` 1×1 (``C_in → planes``), ``conv2`` 3×3 with the unit's stride and dilation,
    ``conv3`` 1×1 (``planes → 4 planes``, no activation), all with biases and no BN. The
    shortcut is a 1×1 convolution with the unit's stride; with ``always_project=False``
    only where the channels change or the unit strides, the identity otherwise (see the
    module docstring: monodepth's ``do_proj`` is true for every unit).

    Shapes:
        ``(B, C_in, H, W) → (B, 4 planes, H / stride, W / stride)``.
    """

    def __init__(
        self,
        in_channels: int,
        planes: int,
        stride: int = 1,
        dilation: int = 1,
        always_project: bool = True,
    ):
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, planes, 1)
        self.conv2 = nn.Conv2d(
            planes, planes, 3, stride=stride, padding=dilation, dilation=dilation
        )
        self.conv3 = nn.Conv2d(planes, 4 * planes, 1)
        project = always_project or in_channels != 4 * planes or stride == 2
        self.shortcut = nn.Conv2d(in_channels, 4 * planes, 1, stride=stride) if project else None
        self.elu = nn.ELU()

    def forward(self, x: Tensor) -> Tensor:
        """The unit's output ``(B, 4 planes, H / stride, W / stride)``."""
        out = self.conv3(self.elu(self.conv2(self.elu(self.conv1(x)))))
        return self.elu(out + (x if self.shortcut is None else self.shortcut(x)))


class GodardResnet50Encoder(nn.Module):
    """Godard et al.'s ResNet-50 (monodepth ``build_resnet50``), BN-free, variable output stride.

    Args:
        num_input_images: frames concatenated on channels (monodepth's ``do_stereo`` feeds 2).
        output_stride: 8, 16, 32 or 64 (64: monodepth).
        block_rates: four atrous rates for the 3×3 convolution of each stage's last unit
            (Table D.5; the paper authors' ``resblock`` dilation).
        dilate: where the output stride removes a stage's stride, double the dilation of all
            later 3×3 convolutions (DeepLab); False (default) just removes the stride, as the
            paper's authors did for Table D.1.
        aspp_after: ``"none"`` or ``"block1"``.
        aspp_args: :class:`~depthstream.models.bottlenecks.aspp.ASPP` arguments for ``"block1"``
            (its BN is on unless ``use_bn: false``).
        always_project: a projection shortcut in every unit, as monodepth builds it (module
            docstring); False: identity shortcuts where shapes allow.

    Attributes:
        num_ch_enc, strides: channels and strides of the levels (module docstring).
    """

    def __init__(
        self,
        num_input_images: int = 1,
        output_stride: int = 64,
        block_rates: Sequence[int] | None = None,
        dilate: bool = False,
        aspp_after: str = "none",
        aspp_args: Mapping[str, Any] | None = None,
        always_project: bool = True,
    ):
        super().__init__()
        output_stride = _check_output_stride(output_stride)
        rates = _check_block_rates(block_rates)
        if num_input_images < 1:
            raise ValueError(f"num_input_images must be at least 1, got {num_input_images}.")
        stage_strides = STAGE_STRIDES[output_stride]
        self.conv1 = nn.Conv2d(3 * num_input_images, 64, 7, stride=2, padding=3)
        self.elu = nn.ELU()
        # monodepth's maxpool: zero padding (tf.pad), then a VALID 3x3 / stride-2 max-pool
        self.maxpool = nn.Sequential(nn.ZeroPad2d(1), nn.MaxPool2d(3, stride=2))
        stages, in_channels, dilation = [], 64, 1
        for planes, units, stride, rate in zip(
            RESNET50_PLANES, RESNET50_UNITS, stage_strides, rates, strict=True
        ):
            stage = [
                GodardBottleneck(
                    in_channels if i == 0 else 4 * planes, planes, 1, dilation, always_project
                )
                for i in range(units - 1)
            ]
            stage.append(
                GodardBottleneck(4 * planes, planes, stride, dilation * rate, always_project)
            )
            stages.append(nn.Sequential(*stage))
            in_channels = 4 * planes
            if dilate and stride == 1:
                dilation *= 2
        self.layer1, self.layer2, self.layer3, self.layer4 = stages
        for m in self.modules():  # TensorFlow-slim's conv2d defaults, as monodepth trains
            if isinstance(m, nn.Conv2d):
                nn.init.xavier_uniform_(m.weight)
                nn.init.zeros_(m.bias)
        self.aspp = _block1_aspp(aspp_after, aspp_args, 256)  # initialised as DeepLab does
        self.num_input_images = num_input_images
        self.dilate = dilate
        self.always_project = always_project
        _record_pyramid(self, output_stride, rates, aspp_after, stage_strides)

    def forward(self, images: Tensor) -> list[Tensor]:
        """The feature pyramid of ``images`` ``(B, 3N, H, W)`` in [0, 1] (not normalised), finest first.

        Returns:
            ``[(B, num_ch_enc[i], H / strides[i], W / strides[i])]``.
        """
        stem = self.elu(self.conv1(images))
        return _run_stages(self, stem)


@register_encoder("resnet50_os")
def resnet50_os(
    pretrained: str = "none",
    num_input_images: int = 1,
    output_stride: int = 32,
    block_rates: Sequence[int] | None = None,
    aspp_after: str = "none",
    aspp_args: Mapping[str, Any] | None = None,
) -> DilatedResnet50Encoder:
    """Builder: torchvision ResNet-50 with output stride 8/16/32/64 (config ``model.encoder: resnet50_os``)."""
    return DilatedResnet50Encoder(
        pretrained, num_input_images, output_stride, block_rates, aspp_after, aspp_args
    )


@register_encoder("godard_resnet50")
def godard_resnet50(
    pretrained: str = "none",
    num_input_images: int = 1,
    output_stride: int = 64,
    block_rates: Sequence[int] | None = None,
    dilate: bool = False,
    aspp_after: str = "none",
    aspp_args: Mapping[str, Any] | None = None,
    always_project: bool = True,
) -> GodardResnet50Encoder:
    """Builder: Godard et al.'s BN-free ResNet-50 (config ``model.encoder: godard_resnet50``).

    Trained from scratch: ``pretrained`` must be ``"none"`` (there are no ImageNet weights for
    this network; monodepth trains it from scratch).
    """
    if pretrained != "none":
        raise ValueError(
            f"godard_resnet50 has no pretrained weights (monodepth trains it from scratch); "
            f"set model.pretrained to none, got {pretrained!r}."
        )
    return GodardResnet50Encoder(
        num_input_images, output_stride, block_rates, dilate, aspp_after, aspp_args, always_project
    )
