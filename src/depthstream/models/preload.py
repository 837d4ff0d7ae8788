"""Initialising a network from another trained checkpoint (the recurrent paper's "+ weights").

The recurrent models of Table 1 "+ weights" start from the per-frame baseline: its
encoder and decoder weights are copied in exactly, the new recurrent block starts fresh.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn


def preload_weights(
    model: nn.Module,
    checkpoint: str | Path | dict,
    prefixes: tuple[str, ...] = ("encoder.", "decoder."),
) -> list[str]:
    """Copy every tensor of ``checkpoint["model"]`` whose name starts with one of ``prefixes``
    and whose shape matches into ``model``; returns the names copied.

    Raises:
        ValueError: nothing matched (the checkpoint is of another architecture), naming it.
    """
    from depthstream.core.checkpoint import load_checkpoint

    source = checkpoint if isinstance(checkpoint, dict) else load_checkpoint(checkpoint)["model"]
    if "model" in source and isinstance(source["model"], dict):
        source = source["model"]
    target = model.state_dict()
    copied = []
    with torch.no_grad():
        for name, value in source.items():
            if name.startswith(prefixes) and name in target and target[name].shape == value.shape:
                target[name].copy_(value)
                copied.append(name)
    if not copied:
        where = checkpoint if not isinstance(checkpoint, dict) else "the given state dict"
        raise ValueError(f"no weights of {where} match this model's {', '.join(prefixes)} parts.")
    return copied
