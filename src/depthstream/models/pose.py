"""Motion module: 6-DoF relative pose of a frame pair (Euler angles + translation).

The endoscopic paper's "motion module" (after AF-SfMLearner, Shao et al. 2022): a ResNet
encoder on the two frames concatenated on channels (``num_input_images=2``) and
monodepth2's ``PoseDecoder``: a 1×1 "squeeze" conv to 256 channels + ReLU, two 3×3 convs
with 256 channels + ReLU, a 1×1 conv to 6 numbers, the mean over space, times a small
output scale. The paper parameterises the pose by Euler angles and a translation; the
matrix is :func:`depthstream.geometry.pose_from_euler` (``R = R_x · R_y · R_z``).

Output scale: monodepth2 multiplies by 0.01, AF-SfMLearner's code by 0.001; the default
is monodepth2's 0.01 (``output_scale`` changes it).

Frame-order convention (AF-SfMLearner, ``pose_model_input="pairs"``): feed
``(source, target)`` and the transform ``T = pose_from_euler(angles, t)`` is
``T_source_target`` — it maps target-camera points into the source camera, as
:func:`depthstream.geometry.warp_by_depth_pose` wants. monodepth2 instead always feeds the
earlier frame first and inverts the result for the frame before the target; either works
with ``invert``. :func:`pose_source_target` applies either order, and :func:`build_pose_net`
builds the motion module an experiment config names (its training and inference share it).
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor, nn

from depthstream.config import ConfigError, ExperimentConfig
from depthstream.geometry import pose_from_euler
from depthstream.models.endo_depth import EndoDecoder
from depthstream.models.registry import ENCODERS, lookup

#: pose-pair convention of each objective (:func:`pose_source_target`; why: :mod:`depthstream.training.monocular`)
POSE_ORDER: dict[str, str] = {"monocular": "time", "endoscopic": "time"}
#: factor on the pose decoder's raw outputs of each objective (monodepth2's 0.01; module docstring)
POSE_OUTPUT_SCALE: dict[str, float] = {"monocular": 0.01, "endoscopic": 0.01}
#: AF-SfMLearner's own pose order and output scale (the departure :mod:`depthstream.training.monocular` explains)
AF_SFMLEARNER_POSE: tuple[str, float] = ("pairs", 0.001)


def pair_encoder(
    name: str = "resnet18", pretrained: str = "none", encoder_args: dict[str, Any] | None = None
) -> nn.Module:
    """A registered encoder built for two frames on channels (``num_input_images=2``).

    The motion, appearance and correspondence modules all encode a frame pair
    ``(B, 6, H, W)`` this way (AF-SfMLearner builds three such ``ResnetEncoder``s).

    Raises:
        KeyError: ``name`` is not a registered encoder.
    """
    builder = lookup(ENCODERS, "encoder", name)
    return builder(pretrained=pretrained, num_input_images=2, **(encoder_args or {}))


class PairMapNet(nn.Module):
    """Per-pixel maps of a frame pair at ``num_scales`` levels: :func:`pair_encoder` on
    ``(first, second)`` and the endoscopic decoder with a one-layer estimation head of
    ``out_channels`` (AF-SfMLearner's ``TransformDecoder`` and ``PositionDecoder``). A
    subclass sets ``out_channels``, ``activation`` and ``head_init_std``.

    Args:
        encoder_name: registered encoder accepting ``num_input_images`` (default ``resnet18``).
        pretrained: passed to the encoder.
        num_scales: output levels (1–5), finest first.
        encoder_args: further encoder keyword arguments.
    """

    out_channels = 1
    activation = "none"
    head_init_std: float | None = None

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
            self.out_channels,
            activation=self.activation,
            head_layers=1,
            head_init_std=self.head_init_std,
        )

    def forward(self, first: Tensor, second: Tensor) -> list[Tensor]:
        """``num_scales`` maps ``(B, out_channels, H / 2^s, W / 2^s)``, finest first, of the
        pair ``first``, ``second`` (both ``(B, 3, H, W)`` in [0, 1])."""
        return self.decoder(self.encoder(torch.cat([first, second], dim=1)))


class PoseDecoder(nn.Module):
    """monodepth2 / AF-SfMLearner ``PoseDecoder`` for one frame pair.

    Args:
        in_channels: channels of the encoder's coarsest feature.
        output_scale: factor on the raw outputs (0.01 monodepth2, 0.001 AF-SfMLearner).
    """

    def __init__(self, in_channels: int, output_scale: float = 0.01):
        super().__init__()
        self.squeeze = nn.Conv2d(in_channels, 256, 1)
        self.pose0 = nn.Conv2d(256, 256, 3, 1, 1)
        self.pose1 = nn.Conv2d(256, 256, 3, 1, 1)
        self.pose2 = nn.Conv2d(256, 6, 1)
        self.relu = nn.ReLU()
        self.output_scale = float(output_scale)

    def forward(self, feature: Tensor) -> tuple[Tensor, Tensor]:
        """``(angles, translation)``, each ``(B, 3)``, from the coarsest feature ``(B, C, h, w)``."""
        x = self.relu(self.squeeze(feature))
        x = self.relu(self.pose0(x))
        x = self.relu(self.pose1(x))
        out = self.output_scale * self.pose2(x).mean(dim=(2, 3))
        return out[:, :3], out[:, 3:]


class PoseNet(nn.Module):
    """Encoder on a frame pair + :class:`PoseDecoder` → Euler angles and translation.

    Args:
        encoder_name: a registered encoder that accepts ``num_input_images`` (``resnet18``,
            ``resnet34``, ``resnet50``, or ``endo_resnet18`` with
            ``encoder_args={"attention": False}`` — the paper's motion encoder: initial block,
            max-pool, four ResNet stages, no attention).
        pretrained: passed to the encoder (``"none"``, ``"imagenet"`` or a state-dict path).
        output_scale: see :class:`PoseDecoder`.
        encoder_args: further encoder keyword arguments.
    """

    def __init__(
        self,
        encoder_name: str = "resnet18",
        pretrained: str = "none",
        output_scale: float = 0.01,
        encoder_args: dict[str, Any] | None = None,
    ):
        super().__init__()
        self.encoder = pair_encoder(encoder_name, pretrained, encoder_args)
        self.decoder = PoseDecoder(self.encoder.num_ch_enc[-1], output_scale)

    def forward(self, first: Tensor, second: Tensor) -> tuple[Tensor, Tensor]:
        """Pose parameters of the pair ``(first, second)``, both ``(B, 3, H, W)`` in [0, 1].

        Returns:
            ``(angles, translation)``: ``(B, 3)`` Euler angles ``(rx, ry, rz)`` in radians and
            ``(B, 3)`` translation.
        """
        features = self.encoder(torch.cat([first, second], dim=1))
        return self.decoder(features[-1])

    def transform(self, first: Tensor, second: Tensor, invert: bool = False) -> Tensor:
        """``(B, 4, 4)`` rigid transform of the pair: :func:`pose_matrix` of :meth:`forward`.

        With ``(first, second) = (source, target)`` and ``invert=False`` this is
        ``T_source_target`` (AF-SfMLearner's convention).
        """
        angles, translation = self(first, second)
        return pose_matrix(angles, translation, invert)


def pose_matrix(angles: Tensor, translation: Tensor, invert: bool = False) -> Tensor:
    """``(B, 4, 4)`` SE(3) from ``(B, 3)`` Euler angles and ``(B, 3)`` translation.

    ``T = [R_x R_y R_z | t]`` (:func:`depthstream.geometry.pose_from_euler`); ``invert=True``
    returns ``T⁻¹`` (monodepth2's convention for the frame before the target).
    """
    return pose_from_euler(angles, translation, invert=invert)


def pair_encoder_args(name: str) -> dict[str, Any] | None:
    """Encoder arguments of the motion / appearance / correspondence modules.

    The paper's motion encoder is the DepthNet encoder *without* the attention module
    ("it's important to note that there is no attention module at this stage"), so
    ``endo_resnet18`` is built with ``attention=False``; other encoders get no extra arguments.
    """
    return {"attention": False} if name == "endo_resnet18" else None


def _pair_module(cls: type, cfg: ExperimentConfig, pretrained: str | None, **kwargs: Any) -> nn.Module:
    """``cls`` (a frame-pair module) on ``objective.pose_encoder``; config errors name the field."""
    name = cfg.objective.pose_encoder
    weights = cfg.objective.pose_pretrained if pretrained is None else pretrained
    try:
        return cls(name, weights, encoder_args=pair_encoder_args(name), **kwargs)
    except KeyError as err:
        raise ConfigError(f"config field 'objective.pose_encoder': {err.args[0]}") from None
    except TypeError as err:
        raise ConfigError(
            f"config field 'objective.pose_encoder' is {name!r}, which cannot encode a frame pair ({err})."
        ) from None


def build_pose_net(cfg: ExperimentConfig, pretrained: str | None = None) -> PoseNet:
    """The motion module of ``cfg``: :class:`PoseNet` on ``objective.pose_encoder``.

    Args:
        cfg: the experiment (``objective.name`` picks :data:`POSE_OUTPUT_SCALE`).
        pretrained: override of ``objective.pose_pretrained`` (``"none"`` when rebuilding
            from a checkpoint, which holds every weight).

    Raises:
        ConfigError: the encoder is unknown or cannot take two frames.
    """
    scale = POSE_OUTPUT_SCALE.get(cfg.objective.name, POSE_OUTPUT_SCALE["monocular"])
    return _pair_module(PoseNet, cfg, pretrained, output_scale=scale)


def pose_source_target(pose_net: nn.Module, source: Tensor, target: Tensor, offset: int, order: str) -> Tensor:
    """``T_source_target`` ``(B, 4, 4)`` (target-camera points into the source camera) from a pose net.

    Args:
        pose_net: a :class:`~depthstream.models.pose.PoseNet`.
        source: ``(B, 3, H, W)`` the context frame at ``offset`` from the target.
        target: ``(B, 3, H, W)``.
        offset: frame offset of ``source`` (its sign orders the pair for ``"time"``).
        order: ``"time"`` (monodepth2: earlier frame first, inverted for ``offset < 0``) or
            ``"pairs"`` (AF-SfMLearner: always ``(source, target)``).
    """
    if order == "pairs":
        return pose_net.transform(source, target)
    if order != "time":
        raise ValueError(f"pose order must be 'time' or 'pairs', got {order!r}.")
    if offset < 0:
        return pose_net.transform(source, target, invert=True)
    return pose_net.transform(target, source)
