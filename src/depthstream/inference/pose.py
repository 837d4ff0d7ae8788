"""Relative camera motion between two frames from a trained monocular checkpoint, no config file.

>>> poser = PosePredictor.from_checkpoint("runs/endo_full/best.pt")        # doctest: +SKIP
>>> T_prev_cur = poser.relative_pose(prev_rgb, rgb)                        # (4, 4) numpy

The motion module lives in ``checkpoint["objective"]`` (the objective's ``state_dict``, keys
``"pose_net.*"``) beside the resolved config (``checkpoint["config"]``) and the training
size (``checkpoint["input_size"]``), as :func:`depthstream.training.trainer.fit` writes them.
The pair is fed in the order its objective was trained with
(:func:`depthstream.models.pose.pose_source_target`), so the result is always
``T_prev_cur``: the pose of the current camera in the previous camera's frame (it maps
current-camera points into the previous camera; chaining ``T_world_cur = T_world_prev ·
T_prev_cur`` gives the trajectory, :func:`depthstream.evaluation.trajectory.accumulate_poses`).
The translation has the scale the network learnt (monocular training is scale-free).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from PIL import Image

from depthstream.config import ConfigError, from_dict
from depthstream.core.checkpoint import load_checkpoint
from depthstream.core.images import resize_antialiased
from depthstream.inference.predictor import to_tensor_image
from depthstream.models.pose import POSE_ORDER, PoseNet, build_pose_net, pose_source_target

ImageLike = np.ndarray | Image.Image | torch.Tensor
PREFIX = "pose_net."


class PosePredictor:
    """A trained :class:`~depthstream.models.pose.PoseNet` with its input size and pair order.

    Args:
        pose_net: the network.
        input_size: ``(H, W)`` it was trained at; both frames are resized to it (bilinear,
            antialiased, as the datasets resize).
        order: ``"time"`` or ``"pairs"`` (see :func:`~depthstream.models.pose.pose_source_target`).
        device: ``"auto"`` picks CUDA when available.
    """

    def __init__(self, pose_net: PoseNet, input_size: tuple[int, int], order: str, device: str = "auto"):
        from depthstream.core.device import select_device

        if order not in ("time", "pairs"):
            raise ValueError(f"pose order must be 'time' or 'pairs', got {order!r}.")
        self.device = select_device(device)
        self.pose_net = pose_net.to(self.device).eval()
        self.input_size = (int(input_size[0]), int(input_size[1]))
        self.order = order

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str = "auto") -> PosePredictor:
        """Load the motion module of a ``monocular`` or ``endoscopic`` training checkpoint.

        Reads with ``weights_only=True`` (:func:`~depthstream.core.checkpoint.load_checkpoint`).
        The encoder is rebuilt with ``pretrained="none"``: the checkpoint holds every weight.

        Raises:
            CheckpointError: the file is missing or unreadable.
            ValueError: naming the file, when it holds no config or no pose network, or its
                weights do not fit the config.
        """
        ckpt = load_checkpoint(path)
        if not isinstance(ckpt.get("config"), dict):
            raise ValueError(f"checkpoint '{path}' has no 'config' entry; it was not written by depthstream train.")
        try:
            cfg = from_dict(ckpt["config"])
        except ConfigError as err:
            raise ValueError(f"checkpoint '{path}' holds an invalid config: {err}") from None
        state = {
            k[len(PREFIX):]: v for k, v in (ckpt.get("objective") or {}).items() if k.startswith(PREFIX)
        }
        if not state or cfg.objective.name not in POSE_ORDER:
            raise ValueError(
                f"checkpoint '{path}' holds no pose network (objective '{cfg.objective.name}'); "
                f"train with objective.name {' or '.join(sorted(POSE_ORDER))}."
            )
        net = build_pose_net(cfg, pretrained="none")
        try:
            net.load_state_dict(state)
        except RuntimeError as err:
            raise ValueError(f"checkpoint '{path}': the pose network does not fit its config: {err}") from None
        size = ckpt.get("input_size") or [cfg.data.height, cfg.data.width]
        return cls(net, (size[0], size[1]), POSE_ORDER[cfg.objective.name], device=device)

    def _prepare(self, image: ImageLike) -> torch.Tensor:
        return resize_antialiased(to_tensor_image(image).to(self.device), self.input_size, clamp=True)

    @torch.inference_mode()
    def relative_pose(self, prev_rgb: ImageLike, rgb: ImageLike) -> np.ndarray:
        """``T_prev_cur`` ``(4, 4)`` float64: the current camera's pose in the previous camera's frame.

        Args:
            prev_rgb, rgb: the previous and the current frame, ``(H, W, 3)`` uint8 / PIL /
                ``(3, H, W)`` float tensors in [0, 1]; any resolution (resized to the training size).
        """
        prev, cur = self._prepare(prev_rgb), self._prepare(rgb)
        T = pose_source_target(self.pose_net, prev, cur, -1, self.order)
        return T[0].double().cpu().numpy()

    def __call__(self, prev_rgb: ImageLike, rgb: ImageLike) -> np.ndarray:
        """Same as :meth:`relative_pose`."""
        return self.relative_pose(prev_rgb, rgb)
