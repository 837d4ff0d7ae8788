"""What a stereo-trained network outputs, and what its checkpoint says about turning that into depth.

A network trained by the stereo objective (``objective.name: stereo``,
:class:`depthstream.training.stereo.StereoObjective`) predicts a left disparity as a fraction
of the image width, not depth; its checkpoint records the disparity scale and the calibration
of its training data, so a predictor can give metric depth without a config file.
"""

from __future__ import annotations

import math
from typing import Any

#: ``DepthPredictor`` output type of a stereo-trained network (left disparity, width fraction).
STEREO_OUTPUT = "stereo_disparity"


def stereo_checkpoint_info(checkpoint: dict[str, Any]) -> dict[str, float] | None:
    """What a checkpoint says about turning a stereo network's output into metric depth.

    A checkpoint is a stereo one when it has ``"output": "stereo_disparity"`` or its saved
    config trained ``objective.name: stereo``. The disparity scale comes from
    ``"disparity_scale"`` or ``config.objective.disparity_scale``; the calibration from
    ``"fx_over_width"`` / ``"baseline"`` entries or the :class:`~depthstream.training.stereo.StereoObjective` buffers saved
    under ``"objective"``.

    Returns:
        ``None`` for a depth network, else ``{"disparity_scale": s, "fx_over_width": f | None,
        "baseline": b | None}`` (``None`` where the checkpoint holds no calibration).
    """
    config = checkpoint.get("config") or {}
    objective_cfg = config.get("objective") or {}
    if (
        checkpoint.get(
            "output", STEREO_OUTPUT if objective_cfg.get("name") == "stereo" else "depth"
        )
        != STEREO_OUTPUT
    ):
        return None
    scale = float(checkpoint.get("disparity_scale", objective_cfg.get("disparity_scale", 0.3)))
    state = checkpoint.get("objective") or {}

    def calibration(name: str) -> float | None:
        value = checkpoint.get(name, state.get(name))
        value = None if value is None else float(value)
        return value if value is not None and math.isfinite(value) and value > 0 else None

    return {
        "disparity_scale": scale,
        "fx_over_width": calibration("fx_over_width"),
        "baseline": calibration("baseline"),
    }
