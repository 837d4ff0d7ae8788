"""Self-supervised stereo objective with left-right consistency (Godard et al. 2017).

The network sees the left image and predicts, at four scales, a left and a right
disparity map (two output channels, each a fraction of the image width, monodepth's
``0.3 · sigmoid``). The loss of "Unsupervised Monocular Depth Estimation Using Atrous
Convolutions", eq. 1, is Godard et al.'s

    C = Σ_s C_s,   C_s = α_ap C_ap + α_ds C_ds + α_lr C_lr,

each term summing a left and a right variant, as in monodepth's ``build_losses``:

* appearance ``C_ap``: the left view reconstructed from the right one with the left
  disparity, the right view from the left one with the right disparity, compared by
  ``α (1 - SSIM)/2 + (1 - α) |·|`` with α = 0.85 (Godard eq. 2,
  :func:`~depthstream.losses.photometric.photometric_error`);
* smoothness ``C_ds``: edge-aware disparity smoothness on the raw disparities (no mean
  normalisation), divided by ``2^s`` at scale ``s`` (Godard eq. 3; monodepth's
  ``disp_gradient_loss``). Both gradient directions count, as eq. 3 writes; monodepth's code
  sums only the x term (it indexes the first four of eight maps), a difference we do not copy;
* left-right consistency ``C_lr``: ``|d_l - d_r(u - d_l)|`` and ``|d_r - d_l(u + d_r)|``
  (Godard eq. 4, the paper's eq. 4 is the same).

Weights are monodepth's defaults (``monodepth_main.py``): α_ap = 1, α_ds = 0.1,
α_lr = 1. The images are area-downsampled to each scale (monodepth's ``scale_pyramid``,
``tf.image.resize_area``). Samples from outside the source image read 0, like monodepth's
default ``wrap_mode='border'`` (grid_sample ``padding_mode="zeros"``); ``"border"`` gives
monodepth's ``'edge'``.

Warps go through :func:`depthstream.geometry.warp_by_disparity` (target ``u`` reads
source ``u - d``): left from right is ``warp(right, +d_l·w)``, right from left is
``warp(left, -d_r·w)`` — monodepth's ``generate_image_left`` / ``generate_image_right``,
with the width fraction turned into pixels of the scale's width ``w``.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch.nn.functional as F
from torch import Tensor

from depthstream.geometry.warp import warp_by_disparity
from depthstream.losses.photometric import photometric_error
from depthstream.losses.smoothness import edge_aware_smoothness

# monodepth's get_disp: disparity = 0.3 * sigmoid, as a fraction of the image width
MAX_DISPARITY = 0.3


def sigmoid_to_disparity(sigmoid: Tensor, max_disparity: float = MAX_DISPARITY) -> Tensor:
    """Disparity as a fraction of the image width from a decoder's sigmoid: ``max_disparity · σ``.

    monodepth's ``get_disp`` (``0.3 · sigmoid``). Any shape.
    """
    return max_disparity * sigmoid


def scale_pyramid(image: Tensor, sizes: Sequence[tuple[int, int]]) -> list[Tensor]:
    """``image`` ``(B, C, H, W)`` area-resized to each ``(h, w)`` in ``sizes`` (monodepth ``scale_pyramid``)."""
    return [
        image
        if tuple(image.shape[-2:]) == tuple(s)
        else F.interpolate(image, size=tuple(s), mode="area")
        for s in sizes
    ]


def reconstruct_views(
    disp: Tensor, left: Tensor, right: Tensor, padding_mode: str = "zeros"
) -> tuple[Tensor, Tensor]:
    """The left view rebuilt from the right one and the right view from the left one.

    ``left_est(u) = right(u - d_l(u)·w)``, ``right_est(u) = left(u + d_r(u)·w)`` (monodepth's
    ``generate_image_left`` / ``generate_image_right``).

    Args:
        disp: ``(B, 2, h, w)`` left (channel 0) and right (channel 1) disparities, fractions of ``w``.
        left, right: ``(B, C, h, w)`` images at the disparities' resolution.

    Returns:
        ``(left_est, right_est)``, each ``(B, C, h, w)``.
    """
    w = disp.shape[-1]
    d_left, d_right = disp[:, :1] * w, disp[:, 1:2] * w
    left_est, _ = warp_by_disparity(right, d_left, padding_mode=padding_mode)
    right_est, _ = warp_by_disparity(left, -d_right, padding_mode=padding_mode)
    return left_est, right_est


def stereo_loss(
    disp_scales: Sequence[Tensor],
    left: Tensor,
    right: Tensor,
    alpha: float = 0.85,
    appearance_weight: float = 1.0,
    smoothness_weight: float = 0.1,
    lr_weight: float = 1.0,
    padding_mode: str = "zeros",
) -> dict[str, Tensor]:
    """Godard et al.'s loss (the paper's eq. 1) summed over scales and over the left/right variants.

    Args:
        disp_scales: per scale ``s`` (finest first, scale ``s`` weighted ``1 / 2^s`` in the
            smoothness term), ``(B, 2, h_s, w_s)`` disparities as fractions of the width:
            channel 0 the left view's (the left image's pixel ``u`` matches the right image's
            ``u - d_l``), channel 1 the right view's.
        left, right: ``(B, 3, H, W)`` rectified stereo pair, resized to each scale by area.
        alpha: SSIM weight α of the appearance term (Godard eq. 2).
        appearance_weight, smoothness_weight, lr_weight: α_ap, α_ds, α_lr (monodepth: 1, 0.1, 1).
        padding_mode: ``grid_sample`` padding of the warps (``"zeros"``: monodepth's default).

    Returns:
        scalars ``"appearance"`` (Σ_s C_ap), ``"smoothness"`` (Σ_s C_ds, with the ``1/2^s``),
        ``"lr_consistency"`` (Σ_s C_lr) and ``"loss"`` = α_ap·appearance + α_ds·smoothness +
        α_lr·lr_consistency.
    """
    if not disp_scales:
        raise ValueError("stereo_loss needs at least one disparity scale.")
    if left.shape != right.shape or left.dim() != 4:
        raise ValueError(
            f"left and right must be (B, C, H, W) of one shape, got {tuple(left.shape)} and {tuple(right.shape)}."
        )
    for s, disp in enumerate(disp_scales):
        if disp.dim() != 4 or disp.shape[1] != 2 or disp.shape[0] != left.shape[0]:
            raise ValueError(
                f"disparity scale {s} must be (B, 2, h, w) with B = {left.shape[0]} (left and right "
                f"disparities), got {tuple(disp.shape)}."
            )
    sizes = [tuple(d.shape[-2:]) for d in disp_scales]
    left_pyramid, right_pyramid = scale_pyramid(left, sizes), scale_pyramid(right, sizes)
    appearance = smoothness = lr = left.new_zeros(())
    for s, (disp, left_s, right_s) in enumerate(
        zip(disp_scales, left_pyramid, right_pyramid, strict=True)
    ):
        d_left, d_right = disp[:, :1], disp[:, 1:2]
        left_est, right_est = reconstruct_views(disp, left_s, right_s, padding_mode)
        appearance = (
            appearance
            + photometric_error(left_est, left_s, alpha).mean()
            + photometric_error(right_est, right_s, alpha).mean()
        )
        smoothness = (
            smoothness
            + (
                edge_aware_smoothness(d_left, left_s, normalize=False)
                + edge_aware_smoothness(d_right, right_s, normalize=False)
            )
            / 2**s
        )
        # Godard eq. 4: d_r resampled into the left view, d_l into the right view
        right_to_left, left_to_right = reconstruct_views(disp, d_left, d_right, padding_mode)
        lr = lr + (right_to_left - d_left).abs().mean() + (left_to_right - d_right).abs().mean()
    loss = appearance_weight * appearance + smoothness_weight * smoothness + lr_weight * lr
    return {"appearance": appearance, "smoothness": smoothness, "lr_consistency": lr, "loss": loss}
