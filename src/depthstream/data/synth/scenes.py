"""Scene construction: the registry of built-in synthetic scenes.

A scene model is a seeded, deterministic world plus a camera trajectory. Every scene
offers the same small interface (:class:`SceneModel`), which the renderer
(:mod:`depthstream.data.synth.renderer`) and the writers rely on; the scenes themselves
live in :mod:`~depthstream.data.synth.driving` and :mod:`~depthstream.data.synth.endoscopy`.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import torch
from torch import Tensor

from depthstream.data.synth.driving import DrivingScene
from depthstream.data.synth.endoscopy import EndoscopyScene

SCENES: dict[str, type] = {"driving": DrivingScene, "endoscopy": EndoscopyScene}


class SceneModel(Protocol):
    """What every synthetic scene provides."""

    name: str
    unit: str  # "m" or "mm"
    baseline: float | None  # stereo baseline in ``unit``, None for monocular scenes
    num_frames: int

    def pose(self, frame: int) -> np.ndarray:
        """``(4, 4)`` float64 ``T_world_cam`` of the (left) camera."""

    def intrinsics(self, height: int, width: int) -> np.ndarray:
        """``(3, 3)`` float64 intrinsics at ``(height, width)``."""

    def render(
        self,
        frame: int,
        side: str = "left",
        height: int = ...,
        width: int = ...,
        lighting: bool = True,
    ) -> dict[str, Tensor]:
        """``rgb`` ``(H, W, 3)`` float in [0, 1], ``depth`` ``(H, W)`` z-depth (0 = invalid),
        ``moving`` ``(H, W)`` bool."""

    def intersect(self, origins: Tensor, directions: Tensor, frame: int) -> Tensor:
        """``(N, 3)`` world origins and unit directions -> ``(N,)`` distance to the first hit, inf if none."""


def build_scene(
    name: str,
    seed: int,
    num_frames: int,
    device: str | torch.device = "cpu",
    speed: float | None = None,
    lowfreq_texture: float | None = None,
    rotation_scale: float | None = None,
) -> SceneModel:
    """Construct the scene ``name`` (one of :data:`SCENES`) for a ``num_frames`` sequence.
    Driving only (None: the default): ``speed``, the drive's mean speed in m per frame;
    ``lowfreq_texture``, the contrast of a low-frequency pattern on every material
    (:class:`~depthstream.data.synth.driving.DrivingScene`). Endoscopy only:
    ``rotation_scale``, the factor on the endoscope's turning
    (:class:`~depthstream.data.synth.endoscopy.EndoscopyScene`).

    Raises:
        ValueError: unknown scene name, a non-positive frame count, or a driving option for
            another scene.
    """
    if name not in SCENES:
        raise ValueError(
            f"unknown synthetic scene {name!r}; choose one of: {', '.join(sorted(SCENES))}"
        )
    if int(num_frames) < 1:
        raise ValueError(f"num_frames must be at least 1, got {num_frames}")
    options = {k: float(v) for k, v in (("speed", speed), ("lowfreq_texture", lowfreq_texture)) if v is not None}
    if options and name != "driving":
        raise ValueError(f"{', '.join(options)} applies to the driving scene only, not to {name!r}")
    if rotation_scale is not None:
        if name != "endoscopy":
            raise ValueError(f"rotation_scale applies to the endoscopy scene only, not to {name!r}")
        options["rotation_scale"] = float(rotation_scale)
    return SCENES[name](seed=int(seed), num_frames=int(num_frames), device=device, **options)
