"""Normalised cross-correlation between a target frame and a synthesised frame (eq. 13).

The endoscopy paper scores a model without ground truth by warping a source frame ``s``
into the target view with the predicted depth and pose, and correlating the synthesised
frame ``t̂`` with the target ``t`` ("a coefficient closer to 1 indicates greater
similarity"). Its eq. 13 is the *squared local* NCC of the registration papers it cites
(refs. [41, 42], VoxelMorph's ``NCC`` loss): its numerator is squared, its sum runs over
pixels ``p`` of sums over each pixel's neighbourhood ``p_i`` with local means; the printed
denominator lacks its squares, which we read as the local variances::

    cc(p) = (Σ_i (s_i - s̄_p)(t_i - t̄_p))² / (Σ_i (s_i - s̄_p)² · Σ_i (t_i - t̄_p)²)

Forms (:data:`NCC_FORMS`), by name:

* ``window=w, form="squared"`` — eq. 13 (the default of
  :func:`depthstream.evaluation.endoscopy.evaluate_ncc`, ``w = 9``): ``cc(p)`` over a
  ``w × w`` window (summed over channels too), averaged over the pixels, in ``[0, 1]``.
  Squaring makes it *sign-invariant*: an inverted image (``a < 0`` below) scores 1 too.
* ``window=w, form="signed"`` — the same windows without the square,
  ``(Σ_i …) / sqrt(Σ_i … · Σ_i …)``, in ``[-1, 1]``: anti-correlated windows count as bad.
* ``window=None`` (the default of :func:`ncc`) — the global zero-mean normalised
  correlation (Pearson coefficient) over all valid pixels and channels, ``form="signed"``
  by default (``"squared"`` gives its square).

All are invariant to an affine brightness change ``a·I + b`` with ``a > 0`` of either
image (the squared forms also for ``a < 0``), which is why the paper uses the metric under
the inter-frame brightness changes of endoscopy.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

#: the NCC forms of :func:`ncc` (see the module)
NCC_FORMS = ("squared", "signed")


def _as_mask(mask: Tensor | None, like: Tensor) -> Tensor:
    """``(B, 1, H, W)`` float weights from an optional bool / float mask."""
    if mask is None:
        return torch.ones_like(like[:, :1])
    if mask.dim() == 3:
        mask = mask.unsqueeze(1)
    if mask.shape[0] != like.shape[0] or mask.shape[-2:] != like.shape[-2:] or mask.shape[1] != 1:
        raise ValueError(
            f"ncc: mask must be (B, 1, H, W) matching the images {tuple(like.shape)}, "
            f"got {tuple(mask.shape)}"
        )
    return mask.to(like.dtype)


def _window_sum(x: Tensor, window: int) -> Tensor:
    """Sum of ``x`` ``(B, C, H, W)`` over channels and a ``window × window`` neighbourhood
    (zero padding, as VoxelMorph's ``conv`` with ``padding=w//2``) -> ``(B, 1, H, W)``."""
    kernel = x.new_ones(1, 1, window, window)
    return F.conv2d(x.sum(dim=1, keepdim=True), kernel, padding=window // 2)


def ncc(
    a: Tensor,
    b: Tensor,
    mask: Tensor | None = None,
    window: int | None = None,
    eps: float = 1e-8,
    form: str | None = None,
) -> Tensor:
    """Normalised cross-correlation of two images, one value per image (eq. 13).

    Args:
        a: ``(B, C, H, W)`` first image (e.g. the target frame ``t``).
        b: ``(B, C, H, W)`` second image (e.g. the synthesised frame ``t̂``).
        mask: optional ``(B, 1, H, W)`` (or ``(B, H, W)``) bool / {0, 1} mask of the pixels
            to use (e.g. the warp's ``valid`` mask); default all pixels.
        window: ``None`` for the global zero-mean normalised correlation (Pearson
            coefficient over all masked pixels and channels, in ``[-1, 1]``); an odd
            integer ``w`` for the local NCC of eq. 13 / refs. [41, 42] / VoxelMorph: the
            squared (or, with ``form="signed"``, signed) correlation over each pixel's
            ``w × w × C`` neighbourhood (masked pixels left out of the sums), averaged over
            the masked pixels, in ``[0, 1]`` (``[-1, 1]`` signed).
        eps: added to the denominator; a constant image (or window) scores 0.
        form: ``"squared"`` or ``"signed"`` (:data:`NCC_FORMS`); default ``"signed"``
            for the global coefficient and ``"squared"`` (eq. 13) for a ``window``.

    Returns:
        ``(B,)`` correlation per image (1 for identical images up to ``a·I + b``, ``a > 0``).
    """
    if form is None:
        form = "signed" if window is None else "squared"
    if form not in NCC_FORMS:
        raise ValueError(f"ncc: form must be one of {', '.join(NCC_FORMS)}, got {form!r}")
    if a.shape != b.shape or a.dim() != 4:
        raise ValueError(
            f"ncc: images must both be (B, C, H, W), got {tuple(a.shape)} and {tuple(b.shape)}"
        )
    m = _as_mask(mask, a)
    if window is None:
        w = m.expand_as(a)
        n = w.sum(dim=(1, 2, 3)).clamp(min=1.0)
        mean_a = (w * a).sum(dim=(1, 2, 3)) / n
        mean_b = (w * b).sum(dim=(1, 2, 3)) / n
        da = a - mean_a.view(-1, 1, 1, 1)
        db = b - mean_b.view(-1, 1, 1, 1)
        cross = (w * da * db).sum(dim=(1, 2, 3))
        var_a = (w * da * da).sum(dim=(1, 2, 3))
        var_b = (w * db * db).sum(dim=(1, 2, 3))
        r = cross / (torch.sqrt(var_a * var_b) + eps)
        return r if form == "signed" else r * r

    if window < 1 or window % 2 == 0:
        raise ValueError(f"ncc: window must be a positive odd integer, got {window}")
    n = _window_sum(m.expand_as(a), window)  # masked samples in each window (times C)
    sa, sb = _window_sum(m * a, window), _window_sum(m * b, window)
    saa, sbb, sab = (
        _window_sum(m * a * a, window),
        _window_sum(m * b * b, window),
        _window_sum(m * a * b, window),
    )
    n_safe = n.clamp(min=1.0)
    cross = sab - sa * sb / n_safe
    var_a = (saa - sa * sa / n_safe).clamp(min=0.0)
    var_b = (sbb - sb * sb / n_safe).clamp(min=0.0)
    if form == "squared":
        cc = cross * cross / (var_a * var_b + eps)
    else:  # the square root of the squared form's denominator, so signed² == squared
        cc = cross / torch.sqrt(var_a * var_b + eps)
    return (cc * m).sum(dim=(1, 2, 3)) / m.sum(dim=(1, 2, 3)).clamp(min=1.0)
