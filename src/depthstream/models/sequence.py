"""Running a depth network over a clip of consecutive frames, carrying its state.

:func:`forward_clip` is the frame-after-frame loop streaming inference must equal;
:func:`forward_clip_batched` gives the same result with the per-frame parts (encoder,
decoder) run once over the whole clip: what training on 10-frame clips runs.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor, nn


def forward_clip(
    model: nn.Module, clip: Tensor, state: Any = None
) -> tuple[Tensor, list[dict[str, Any]], Any]:
    """Run a depth network over a clip, frame after frame, carrying the bottleneck state.

    Gradients flow through the whole clip (truncated back-propagation through time over
    ``T`` frames, the paper's 10-frame training sub-sequences); wrap the call in
    ``torch.no_grad()`` for evaluation.

    Args:
        model: a ``DepthNet``-like module, ``model(image (B, 3, H, W), state) -> {"depth", "state", ...}``.
        clip: ``(B, T, 3, H, W)`` frames in [0, 1], oldest first.
        state: the state before the first frame; ``None`` starts a new sequence.

    Returns:
        ``(depths (B, T, 1, H, W), outputs, final_state)`` where ``outputs[t]`` is the
        model's output dict for frame ``t`` and ``final_state`` the state after the last frame.
    """
    if clip.dim() != 5 or clip.shape[2] != 3:
        raise ValueError(f"clip must have shape (B, T, 3, H, W), got {tuple(clip.shape)}.")
    outputs: list[dict[str, Any]] = []
    for t in range(clip.shape[1]):
        out = model(clip[:, t], state)
        state = out["state"]
        outputs.append(out)
    depths = torch.stack([o["depth"] for o in outputs], dim=1)
    return depths, outputs, state


def _split_clip(x: Tensor, batch: int) -> Tensor:
    """``(B·T, ...)`` → ``(B, T, ...)`` (the inverse of ``flatten(0, 1)``)."""
    return x.reshape(batch, -1, *x.shape[1:])


def clip_maps_batched(model: nn.Module, clip: Tensor, state: Any = None) -> tuple[list[Tensor], list[Any]]:
    """The decoder's maps of every frame of ``clip``, encoder and decoder run once over ``B·T`` frames.

    Only the bottleneck is recurrent: it runs frame after frame in between, carrying its state;
    a level it returns unchanged (the same tensor) is not copied.

    Args:
        model: a ``DepthNet`` (``encoder``, ``bottleneck(features, state)``, ``decoder``).
        clip: ``(B, T, 3, H, W)`` frames in [0, 1], oldest first.
        state: the state before the first frame; ``None`` starts a new sequence.

    Returns:
        ``(disp, states)``: the decoder's maps ``[(B·T, C, H_s, W_s)]`` in ``flatten(0, 1)``
        order, finest first, and the state after each of the ``T`` frames.
    """
    if clip.dim() != 5 or clip.shape[2] != 3:
        raise ValueError(f"clip must have shape (B, T, 3, H, W), got {tuple(clip.shape)}.")
    b, steps = clip.shape[:2]
    features = [_split_clip(f, b) for f in model.encoder(clip.flatten(0, 1))]
    per_step, states = [], []
    for t in range(steps):
        views = [f[:, t] for f in features]
        out, state = model.bottleneck(views, state)
        per_step.append([None if o is v else o for o, v in zip(out, views, strict=True)])
        states.append(state)
    levels = []
    for i, f in enumerate(features):
        if all(step[i] is None for step in per_step):
            levels.append(f.flatten(0, 1))
        else:
            maps = [f[:, t] if step[i] is None else step[i] for t, step in enumerate(per_step)]
            levels.append(torch.stack(maps, dim=1).flatten(0, 1))
    return model.decoder(levels), states


def forward_clip_batched(
    model: nn.Module, clip: Tensor, state: Any = None
) -> tuple[Tensor, list[dict[str, Any]], Any]:
    """:func:`forward_clip` with the per-frame parts run once over all ``B·T`` frames of the clip
    (:func:`clip_maps_batched`).

    In eval mode this is :func:`forward_clip`'s result (same numbers up to float rounding). In
    train mode the encoder's batch norm normalises over the ``B·T`` frames, as the per-frame
    baseline does over its frame batch, instead of over the ``B`` frames of one time step (a
    single frame at one clip per batch: statistics of one image, far from the running
    statistics the evaluation uses).

    Args:
        model: a ``DepthNet``.
        clip: ``(B, T, 3, H, W)`` frames in [0, 1], oldest first.
        state: the state before the first frame; ``None`` starts a new sequence.

    Returns:
        ``(depths (B, T, 1, H, W), outputs, final_state)`` as :func:`forward_clip`;
        ``outputs[t]["disp"]`` are views of the clip's maps.
    """
    b = clip.shape[0]
    flat, states = clip_maps_batched(model, clip, state)
    disp = [_split_clip(d, b) for d in flat]
    depth = _split_clip(model.depth_from_disp(flat[0]), b)
    outputs = [
        {"disp": [d[:, t] for d in disp], "depth": depth[:, t], "state": states[t]}
        for t in range(len(states))
    ]
    return depth, outputs, states[-1]
