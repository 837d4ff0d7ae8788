"""The self-supervised stereo objective (Godard et al. 2017) of the atrous-convolution paper.

"Unsupervised Monocular Depth Estimation Using Atrous Convolutions", section 3.1 and eq. 1:
the network sees the left image and predicts, at four scales, a left and a right disparity
map (the decoder's two output channels, finest scale first); each view is rebuilt from the
other by bilinear sampling and the loss is

    C = Σ_s α_ap C_ap + α_ds C_ds + α_lr C_lr

(:func:`depthstream.losses.stereo.stereo_loss`, with the weights of ``cfg.objective``:
``appearance_weight``, ``smoothness_weight``, ``lr_consistency_weight``, SSIM share
``ssim_weight``; Godard's defaults are 1, 0.1, 1 and 0.85).

Choices where the paper is silent, taken from Godard et al.'s code (monodepth):

* the disparity is ``disparity_scale · σ`` of the decoder's sigmoid, a fraction of the image
  width (``get_disp``: 0.3 σ);
* the loss is computed on the *augmented* pair (monodepth augments in its data loader and
  builds its pyramids from what the loader returns), i.e. ``image`` / ``image_right``, not
  the ``*_raw`` copies that monodepth2-style objectives use;
* metric depth of the left view is ``fx · B / (d · W)`` (monodepth's evaluation with the
  image's focal length ``fx`` in pixels of width ``W`` and baseline ``B``), here with each
  sample's own ``K[0, 0]`` and ``baseline`` from the batch.

One departure from monodepth, :data:`STEREO_PADDING`: the warps of the loss clamp samples
that fall outside the source image to its edge (``grid_sample`` ``padding_mode="border"``)
instead of reading 0 (monodepth's default, still ``stereo_loss``'s). With zero padding every
pixel whose sample crosses the image side meets a black edge whose gradient pushes its
disparity down; from the decoder's initial ``0.15 W`` disparity this drives the sigmoid into
saturation within a few dozen steps on the renderer's streets (disparity ~0 everywhere,
smoothness and left-right terms exactly 0, no gradient left), the collapse of issue 17.
A clamped sample has no gradient, so the border mode does not push; with it the same
overfitting run reaches the true disparity (``tests/test_learning.py``).

The training schedule of section 4 (Adam β = (0.9, 0.999), ε = 1e-8; lr 1e-4 per 8 images,
i.e. 2e-4 at batch 16; constant for 30 epochs, then halved every 10; 50 epochs; 512×256
input) lives in the configs (``configs/stereo/``), not here.

Calibration in the checkpoint. The objective is an ``nn.Module`` with two buffers,
``fx_over_width`` (focal length as a fraction of the image width) and ``baseline``, that it
sets from every training batch. The one trainer saves an objective module's state beside the
model (checkpoint key ``"objective"``), so a stereo checkpoint carries the calibration of its
training data, and with ``config.objective`` (also always saved) everything
:class:`~depthstream.inference.predictor.DepthPredictor` needs to turn the predicted
disparity into metric depth without a config file (see
:func:`depthstream.models.stereo_output.stereo_checkpoint_info`).
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor, nn

from depthstream.config import ConfigError, ExperimentConfig
from depthstream.data import sample as keys
from depthstream.geometry.depth import disparity_to_depth
from depthstream.losses.photometric import photometric_error
from depthstream.losses.stereo import (
    reconstruct_views,
    sigmoid_to_disparity,
    stereo_loss,
)

#: ``grid_sample`` padding of the objective's warps (module docstring; monodepth: ``"zeros"``)
STEREO_PADDING = "border"


def _check_config(cfg: ExperimentConfig) -> None:
    """Reject configs the stereo objective cannot train, naming the field."""
    o = cfg.objective
    if not cfg.data.stereo:
        raise ConfigError(
            "config field 'data.stereo' must be true for objective 'stereo' (it trains on stereo pairs)."
        )
    if cfg.data.sequence_length != 1:
        raise ConfigError(
            "config field 'data.sequence_length' must be 1 for objective 'stereo' (it trains on single pairs)."
        )
    if cfg.model.decoder_args.get("num_output_channels") != 2:
        raise ConfigError(
            "config field 'model.decoder_args.num_output_channels' must be 2 for objective 'stereo' "
            "(left and right disparities)."
        )
    if not o.disparity_scale > 0:
        raise ConfigError("config field 'objective.disparity_scale' must be positive.")
    if not 0.0 <= o.ssim_weight <= 1.0:
        raise ConfigError("config field 'objective.ssim_weight' must be in [0, 1].")
    for name in ("appearance_weight", "smoothness_weight", "lr_consistency_weight"):
        if getattr(o, name) < 0:
            raise ConfigError(f"config field 'objective.{name}' must be non-negative.")


def stereo_disparities(sigmoids: list[Tensor], disparity_scale: float) -> list[Tensor]:
    """Disparities (fractions of the width) from the decoder's sigmoid maps, in fp32.

    Args:
        sigmoids: per scale ``(B, 2, H / 2^s, W / 2^s)`` sigmoid maps, finest first.
        disparity_scale: the maximum disparity (monodepth: 0.3).

    Returns:
        ``disparity_scale · σ`` per scale (:func:`~depthstream.losses.stereo.sigmoid_to_disparity`).
    """
    return [sigmoid_to_disparity(s.float(), disparity_scale) for s in sigmoids]


class StereoObjective(nn.Module):
    """Godard et al.'s left-right consistent stereo loss (eq. 1) as a training objective.

    Built as ``StereoObjective(cfg)`` by :func:`depthstream.training.run.build_objective`
    (``objective.name: stereo``). Call ``objective(model, batch) -> (losses, outputs)``.

    Batch keys (:mod:`depthstream.data.sample`): ``image`` and ``image_right`` ``(B, 3, H, W)``
    (the augmented stereo pair), ``K`` ``(B, 3, 3)``, ``baseline`` ``(B,)``, optional ``depth``
    ``(B, 1, H, W)`` ground truth for validation metrics.

    Losses: ``loss`` (eq. 1), ``appearance``, ``smoothness``, ``lr_consistency`` (each summed
    over the four scales and the two views, unweighted).

    Outputs: ``depth`` ``(B, 1, H, W)`` metric depth of the left view, ``fx · B / (d_l · W)``;
    ``image`` the left image; ``gt`` ``batch["depth"]`` or ``None``; ``disp`` the per-scale
    ``(B, 2, h, w)`` disparities (fractions of the width, left then right).

    ``padding_mode``: the warps' padding, :data:`STEREO_PADDING` (``"border"``) by default;
    ``"zeros"`` is monodepth's, which collapses on the renderer's data (module docstring).

    Raises:
        ConfigError: at construction, for a config the objective cannot train (no stereo
            data, clips, a decoder without two output channels, bad weights).
    """

    #: the metric of :meth:`validation_terms` that picks ``best.pt`` without ground truth
    validation_score = "photometric"

    def __init__(self, cfg: ExperimentConfig, padding_mode: str = STEREO_PADDING):
        super().__init__()
        _check_config(cfg)
        if padding_mode not in ("zeros", "border"):
            raise ValueError(f"padding_mode must be 'zeros' or 'border', got {padding_mode!r}.")
        self.padding_mode = padding_mode
        o = cfg.objective
        self.alpha = float(o.ssim_weight)
        self.appearance_weight = float(o.appearance_weight)
        self.smoothness_weight = float(o.smoothness_weight)
        self.lr_weight = float(o.lr_consistency_weight)
        self.disparity_scale = float(o.disparity_scale)
        # calibration of the training data, saved in checkpoints (module docstring); 0 = unset
        self.register_buffer("fx_over_width", torch.zeros((), dtype=torch.float64))
        self.register_buffer("baseline", torch.zeros((), dtype=torch.float64))

    def forward(
        self, model: nn.Module, batch: dict[str, Any]
    ) -> tuple[dict[str, Tensor], dict[str, Any]]:
        """Losses and outputs of ``model`` on a stereo ``batch`` (see the class docstring)."""
        missing = [k for k in (keys.IMAGE_RIGHT, keys.INTRINSICS, keys.BASELINE) if k not in batch]
        if missing:
            raise ValueError(
                f"the stereo objective needs batch keys {missing}; train on stereo data (data.stereo: true)."
            )
        left, right = batch[keys.IMAGE], batch[keys.IMAGE_RIGHT]
        if left.dim() != 4:
            raise ValueError(
                f"the stereo objective takes (B, 3, H, W) images, got {tuple(left.shape)}."
            )
        out = model(left)
        disps = stereo_disparities(out["disp"], self.disparity_scale)
        losses = stereo_loss(
            disps,
            left.float(),
            right.float(),
            alpha=self.alpha,
            appearance_weight=self.appearance_weight,
            smoothness_weight=self.smoothness_weight,
            lr_weight=self.lr_weight,
            padding_mode=self.padding_mode,
        )
        width = left.shape[-1]
        fx = batch[keys.INTRINSICS][:, 0, 0].float()
        baseline = batch[keys.BASELINE].float().reshape(-1)
        depth = disparity_to_depth(disps[0][:, :1], width, fx, baseline)
        if self.training:
            with torch.no_grad():
                self.fx_over_width.copy_((fx / width).mean())
                self.baseline.copy_(baseline.mean())
        outputs = {"depth": depth, "image": left, "gt": batch.get(keys.DEPTH), "disp": disps}
        return losses, outputs

    def validation_terms(self, batch: dict[str, Any], outputs: dict[str, Any]) -> dict[str, Tensor]:
        """Per-sample photometric error of the two views rebuilt from each other at the finest
        scale (the appearance term of eq. 1 without weights): ``{"photometric": (B,)}``."""
        left, right = batch[keys.IMAGE].float(), batch[keys.IMAGE_RIGHT].float()
        left_est, right_est = reconstruct_views(outputs["disp"][0], left, right, padding_mode=self.padding_mode)
        error = photometric_error(left_est, left, self.alpha) + photometric_error(right_est, right, self.alpha)
        return {"photometric": error.mean(dim=(1, 2, 3)) / 2}
