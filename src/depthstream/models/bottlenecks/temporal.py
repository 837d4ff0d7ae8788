"""Ways to use past hidden states of a recurrent bottleneck (the paper's modifications 1-3).

Maslov & Makarov, "Online supervised attention-based recurrent depth estimation from
monocular video", section "Exploiting previous frames information":

* modification 1, **concat** (eq. 8 with g = concatenation): ``H_t ⊕ H_{t-1}``;
* modification 2, **fusion** (eq. 8 with g = fusion): a learned 1x1 convolution of that
  concatenation back to ``C`` channels (:class:`TemporalFusion`);
* modification 3, **attention** (eqs. 9-12): dot-product scores between the flattened
  layer-1 hidden state at ``t`` and at ``t-s`` (``s = 1..k``), normalised by their sum,
  weight the layer-2 hidden states ``H2_{t-s}`` into a context ``u_t``; the decoder gets
  ``H2_t ⊕ u_t`` (:func:`attention_weights`, :func:`attention_context`, :func:`attend`).

The past states live in fixed-size history tensors ``(B, k, C, h, w)`` whose slot
``s - 1`` holds the state of frame ``t - s``, with a validity mask ``(B, k)`` for the first
frames of a sequence, which have fewer than ``k`` predecessors. Everything is written
without Python branching on tensor values (``torch.where`` instead), so the same code
runs in a batched clip, in a stream, and in an exported ONNX graph.

These few lines are hand-written because no library provides a sum-normalised (non-softmax)
attention over convolutional feature maps.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

# Below this, a sum of (clamped) scores counts as zero and the weights fall back to uniform.
SCORE_EPS = 1e-12


def _check_history(h1_t: Tensor, past_h1: Tensor, valid: Tensor) -> None:
    """Raise ValueError unless ``past_h1`` is ``(B, k, *h1_t.shape[1:])`` and ``valid`` is ``(B, k)``."""
    if torch.jit.is_tracing():  # shapes are symbolic while exporting with a dynamic batch
        return
    if past_h1.dim() != 5 or past_h1.shape[0] != h1_t.shape[0] or past_h1.shape[2:] != h1_t.shape[1:]:
        raise ValueError(
            f"past_h1 must have shape (B, k, C, h, w) matching h1_t {tuple(h1_t.shape)}, got {tuple(past_h1.shape)}."
        )
    if valid.shape != past_h1.shape[:2]:
        raise ValueError(f"valid must have shape (B, k) = {tuple(past_h1.shape[:2])}, got {tuple(valid.shape)}.")


def attention_weights(
    h1_t: Tensor, past_h1: Tensor, valid: Tensor, eps: float = SCORE_EPS
) -> Tensor:
    """Alignment weights ``alpha_t(s)`` of eqs. 9-10 over the ``k`` past slots.

    ``score(H1_t, H1_{t-s})`` is the scalar product of the two hidden states flattened to
    vectors (eq. 9); the weights are the scores divided by their sum over ``s`` (eq. 10,
    no softmax, as the paper prescribes).

    The paper's formula is undefined when the sum is zero and meaningless when scores are
    negative (weights outside ``[0, 1]``, or huge weights when the sum is near zero). Rule
    used here, which equals eq. 10 whenever every valid score is positive:

    1. scores of invalid slots are dropped and every score is clamped at 0 (ReLU): a past
       state anti-aligned with the present one gets no weight;
    2. weights = clamped scores / their sum over the valid slots;
    3. if that sum is ``<= eps`` (all valid scores ``<= 0``), the weights are uniform over
       the valid slots;
    4. if no slot is valid (first frame of a sequence) all weights are 0; :func:`attend`
       then uses ``u_t = H2_t``.

    Scores are computed in float32 (a sum over ``C*h*w`` products overflows float16).

    Args:
        h1_t: layer-1 hidden state at ``t``, ``(B, C, h, w)``.
        past_h1: layer-1 hidden states at ``t-1 .. t-k`` (slot ``s-1`` = ``t-s``), ``(B, k, C, h, w)``.
        valid: 1 where a slot holds a real past state, else 0, ``(B, k)`` (any dtype).
        eps: threshold under which the score sum counts as zero.

    Returns:
        weights ``(B, k)`` in float32: non-negative, summing to 1 over the valid slots of
        each sample (0 everywhere for a sample with no valid slot).
    """
    _check_history(h1_t, past_h1, valid)
    mask = valid.to(torch.float32)
    query = h1_t.flatten(1).to(torch.float32).unsqueeze(2)  # (B, N, 1)
    keys = past_h1.flatten(2).to(torch.float32)  # (B, k, N)
    scores = torch.bmm(keys, query).squeeze(2)  # (B, k), eq. 9
    scores = scores.clamp_min(0.0) * mask
    total = scores.sum(dim=1, keepdim=True)
    uniform = mask / mask.sum(dim=1, keepdim=True).clamp_min(1.0)
    normalised = scores / total.clamp_min(eps)  # eq. 10
    return torch.where(total > eps, normalised, uniform)


def attention_context(weights: Tensor, past_h2: Tensor) -> Tensor:
    """Context vector ``u_t = sum_s alpha_t(s) H2_{t-s}`` of eq. 11.

    Args:
        weights: ``(B, k)`` from :func:`attention_weights`.
        past_h2: layer-2 hidden states at ``t-1 .. t-k``, ``(B, k, C, h, w)``.

    Returns:
        ``u_t`` of shape ``(B, C, h, w)`` in the dtype of ``past_h2``.
    """
    if not torch.jit.is_tracing() and weights.shape != past_h2.shape[:2]:
        raise ValueError(
            f"weights must have shape (B, k) = {tuple(past_h2.shape[:2])}, got {tuple(weights.shape)}."
        )
    w = weights.to(past_h2.dtype).reshape(*weights.shape, 1, 1, 1)
    return (w * past_h2).sum(dim=1)


def attend(h1_t: Tensor, h2_t: Tensor, past_h1: Tensor, past_h2: Tensor, valid: Tensor) -> Tensor:
    """The attention context of eqs. 9-11 with the no-past rule: ``u_t = H2_t`` when no slot is valid.

    With no past state (the first frame of a sequence) the current layer-2 state is the
    only context available; using it (rather than zeros) keeps the decoder input
    ``H2_t ⊕ u_t`` on the same scale at every frame of a sequence.

    The same numbers as :func:`attention_weights` followed by :func:`attention_context`
    (the equation-by-equation reference, tested equal to 1e-5), computed in one pass:
    the ``k`` scores of eq. 9 as one batched product of the stored layer-1 states (the
    keys, kept as they are in the history: nothing is recomputed for past frames) with
    the query, and the weighted sum of eq. 11 as one batched product with the stored
    layer-2 states, instead of a ``(B, k, C, h, w)`` broadcast product and a reduction.

    Args:
        h1_t: layer-1 hidden state at ``t``, ``(B, C1, h, w)``.
        h2_t: layer-2 hidden state at ``t``, ``(B, C2, h, w)``.
        past_h1: ``(B, k, C1, h, w)``; past_h2: ``(B, k, C2, h, w)``; valid: ``(B, k)``.

    Returns:
        ``u_t`` of shape ``(B, C2, h, w)``, in the dtype of ``past_h2``.
    """
    _check_history(h1_t, past_h1, valid)
    b, k = past_h1.shape[0], past_h1.shape[1]
    mask = valid.to(torch.float32)
    with torch.autocast(h1_t.device.type, enabled=False):  # float32 products, as the docstrings say
        keys = past_h1.reshape(b, k, -1).to(torch.float32)  # (B, k, N1): the stored states
        query = h1_t.reshape(b, -1, 1).to(torch.float32)  # (B, N1, 1)
        scores = torch.bmm(keys, query).squeeze(2).clamp_min(0.0) * mask  # eq. 9, clamped, masked
        total = scores.sum(dim=1, keepdim=True)
        count = mask.sum(dim=1, keepdim=True)
        weights = torch.where(  # eq. 10, uniform where every valid score is <= 0
            total > SCORE_EPS, scores / total.clamp_min(SCORE_EPS), mask / count.clamp_min(1.0)
        )
        values = past_h2.reshape(b, k, -1)  # (B, k, N2)
        context = torch.bmm(weights.unsqueeze(1).to(values.dtype), values).reshape(h2_t.shape)  # eq. 11
    return torch.where(count.reshape(b, 1, 1, 1) > 0, context, h2_t)


def attend_reference(h1_t: Tensor, h2_t: Tensor, past_h1: Tensor, past_h2: Tensor, valid: Tensor) -> Tensor:
    """:func:`attend` written equation by equation (:func:`attention_weights`, then
    :func:`attention_context`, then the no-past rule): the formulation :func:`attend` must equal."""
    weights = attention_weights(h1_t, past_h1, valid)
    context = attention_context(weights, past_h2)
    has_past = (valid.to(torch.float32).sum(dim=1) > 0).reshape(-1, 1, 1, 1)
    return torch.where(has_past, context, h2_t)


def push_history(history: Tensor, current: Tensor) -> Tensor:
    """Shift a ``(B, k, ...)`` history by one frame: slot 0 becomes ``current``, the oldest slot drops.

    Args:
        history: ``(B, k, *S)`` with slot ``s-1`` holding frame ``t-s``.
        current: ``(B, *S)``, the state of frame ``t``.

    Returns:
        ``(B, k, *S)`` for the next frame (slot ``s-1`` = frame ``t+1-s``).
    """
    return torch.cat([current.unsqueeze(1).to(history.dtype), history[:, :-1]], dim=1)


def concat_previous(h_t: Tensor, h_prev: Tensor) -> Tensor:
    """Modification 1 (eq. 8, g = concatenation): ``H_t ⊕ H_{t-1}`` along channels, ``(B, 2C, h, w)``."""
    return torch.cat([h_t, h_prev], dim=1)


class TemporalFusion(nn.Module):
    """Modification 2 (eq. 8, g = fusion): a 1x1 convolution of ``H_t ⊕ H_{t-1}`` back to ``C`` channels.

    The paper does not say how the fusion is initialised. It starts here as the identity
    on ``H_t`` (weights ``[I, 0]``, bias 0), so that a decoder preloaded from the baseline
    (the paper's "+ weights" rows) sees the same input at the start of fine-tuning; the
    weights on ``H_{t-1}`` are learnt from there.
    """

    def __init__(self, channels: int):
        super().__init__()
        self.conv = nn.Conv2d(2 * channels, channels, kernel_size=1)
        with torch.no_grad():
            self.conv.weight.zero_()
            self.conv.weight[:, :channels, 0, 0].copy_(torch.eye(channels))
            self.conv.bias.zero_()

    def forward(self, h_t: Tensor, h_prev: Tensor) -> Tensor:
        """``(B, C, h, w), (B, C, h, w) -> (B, C, h, w)``."""
        return self.conv(concat_previous(h_t, h_prev))
