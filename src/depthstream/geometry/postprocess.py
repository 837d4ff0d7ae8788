"""Godard et al.'s flip post-processing of a predicted disparity map.

Godard et al. 2017, section 4 ("Post-processing"), used for every result of the atrous
paper's Table 2: the image and its horizontal mirror both go through the network; the
mirrored prediction, mirrored back, is averaged with the direct one, except near the image
sides, where stereo disocclusion leaves a ramp of wrong disparities on the left side of the
direct prediction (and, mirrored, on the right side of the other). There each side takes
the prediction that is right there. This is monodepth's ``post_process_disparity``:
``l = linspace(0, 1, W)`` over the columns, ``l_mask = 1 - clip(20 (l - 0.05), 0, 1)``
(1 over the left 5 % of the columns, down to 0 at 10 %), ``r_mask`` its mirror, and

    out = r_mask · d + l_mask · flip(d_f) + (1 - l_mask - r_mask) · (d + flip(d_f)) / 2.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor


def edge_masks(
    width: int, device: torch.device | None = None, dtype: torch.dtype = torch.float32
) -> tuple[Tensor, Tensor]:
    """monodepth's ``(l_mask, r_mask)`` over ``width`` columns, each ``(width,)``.

    ``l_mask = 1 - clip(20 (l - 0.05), 0, 1)`` with ``l = linspace(0, 1, width)``: 1 on the
    left 5 %, a linear ramp to 0 at 10 %; ``r_mask`` is its mirror image.
    """
    position = torch.linspace(0, 1, width, device=device, dtype=dtype)  # monodepth's l
    l_mask = 1.0 - (20 * (position - 0.05)).clamp(0, 1)
    return l_mask, l_mask.flip(0)


def post_process_disparity(disp: Tensor, disp_of_flipped_input: Tensor) -> Tensor:
    """Blend a disparity with the mirrored prediction of the mirrored image (monodepth's post-processing).

    Args:
        disp: ``(B, 1, H, W)`` prediction for the image.
        disp_of_flipped_input: ``(B, 1, H, W)`` prediction for the horizontally flipped image
            (not flipped back).

    Returns:
        ``(B, 1, H, W)``: on the left 5 % of the columns the flipped-back prediction, on the
        right 5 % ``disp``, their mean from 10 % to 90 %, linear ramps between.
    """
    if disp.shape != disp_of_flipped_input.shape or disp.dim() != 4:
        raise ValueError(
            f"disp and disp_of_flipped_input must be (B, 1, H, W) of one shape, got "
            f"{tuple(disp.shape)} and {tuple(disp_of_flipped_input.shape)}."
        )
    l_disp = disp
    r_disp = disp_of_flipped_input.flip(-1)
    m_disp = 0.5 * (l_disp + r_disp)
    l_mask, r_mask = edge_masks(disp.shape[-1], disp.device, disp.dtype)
    return r_mask * l_disp + l_mask * r_disp + (1.0 - l_mask - r_mask) * m_disp


def predict_with_flip(model_fn: Callable[[Tensor], Tensor], image: Tensor) -> Tensor:
    """Post-processed disparity of ``image`` ``(B, C, H, W)``: one call of ``model_fn`` on the image and its mirror.

    As monodepth does, the image and its flip go through ``model_fn`` as one batch of ``2B``.

    Args:
        model_fn: ``(2B, C, H, W) → (2B, 1, H', W')`` disparity (e.g. the left-disparity
            channel of a stereo network's finest scale).
        image: ``(B, C, H, W)``.

    Returns:
        ``(B, 1, H', W')`` :func:`post_process_disparity` of the two predictions.
    """
    b = image.shape[0]
    disp = model_fn(torch.cat([image, image.flip(-1)], dim=0))
    if disp.dim() != 4 or disp.shape[0] != 2 * b or disp.shape[1] != 1:
        raise ValueError(
            f"model_fn must return a (2B, 1, H, W) disparity for a batch of 2B = {2 * b} images, got {tuple(disp.shape)}."
        )
    return post_process_disparity(disp[:b], disp[b:])
