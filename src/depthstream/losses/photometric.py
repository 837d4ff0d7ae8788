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
        return _box_adjoint(grad)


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
    if target.requires_grad:  # the fused SSIM differentiates the images only
        return torch.cat([photometric_error(p, target, alpha) for p in x], 1)
    s, b, c, h, w = x.shape
    l1 = (x - target).abs().mean(2)
    if alpha == 0:
        return l1.transpose(0, 1)
    y = ssim_target(target) if stats is None else stats
    xp = F.pad(x.reshape(s * b, c, h, w), (1, 1, 1, 1), mode="reflect").reshape(s, b, c, h + 2, w + 2)
    ssim = _FusedSsim.apply(xp, y.padded, y.mu, y.mu_sq, y.sigma).mean(2)
    return (alpha * ssim + (1 - alpha) * l1).transpose(0, 1)


def _box_adjoint(grad: Tensor) -> Tensor:
    """The gradient of ``_box_sum_3x3(x) / 9`` with respect to ``x``, given the output's ``grad``."""
    return _box_sum_3x3(F.pad(grad / 9, (2, 2, 2, 2)))


class _FusedSsim(torch.autograd.Function):
    """:func:`ssim_dissimilarity` of padded images ``xp`` against a fixed target, with a
    hand-derived backward (no graph of the ~30 intermediate maps; the gradient flows to ``xp``).

    With ``m, e2, exy`` the window means of ``x, x², x·y``: ``a = 2 m μ_y + c1``,
    ``b = 2 (exy − m μ_y) + c2``, ``c = m² + μ_y² + c1``, ``d = (e2 − m²) + σ_y² + c2``,
    ``S = ab / (cd)``, output ``clamp((1 − S) / 2, 0, 1)``.
    """

    @staticmethod
    def forward(ctx, xp: Tensor, yp: Tensor, mu_y: Tensor, mu_y_sq: Tensor, sigma_y: Tensor) -> Tensor:
        c1, c2 = 0.01**2, 0.03**2
        m = _box_sum_3x3(xp) / 9
        m_sq, m_y = m * m, m * mu_y
        a = 2 * m_y + c1
        b = 2 * (_box_sum_3x3(xp * yp) / 9 - m_y) + c2
        c = m_sq + mu_y_sq + c1
        d = (_box_sum_3x3(xp * xp) / 9 - m_sq) + sigma_y + c2
        ssim = a * b / (c * d)
        half = (1 - ssim) / 2
        ctx.save_for_backward(xp, yp, m, mu_y, a, b, c, d, ssim, half)
        return half.clamp(0, 1)

    @staticmethod
    @once_differentiable
    def backward(ctx, grad: Tensor) -> tuple[Tensor | None, ...]:
        xp, yp, m, mu_y, a, b, c, d, ssim, half = ctx.saved_tensors
        g_s = grad * ((half >= 0) & (half <= 1)) * -0.5  # d out / d S (clamp passes its bounds)
        q = g_s / (c * d)
        g_a, g_b = q * b, q * a
        g_c, g_d = -g_s * ssim / c, -g_s * ssim / d
        g_m = 2 * (mu_y * (g_a - g_b) + m * (g_c - g_d))
        grad_x = _box_adjoint(g_m) + 2 * xp * _box_adjoint(g_d) + 2 * yp * _box_adjoint(g_b)
        return grad_x, None, None, None, None
