"""ONNX export of a depth network, with the recurrent state as explicit graph inputs and outputs.

An ONNX graph has no memory between runs, so a stateful model (recurrent bottleneck) is
exported as ``(image, state_in_0, ..., state_in_{n-1}) -> (depth, state_out_0, ...,
state_out_{n-1})``: the caller feeds each frame's ``state_out_*`` back as the next frame's
``state_in_*``, starting from :func:`initial_state_feeds` (the bottleneck's initial state,
i.e. zeros or the learnt ``h0``). The tensors follow the bottleneck's ``state_names``
order, also stored in the model's ONNX metadata (``state_names``). A stateless model is
exported as ``image -> depth``. The batch dimension is dynamic, the image size is fixed.

Uses the TorchScript-based exporter (``torch.onnx.export(..., dynamo=False)``), which
handles the plain tensor code of the bottlenecks without graph breaks.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn

from depthstream.models.bottlenecks.recurrent import initial_state

DEFAULT_OPSET = 17


class _StatefulGraph(nn.Module):
    """``(image, *state) -> (depth, *new_state)`` around a DepthNet, the signature that is traced."""

    def __init__(self, model: nn.Module):
        super().__init__()
        self.model = model

    def forward(self, image: Tensor, *state: Tensor) -> tuple[Tensor, ...]:
        out = self.model(image, tuple(state) if state else None)
        new_state = tuple(out["state"]) if state else ()
        return (out["depth"], *new_state)


def state_input_names(n: int) -> list[str]:
    """``["state_in_0", ..., "state_in_{n-1}"]``."""
    return [f"state_in_{i}" for i in range(n)]


def state_output_names(n: int) -> list[str]:
    """``["state_out_0", ..., "state_out_{n-1}"]``."""
    return [f"state_out_{i}" for i in range(n)]


def initial_state_feeds(
    model: nn.Module, batch: int, height: int, width: int
) -> dict[str, np.ndarray]:
    """The start-of-sequence state as ONNX Runtime feeds ``{"state_in_i": float32 array}`` (empty when stateless)."""
    state = initial_state(model, batch, height, width)
    return {
        name: s.detach().float().cpu().contiguous().numpy()
        for name, s in zip(state_input_names(len(state)), state, strict=True)
    }


def export_onnx(
    model: nn.Module,
    path: str | Path,
    height: int,
    width: int,
    batch: int = 1,
    opset: int = DEFAULT_OPSET,
) -> Path:
    """Export ``model`` to an ONNX file for ``(batch, 3, height, width)`` images in [0, 1].

    Inputs ``image`` (+ ``state_in_i`` for a stateful model), outputs ``depth``
    ``(B, 1, height, width)`` (+ ``state_out_i``); see the module docstring. The model is
    exported in eval mode on the CPU in float32 (the caller's model is left as it was).

    Returns:
        the path written.
    """
    if height < 1 or width < 1 or batch < 1:
        raise ValueError(
            f"height, width and batch must be positive, got {height}, {width}, {batch}."
        )
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    was_training = model.training
    param = next(model.parameters())
    device, dtype = param.device, param.dtype
    model.to(device="cpu", dtype=torch.float32).eval()
    try:
        state = tuple(s.contiguous() for s in initial_state(model, batch, height, width))
        image = torch.rand(batch, 3, height, width, generator=torch.Generator().manual_seed(0))
        inputs = ["image", *state_input_names(len(state))]
        outputs = ["depth", *state_output_names(len(state))]
        with torch.no_grad(), warnings.catch_warnings():
            warnings.filterwarnings(
                "ignore",
                message=".*legacy TorchScript-based ONNX export",
                category=DeprecationWarning,
            )
            torch.onnx.export(
                _StatefulGraph(model),
                (image, *state),
                str(path),
                input_names=inputs,
                output_names=outputs,
                dynamic_axes={name: {0: "batch"} for name in inputs + outputs},
                opset_version=opset,
                dynamo=False,
            )
    finally:
        model.to(device=device, dtype=dtype).train(was_training)
    _write_metadata(path, model, height, width)
    return path


def _write_metadata(path: Path, model: nn.Module, height: int, width: int) -> None:
    import onnx

    proto = onnx.load(str(path))
    names = getattr(getattr(model, "bottleneck", None), "state_names", ())
    entries = {"state_names": ",".join(names), "input_size": f"{height},{width}"}
    for key, value in entries.items():
        prop = proto.metadata_props.add()
        prop.key, prop.value = key, value
    onnx.save(proto, str(path))
