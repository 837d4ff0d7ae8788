"""Depth from network outputs: the sigmoid → depth map of the depth net, stereo disparity → depth.

Pure tensor functions, used by the models, the losses, training, evaluation and inference alike.
"""

from __future__ import annotations

import torch
from torch import Tensor


def disp_to_depth(sigmoid: Tensor, min_depth: float, max_depth: float) -> tuple[Tensor, Tensor]:
    """Sigmoid output → ``(scaled_disp, depth)`` with ``depth = 1 / (a σ + b)``.

    ``b = 1 / max_depth`` and ``a = 1 / min_depth - 1 / max_depth`` (monodepth2
    ``disp_to_depth``), so σ = 0 gives ``max_depth``, σ = 1 gives ``min_depth`` and depth
    falls monotonically in between. The recurrent-attention paper's "Baseline architecture".

    Args:
        sigmoid: any shape, values in [0, 1], e.g. ``(B, 1, H, W)``.
        min_depth, max_depth: the depth bounds, ``0 < min_depth < max_depth``.

    Returns:
        ``scaled_disp = a σ + b`` (inverse depth) and ``depth = 1 / scaled_disp``, both shaped like ``sigmoid``.
    """
    if not 0 < min_depth < max_depth:
        raise ValueError(
            f"need 0 < min_depth < max_depth, got min_depth={min_depth}, max_depth={max_depth}."
        )
    b = 1.0 / max_depth
    a = 1.0 / min_depth - b
    scaled_disp = a * sigmoid + b
    return scaled_disp, 1.0 / scaled_disp


def disparity_to_depth(
    disp_fraction: Tensor,
    width: int | float,
    fx: float | Tensor,
    baseline: float | Tensor,
    eps: float = 1e-8,
) -> Tensor:
    """Depth from a disparity given as a fraction of the image width: ``fx · B / (d · W)``.

    ``d · W`` is the disparity in pixels of an image ``W`` pixels wide whose focal length is
    ``fx`` pixels; ``B`` is the stereo baseline (depth comes in its unit). monodepth's KITTI
    evaluation: ``0.54 · 721 / (1242 · d)``.

    Args:
        disp_fraction: ``(B, 1, H, W)`` (or any shape) disparity, fraction of the width.
        width: the image width ``W`` in pixels that ``fx`` refers to.
        fx: focal length in pixels: a float or a ``(B,)`` tensor (one per image).
        baseline: baseline, a float or a ``(B,)`` tensor.
        eps: lower bound on the pixel disparity (no division by zero).

    Returns:
        depth, same shape as ``disp_fraction``.
    """
    if width <= 0:
        raise ValueError(f"width must be positive, got {width}.")
    fx_b = torch.as_tensor(fx, dtype=disp_fraction.dtype, device=disp_fraction.device)
    base = torch.as_tensor(baseline, dtype=disp_fraction.dtype, device=disp_fraction.device)
    scale = fx_b * base
    if scale.dim() == 1:  # one value per image
        scale = scale.view(-1, *([1] * (disp_fraction.dim() - 1)))
    return scale / (disp_fraction * width).clamp_min(eps)
