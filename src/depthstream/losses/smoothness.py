"""Edge-aware smoothness, shared by every objective."""

from __future__ import annotations

import torch
from torch import Tensor


def image_gradients(x: Tensor) -> tuple[Tensor, Tensor]:
    """Forward differences ``(∂x, ∂y)`` of ``(B, C, H, W)``: shapes ``(B, C, H, W-1)``, ``(B, C, H-1, W)``."""
    return x[..., :, 1:] - x[..., :, :-1], x[..., 1:, :] - x[..., :-1, :]


def edge_aware_smoothness(disp: Tensor, image: Tensor, normalize: bool = True) -> Tensor:
    """``mean |∂x d*| e^{-|∂x I|} + |∂y d*| e^{-|∂y I|}`` with ``d* = d / mean(d)``.

    Eq. 2 of the recurrent-attention paper (mean-normalised inverse depth, Wang et al.
    2018), monodepth2's ``get_smooth_loss`` and eq. 11 of the endoscopic paper. Image
    gradients are averaged over colour channels.

    Args:
        disp: ``(B, 1, H, W)`` disparity / inverse depth.
        image: ``(B, 3, H, W)`` the image at the same resolution.
        normalize: divide ``disp`` by its per-image mean first.

    Returns:
        scalar loss.
    """
    if normalize:
        disp = disp / (disp.mean(dim=(2, 3), keepdim=True) + 1e-7)
    ddx, ddy = image_gradients(disp)
    dix, diy = image_gradients(image)
    wx = torch.exp(-dix.abs().mean(1, keepdim=True))
    wy = torch.exp(-diy.abs().mean(1, keepdim=True))
    return (ddx.abs() * wx).mean() + (ddy.abs() * wy).mean()
