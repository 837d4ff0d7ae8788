"""Correspondence module: optical flow that registers a source frame onto the target.

The endoscopic paper's "correspondence module" is AF-SfMLearner's ``position`` network
(Shao et al. 2022): a ResNet encoder on ``(source, target)`` concatenated on channels and
the same decoder as the appearance module with a linear 2-channel estimation layer
(initialised near zero: normal weights of std 1e-5, zero bias, so training starts from zero
flow). Following AF-SfMLearner:

* the flow lives on the *target* grid and points into the *source*: the registered source
  ``I_s(p + F(p))`` (:func:`register`, via :func:`depthstream.geometry.warp_by_flow`) is
  aligned with the target — the paper's ``I^{s→t}`` "reconstructed from optical flow and
  spatial converters" (eq. 10);
* every level's flow is in pixels of the full-resolution image: a coarse level is only
  bilinearly upsampled, its values are not rescaled (AF-SfMLearner's
  ``F.interpolate(position, [H, W])``);
* the same network on ``(target, source)`` gives the reverse flow, whose forward
  splatting marks the target pixels that some source pixel reaches
  (:func:`occlusion_mask`, AF-SfMLearner's ``get_occu_mask_backward``) — the mask ``M(p)`` of
  eq. 10.

Channel order is ``(du, dv)`` (depthstream's pixel convention); AF-SfMLearner's
``SpatialTransformer`` stores ``(dv, du)`` — a relabelling the network learns either way.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from depthstream.geometry import pixel_grid, warp_by_flow
from depthstream.geometry.precision import float32_geometry
from depthstream.models.pose import PairMapNet


class CorrespondenceNet(PairMapNet):
    """Optical flow target → source at ``num_scales`` levels (AF-SfMLearner ``PositionDecoder``)
    of ``(source, target)``, both ``(B, 3, H, W)`` in [0, 1]: ``(B, 2, H / 2^s, W / 2^s)``
    ``(du, dv)`` in full-resolution pixels from each target pixel to its source position,
    finest first. Linear head initialised with std 1e-5 weights and zero bias. Arguments:
    :class:`~depthstream.models.pose.PairMapNet`'s.
    """

    out_channels = 2
    activation = "none"
    head_init_std = 1e-5


def upsample_flow(flow: Tensor, size: tuple[int, int]) -> Tensor:
    """Bilinear resize of ``(B, 2, h, w)`` flow to ``size``, values unchanged (AF-SfMLearner).

    The network's flow is already in full-resolution pixels at every level.
    """
    if tuple(flow.shape[-2:]) == tuple(size):
        return flow
    return F.interpolate(flow, size=size, mode="bilinear", align_corners=False)


def register(source: Tensor, flow: Tensor) -> tuple[Tensor, Tensor]:
    """Register ``source`` ``(B, C, H, W)`` onto the target with ``flow`` of any level.

    ``I_reg(p) = I_s(p + F(p))`` with ``F`` upsampled to ``(H, W)`` (:func:`upsample_flow`),
    sampled by :func:`depthstream.geometry.warp_by_flow` (border padding, as AF-SfMLearner).

    Returns:
        ``(registered, inside)``: ``(B, C, H, W)`` and a ``(B, 1, H, W)`` mask of samples inside the source.
    """
    return warp_by_flow(source, upsample_flow(flow, source.shape[-2:]))


@float32_geometry
def splat_counts(flow: Tensor) -> Tensor:
    """How much of the image lands on each pixel when every pixel moves by ``flow``.

    Each pixel ``p`` is splatted bilinearly to ``p + flow(p)`` with weight 1; the result
    is the summed weight per destination pixel (AF-SfMLearner ``get_corresponding_map``;
    weights that fall outside the image are dropped). Written with ``scatter_add_``:
    torch, kornia and torchvision have no forward splatting.

    Args:
        flow: ``(B, 2, H, W)`` displacement ``(du, dv)`` in pixels.

    Returns:
        ``(B, 1, H, W)`` non-negative counts (all ones for zero flow).
    """
    b, _, h, w = flow.shape
    grid = pixel_grid(h, w, device=flow.device, dtype=flow.dtype)[:2].reshape(1, 2, h, w)
    pos = (grid + flow).reshape(b, 2, -1)
    x, y = pos[:, 0], pos[:, 1]
    x0, y0 = torch.floor(x), torch.floor(y)
    counts = torch.zeros(b, h * w, dtype=flow.dtype, device=flow.device)
    for xi in (x0, x0 + 1):
        for yi in (y0, y0 + 1):
            weight = (1 - (x - xi).abs()) * (1 - (y - yi).abs())
            inside = (xi >= 0) & (xi <= w - 1) & (yi >= 0) & (yi <= h - 1)
            index = (yi.clamp(0, h - 1) * w + xi.clamp(0, w - 1)).long()
            counts.scatter_add_(1, index, weight * inside.to(weight.dtype))
    return counts.reshape(b, 1, h, w)


def occlusion_mask(flow_reverse: Tensor, threshold: float = 0.95) -> Tensor:
    """Target pixels that the source covers: ``splat_counts(F_{s→t}) > threshold``.

    AF-SfMLearner's ``get_occu_mask_backward`` (threshold 0.95) applied to the *reverse*
    flow — the correspondence network run on ``(target, source)``, which lives on the
    source grid and points into the target. Pixels no source pixel reaches (occluded or
    out of view) get 0. The mask carries no gradient.

    Args:
        flow_reverse: ``(B, 2, H, W)`` full-resolution flow from source pixels to the target.

    Returns:
        ``(B, 1, H, W)`` float mask in {0, 1}.
    """
    with torch.no_grad():
        return (splat_counts(flow_reverse.detach()) > threshold).to(flow_reverse.dtype)
