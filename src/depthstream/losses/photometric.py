"""Photometric comparison of images: SSIM and the SSIM + L1 reprojection error.

One SSIM for every paradigm (stereo, monocular, endoscopic). It is written here rather
than taken from kornia because the methods specify monodepth's variant: 3×3 *average*
pooling windows with reflection padding (kornia's SSIM uses a Gaussian window), and
they weigh it against L1 per pixel.
"""

from __future__ import annotations

import torch.nn.functional as F
from torch import Tensor

from depthstream.geometry.precision import float32_geometry


@float32_geometry
def ssim_dissimilarity(x: Tensor, y: Tensor, c1: float = 0.01**2, c2: float = 0.03**2) -> Tensor:
    """Per-pixel ``(1 - SSIM(x, y)) / 2`` over 3×3 windows, in [0, 1].

    Args:
        x, y: ``(B, C, H, W)`` images.

    Returns:
        ``(B, C, H, W)`` dissimilarity (0 where the windows are identical).
    """
    x = F.pad(x, (1, 1, 1, 1), mode="reflect")
    y = F.pad(y, (1, 1, 1, 1), mode="reflect")
    mu_x = F.avg_pool2d(x, 3, 1)
    mu_y = F.avg_pool2d(y, 3, 1)
    sigma_x = F.avg_pool2d(x * x, 3, 1) - mu_x**2
    sigma_y = F.avg_pool2d(y * y, 3, 1) - mu_y**2
    sigma_xy = F.avg_pool2d(x * y, 3, 1) - mu_x * mu_y
    numerator = (2 * mu_x * mu_y + c1) * (2 * sigma_xy + c2)
    denominator = (mu_x**2 + mu_y**2 + c1) * (sigma_x + sigma_y + c2)
    return ((1 - numerator / denominator) / 2).clamp(0, 1)


@float32_geometry
def photometric_error(pred: Tensor, target: Tensor, alpha: float = 0.85) -> Tensor:
    """Per-pixel reprojection error ``α (1 - SSIM)/2 + (1 - α) |pred - target|``.

    Godard et al. 2017 eq. 2 (appearance matching) and monodepth2 eq. 1, averaged over
    colour channels.

    Args:
        pred, target: ``(B, C, H, W)``.
        alpha: SSIM weight (0.85 in all three papers).

    Returns:
        ``(B, 1, H, W)`` error.
    """
    l1 = (pred - target).abs().mean(1, keepdim=True)
    if alpha == 0:
        return l1
    ssim = ssim_dissimilarity(pred, target).mean(1, keepdim=True)
    return alpha * ssim + (1 - alpha) * l1
