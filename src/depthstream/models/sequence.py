"""Running a depth network over a clip of consecutive frames, carrying its state.

Used by training (recurrent models learn on 10-frame clips) and by streaming inference,
so both run the very same loop.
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
