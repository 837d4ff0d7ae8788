"""The one masked mean of the losses, in the two forms the references write.

* ``eps`` a number (default ``1e-7``): ``Σ M·x / (Σ M + eps)``, ``M`` a (detached) weight
  map — AF-SfMLearner's form (https://github.com/ShuweiShao/AF-SfMLearner,
  ``trainer_end_to_end.py`` ``compute_losses``: ``(loss * occu_mask_backward).sum() /
  occu_mask_backward.sum()``) with ``eps`` added so that an empty mask gives 0, not NaN;
  the endoscopic photometric, residual-smoothness and auxiliary terms.
* ``eps=None``: ``M`` selects pixels (bool, or 0/1): ``Σ_{M} x / max(|M|, 1)`` written with
  ``torch.where`` sums (no boolean indexing, so no host-device synchronisation), non-finite
  values outside the mask do not leak in and a mask with no pixel gives 0, not NaN —
  Ma & Karaman 2018's ``MaskedL1Loss`` and its L2 / berHu siblings.
"""

from __future__ import annotations

import torch
from torch import Tensor


def masked_mean(values: Tensor, mask: Tensor | None = None, eps: float | None = 1e-7) -> Tensor:
    """Mean of ``values`` ``(B, C, H, W)`` over ``mask`` (same or broadcastable shape).

    ``mask=None``: the plain mean. ``eps`` a number: ``(x · M).sum() / (M.sum() + eps)`` with
    ``M`` detached (weights). ``eps=None``: ``M`` selects, ``Σ_{M} x / max(|M|, 1)`` (module
    docstring).

    Returns:
        scalar.
    """
    if mask is None:
        return values.mean()
    if eps is None:
        mask = mask.bool()
        total = torch.where(mask, values, values.new_zeros(())).sum()
        return total / mask.sum().clamp_min(1).to(values.dtype)
    mask = mask.detach()
    return (values * mask).sum() / (mask.sum() + eps)
