"""Prediction on images from a trained checkpoint, with no config file (folders and videos:
:func:`depthstream.inference.files.predict_path`).

>>> predictor = DepthPredictor.from_checkpoint("runs/quickstart/best.pt")   # doctest: +SKIP
>>> depth = predictor.predict(np.asarray(PIL.Image.open("frame.png")))      # (H, W) metres

Stereo-trained networks (``objective.name: stereo``, Godard et al. 2017) predict a left
disparity ``d`` as a fraction of the image width instead of ``1 / (a σ + b)`` depth; the
predictor turns it into metric depth ``fx · B / (d · W)`` with the calibration the checkpoint
recorded from its training data (:func:`depthstream.models.stereo_output.stereo_checkpoint_info`)
or the one passed to :meth:`DepthPredictor.predict` (``fx`` in pixels of the input image,
``baseline``). ``post_process=True`` applies Godard's flip post-processing
(:func:`depthstream.geometry.postprocess.predict_with_flip`) to the disparity, or to the
inverse depth of a depth network.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from PIL import Image

from depthstream.core.checkpoint import load_checkpoint
from depthstream.core.images import image_to_tensor, rgb_array
from depthstream.core.images import resize_antialiased as resize_to_network
from depthstream.geometry.depth import disparity_to_depth
from depthstream.geometry.postprocess import predict_with_flip
from depthstream.models.depth_net import DepthNet
from depthstream.models.stereo_output import STEREO_OUTPUT, stereo_checkpoint_info


def to_tensor_image(image: np.ndarray | Image.Image | torch.Tensor) -> torch.Tensor:
    """``(H, W, 3)`` / ``(H, W)`` / ``(H, W, 4)`` array, PIL image, ``(3, H, W)`` tensor →
    ``(1, 3, H, W)`` float in [0, 1] (:func:`depthstream.core.images.image_to_tensor`);
    a ``(B, 3, H, W)`` tensor is only cast to float."""
    if isinstance(image, torch.Tensor):
        return image.float() if image.dim() == 4 else image_to_tensor(image)[None]
    return image_to_tensor(rgb_array(image))[None]


def file_sha256(path: str | Path) -> str:
    """SHA-256 (hex) of a file's bytes, read in 1 MiB blocks."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def resize_to_image(maps: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """``(B, C, h, w)`` network outputs (depth, disparity) resized back to the image's ``size``
    (bilinear); returned as they are when they already have it."""
    if tuple(maps.shape[-2:]) == tuple(size):
        return maps
    return F.interpolate(maps, size=size, mode="bilinear", align_corners=False)


class DepthPredictor:
    """A trained depth network with its input size: images in, metric depth out.

    Args:
        model: the network.
        input_size: ``(H, W)`` the network was trained at; inputs are resized to it and the
            depth is resized back to the input's resolution.
        device: ``"auto"`` picks CUDA when available.
        output: ``"depth"`` (the network's ``depth`` output) or ``"stereo_disparity"`` (a
            stereo network: channel 0 of its finest map is the left disparity's sigmoid).
        disparity_scale: stereo: disparity = ``disparity_scale · σ`` (monodepth: 0.3).
        fx_over_width, baseline: stereo: the default calibration, focal length as a fraction
            of the image width and the baseline (depth comes in its unit).
        post_process: Godard's flip post-processing of every prediction (not for stateful models).
        backend: what runs the network (:mod:`depthstream.inference.backends`): ``"auto"``
            (OpenVINO on CPUs when installed, bf16 where the CPU has it natively; torch on
            CUDA), ``"torch"``, ``"onnxruntime"`` or ``"openvino"``. Stereo networks need
            their disparity output and run on ``torch`` under ``"auto"``.
        fingerprint: the checkpoint's content hash that keys the compiled-graph cache
            (default: hashed from the model's weights).
    """

    def __init__(
        self,
        model: DepthNet,
        input_size: tuple[int, int],
        device: str = "auto",
        precision: str = "auto",
        output: str = "depth",
        disparity_scale: float = 0.3,
        fx_over_width: float | None = None,
        baseline: float | None = None,
        post_process: bool = False,
        backend: str = "auto",
        fingerprint: str | None = None,
    ):
        from depthstream.core.device import select_device
        from depthstream.inference.backends import make_runner, resolve_backend

        self.device = select_device(device)
        self.model = model.to(self.device).eval()
        if output not in ("depth", STEREO_OUTPUT):
            raise ValueError(f"output must be 'depth' or '{STEREO_OUTPUT}', got {output!r}.")
        if output == STEREO_OUTPUT and backend == "auto":
            backend = "torch"  # the exported graph gives depth, not the stereo disparity
        self.backend = resolve_backend(backend, self.device)
        if output == STEREO_OUTPUT and self.backend != "torch":
            raise ValueError(f"stereo networks run on the torch backend (their disparity output), not '{backend}'.")
        # the default path (benchmarks/bench_depth_net.py): OpenVINO bf16 on the exported
        # graph on CPUs; torch channels_last + fp16 autocast on CUDA
        self.runner = make_runner(self.model, self.backend, precision, fingerprint=fingerprint)
        self.input_size = (int(input_size[0]), int(input_size[1]))
        self.stateful = bool(getattr(getattr(model, "bottleneck", None), "stateful", False))
        if post_process and self.stateful:
            raise ValueError(
                "post_process needs a stateless network (the flipped image would share the state)."
            )
        self.output = output
        self.disparity_scale = float(disparity_scale)
        self.fx_over_width = fx_over_width
        self.baseline = baseline
        self.post_process = bool(post_process)

    @classmethod
    def from_checkpoint(
        cls, path: str | Path, device: str = "auto", precision: str = "auto", post_process: bool = False,
        backend: str = "auto",
    ) -> DepthPredictor:
        """Load a checkpoint written by ``depthstream train`` (``best.pt`` or ``last.pt``).

        ``backend`` as in the class; the compiled graph is cached under the file's SHA-256.
        A stereo checkpoint (:func:`~depthstream.models.stereo_output.stereo_checkpoint_info`) gives
        a ``"stereo_disparity"`` predictor with the checkpoint's disparity scale and calibration.
        """
        ckpt = load_checkpoint(path)
        model = DepthNet.from_payload(ckpt, source=str(path))
        size = ckpt.get("input_size") or [192, 640]
        info = stereo_checkpoint_info(ckpt)
        stereo = {} if info is None else {"output": STEREO_OUTPUT, **info}
        return cls(
            model, (size[0], size[1]), device=device, precision=precision,
            post_process=post_process, backend=backend, fingerprint=file_sha256(path), **stereo,
        )

    def _prepare(self, image: Any) -> tuple[torch.Tensor, tuple[int, int]]:
        x = to_tensor_image(image).to(self.device)
        original = (x.shape[-2], x.shape[-1])
        return resize_to_network(x, self.input_size), original

    def _stereo_disparity(self, x: torch.Tensor) -> torch.Tensor:
        """Left disparity ``(B, 1, h, w)`` (fraction of the width) of a stereo network on ``x``."""
        return self.disparity_scale * self.runner(x)["disp"][0][:, :1].float()

    @torch.inference_mode()
    def predict_disparity(
        self, image: np.ndarray | Image.Image | torch.Tensor, post_process: bool | None = None
    ) -> np.ndarray:
        """Left disparity ``(H, W)`` float32 of a stereo network, as a fraction of the image width.

        At the resolution of ``image`` (bilinear resize; a width fraction does not change with
        it). ``post_process`` (default: the predictor's) applies Godard's flip post-processing.

        Raises:
            ValueError: the network is not a stereo one.
        """
        if self.output != STEREO_OUTPUT:
            raise ValueError("predict_disparity needs a stereo network (output 'stereo_disparity').")
        x, original = self._prepare(image)
        flip = self.post_process if post_process is None else post_process
        disp = predict_with_flip(self._stereo_disparity, x) if flip else self._stereo_disparity(x)
        return resize_to_image(disp, original)[0, 0].cpu().numpy()

    def _stereo_depth(self, image: Any, fx: float | None, baseline: float | None) -> np.ndarray:
        """Metric depth ``fx · B / (d · W)`` of a stereo network, with the given or stored calibration."""
        disp = torch.from_numpy(self.predict_disparity(image))
        width = disp.shape[-1]
        if fx is None and self.fx_over_width is not None:
            fx = self.fx_over_width * width
        baseline = self.baseline if baseline is None else baseline
        if fx is None or baseline is None:
            raise ValueError(
                "this stereo network's checkpoint holds no calibration; pass fx (pixels, at the "
                "input's resolution) and baseline to predict()."
            )
        return disparity_to_depth(disp, width, float(fx), float(baseline)).numpy()

    @torch.inference_mode()
    def predict(
        self,
        image: np.ndarray | Image.Image | torch.Tensor,
        state: Any = None,
        return_state: bool = False,
        fx: float | None = None,
        baseline: float | None = None,
    ):
        """Metric depth ``(H, W)`` float32 at the resolution of ``image``.

        For a recurrent model pass the previous call's state (``return_state=True``) to
        stream; :class:`depthstream.inference.streaming.Streamer` does this for you.
        For a stereo network, ``fx`` (pixels, at the resolution of ``image``) and ``baseline``
        override the checkpoint's calibration (module docstring).
        """
        if self.output == STEREO_OUTPUT:
            depth = self._stereo_depth(image, fx, baseline)
            return (depth, None) if return_state else depth
        x, original = self._prepare(image)
        if self.post_process:  # flip-average the inverse depth (monodepth2 post-processes disparity)
            inverse = predict_with_flip(lambda b: 1.0 / self.runner(b)["depth"].float(), x)
            out = {"depth": 1.0 / inverse}
        else:
            out = self.runner(x, state)
        result = resize_to_image(out["depth"], original)[0, 0].float().cpu().numpy()
        return (result, out.get("state")) if return_state else result
