"""Photometric comparison of images: SSIM and the SSIM + L1 reprojection error.

One SSIM for every paradigm (stereo, monocular, endoscopic). It is written here rather
than taken from kornia because the methods specify monodepth's variant: 3×3 *average*
pooling windows with reflection padding (kornia's SSIM uses a Gaussian window), and
they weigh it against L1 per pixel.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor
from torch.autograd.function import once_differentiable

from depthstream.geometry.precision import float32_geometry


def _box_sum_3x3(x: Tensor) -> Tensor:
    """Sum over every 3×3 window ("valid": ``(..., H, W)`` → ``(..., H - 2, W - 2)``), separably."""
    rows = x[..., :, :-2] + x[..., :, 1:-1] + x[..., :, 2:]
    return rows[..., :-2, :] + rows[..., 1:-1, :] + rows[..., 2:, :]


class _BoxMean3x3(torch.autograd.Function):
    """``F.avg_pool2d(x, 3, 1)`` as two separable passes of shifted sums, forward and backward.

    The same mean up to float32 rounding (the sums run in another order), about 2× faster
    than ``avg_pool2d`` and its backward on CPU. The gradient is the adjoint: the
    zero-padded ("full") 3×3 box sum of ``grad / 9``.
    """

    @staticmethod
    def forward(ctx, x: Tensor) -> Tensor:
        return _box_sum_3x3(x) / 9

    @staticmethod
    @once_differentiable
    def backward(ctx, grad: Tensor) -> Tensor:
        return _box_sum_3x3(F.pad(grad / 9, (2, 2, 2, 2)))


def box_mean_3x3(x: Tensor) -> Tensor:
    """3×3 window means without padding, ``(N, C, H, W)`` → ``(N, C, H - 2, W - 2)``
    (``avg_pool2d(x, 3, 1)`` to float32 rounding; faster on CPU)."""
    return _BoxMean3x3.apply(x)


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


class SsimTarget(NamedTuple):
    """What :func:`ssim_dissimilarity` computes from its second image alone, kept for reuse.

    ``padded`` is the reflection-padded image ``(B, C, H + 2, W + 2)``; ``mu``, ``mu_sq`` and
    ``sigma`` are its 3×3 window mean, the mean squared and the variance ``(B, C, H, W)``.
    """

    padded: Tensor
    mu: Tensor
    mu_sq: Tensor
    sigma: Tensor


@float32_geometry
def ssim_target(y: Tensor) -> SsimTarget:
    """The target's half of SSIM, ``(B, C, H, W)`` → :class:`SsimTarget` (computed once per target)."""
    y = F.pad(y, (1, 1, 1, 1), mode="reflect")
    mu_y = box_mean_3x3(y)
    mu_sq = mu_y**2
    return SsimTarget(y, mu_y, mu_sq, box_mean_3x3(y * y) - mu_sq)


def photometric_errors(
    preds: Sequence[Tensor], target: Tensor, alpha: float = 0.85, stats: SsimTarget | None = None
) -> Tensor:
    """:func:`photometric_error` of every image of ``preds`` against one ``target``, batched.

    Equal to ``torch.cat([photometric_error(p, target, alpha) for p in preds], 1)`` to float32
    rounding (the same formula; the 3×3 means are :func:`box_mean_3x3`), but faster: the
    target's SSIM statistics (2 of the 5 window means) are computed once — or never, when
    ``stats`` (:func:`ssim_target` of ``target``) is given by a caller that compares against
    the same target again — and the ``S`` images go through each operation together.

    Args:
        preds: ``S`` images ``(B, C, H, W)``.
        target: ``(B, C, H, W)``.
        alpha: SSIM weight.
        stats: ``ssim_target(target)``, or ``None``.

    Returns:
        ``(B, S, H, W)`` errors.
    """
    return _photometric_errors(torch.stack(list(preds)), target, alpha, stats)


@float32_geometry
def _photometric_errors(x: Tensor, target: Tensor, alpha: float, stats: SsimTarget | None) -> Tensor:
    """:func:`photometric_errors` on the stacked ``(S, B, C, H, W)`` images."""
    s, b, c, h, w = x.shape
    l1 = (x - target).abs().mean(2)
    if alpha == 0:
        return l1.transpose(0, 1)
    y = ssim_target(target) if stats is None else stats
    c1, c2 = 0.01**2, 0.03**2
    xp = F.pad(x.reshape(s * b, c, h, w), (1, 1, 1, 1), mode="reflect")
    mu_x = box_mean_3x3(xp).reshape(s, b, c, h, w)
    mu_x_sq = mu_x**2
    sigma_x = box_mean_3x3(xp * xp).reshape(s, b, c, h, w) - mu_x_sq
    xy = (xp.reshape(s, b, c, h + 2, w + 2) * y.padded).reshape(s * b, c, h + 2, w + 2)
    mu_xy = mu_x * y.mu
    sigma_xy = box_mean_3x3(xy).reshape(s, b, c, h, w) - mu_xy
    numerator = (2 * mu_xy + c1) * (2 * sigma_xy + c2)
    denominator = (mu_x_sq + y.mu_sq + c1) * (sigma_x + y.sigma + c2)
    ssim = ((1 - numerator / denominator) / 2).clamp(0, 1).mean(2)
    return (alpha * ssim + (1 - alpha) * l1).transpose(0, 1)
