"""Online (frame-by-frame) depth with a stateful network, and the batched clip forward.

The recurrent-attention paper's online setting (eq. 5): the depth of frame ``t`` depends on
the current image and the recurrent state carried over from frames ``1 .. t-1``.
:func:`forward_clip` runs that recursion over a ``(B, T, 3, H, W)`` clip (training and
offline evaluation); :class:`Streamer` runs it one frame at a time (a camera, a video) and
keeps the state between calls. Both give the same depths for the same frames.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from PIL import Image
from torch import Tensor, nn

from depthstream.core.images import image_to_tensor as frame_to_tensor  # (3, H, W) float in [0, 1]
from depthstream.inference.predictor import resize_to_image, resize_to_network
from depthstream.models.sequence import forward_clip  # noqa: F401  (re-exported: the loop Streamer must equal)

# the encoder's total stride: the decoder's skip levels need sizes divisible by it
SIZE_MULTIPLE = 32


class Streamer:
    """Stateful frame-by-frame depth: each :meth:`step` continues the sequence of the previous ones.

    The network input size is, in this order: ``input_size`` if given, else the model's
    ``input_size`` attribute (``(H, W)``) if it records one, else the frame's own size
    rounded to the nearest multiple of 32 (at least 32). Frames are resized to it
    (bilinear, antialiased), and the depth is resized back to the frame's size (bilinear
    on depth).

    Args:
        model: a ``DepthNet``; it is put in eval mode (and moved to ``device`` if given).
        device: where to run; default: where the model's parameters are.
        input_size: ``(H, W)`` the network runs at, e.g. its training size ``(192, 640)``.
        runner: what runs a frame, called like the model (e.g. a ``DepthPredictor``'s
            ``runner``); default: :func:`depthstream.inference.backends.make_runner` of
            ``model`` with ``backend`` and ``precision``.
        backend: ``"auto"`` (OpenVINO on CPUs when installed, torch on CUDA), ``"torch"``,
            ``"onnxruntime"``, ``"openvino"`` (:mod:`depthstream.inference.backends`).
        precision: ``"auto"`` (bf16 on CPUs with native bf16), ``"fp32"``, ``"bf16"``; with
            the torch backend also ``"eager"`` (the model itself, fp32: the reference).
    """

    def __init__(
        self,
        model: nn.Module,
        device: torch.device | str | None = None,
        input_size: tuple[int, int] | None = None,
        runner: Any = None,
        backend: str = "auto",
        precision: str = "auto",
    ):
        if device is not None:
            model = model.to(device)
        self.model = model.eval()
        if runner is None:
            from depthstream.inference.backends import make_runner

            runner = make_runner(self.model, backend, precision)
        self.runner = runner
        param = next(model.parameters(), None)
        self.device = (
            torch.device(device)
            if device is not None
            else (param.device if param is not None else torch.device("cpu"))
        )
        size = input_size if input_size is not None else getattr(model, "input_size", None)
        if size is not None:
            if len(size) != 2 or any(int(s) < 1 for s in size):
                raise ValueError(f"input_size must be (height, width), got {size!r}.")
            size = (int(size[0]), int(size[1]))
        self.input_size: tuple[int, int] | None = size
        self.state: Any = None
        self.frame_index = 0

    @classmethod
    def from_checkpoint(
        cls, path: str | Path, device: str = "auto", backend: str = "auto", precision: str = "auto"
    ) -> Streamer:
        """A Streamer of a checkpoint written by ``depthstream train``, at its training input size."""
        from depthstream.inference.predictor import DepthPredictor

        predictor = DepthPredictor.from_checkpoint(path, device=device, precision=precision, backend=backend)
        return cls(predictor.model, device=predictor.device, input_size=predictor.input_size, runner=predictor.runner)

    def reset(self) -> None:
        """Start a new sequence: forget the recurrent state (the next frame uses the initial state)."""
        self.state = None
        self.frame_index = 0

    def _network_size(self, height: int, width: int) -> tuple[int, int]:
        if self.input_size is not None:
            return self.input_size
        h, w = (
            max(SIZE_MULTIPLE, SIZE_MULTIPLE * round(s / SIZE_MULTIPLE)) for s in (height, width)
        )
        return h, w

    def step(self, frame: np.ndarray | Image.Image | Tensor) -> np.ndarray:
        """Depth of the next frame of the sequence, ``(H, W)`` float32 at the frame's resolution.

        Args:
            frame: ``(H, W, 3)`` uint8 array, PIL image, or ``(3, H, W)`` tensor in [0, 1].
        """
        image = frame_to_tensor(frame).to(self.device).unsqueeze(0)
        height, width = image.shape[-2:]
        size = self._network_size(height, width)
        with torch.inference_mode():
            out = self.runner(resize_to_network(image, size), self.state)
            self.state = out["state"]
            depth = resize_to_image(out["depth"], (height, width))
        self.frame_index += 1
        return depth[0, 0].float().cpu().numpy()
