"""From a config to a trained run: build the data, the model and the objective, then fit.

This is what ``depthstream train`` calls; each paradigm contributes one objective class
to :data:`OBJECTIVES` and nothing else.
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any

from depthstream.config import ConfigError, ExperimentConfig, to_dict
from depthstream.training.supervised import depth_panel, make_depth_validator
from depthstream.training.trainer import fit

# objective name -> "module:Class"; every class is built as Class(cfg: ExperimentConfig)
OBJECTIVES: dict[str, str] = {
    "supervised": "depthstream.training.supervised:SupervisedObjective",
    "stereo": "depthstream.training.stereo:StereoObjective",
    "monocular": "depthstream.training.monocular:MonocularObjective",
    "endoscopic": "depthstream.training.monocular:EndoscopicObjective",
}


def build_objective(cfg: ExperimentConfig) -> Any:
    """The objective named by ``cfg.objective.name``, built from the whole config."""
    if cfg.objective.name not in OBJECTIVES:
        raise ConfigError(
            f"config field 'objective.name' is {cfg.objective.name!r}; choose one of {', '.join(sorted(OBJECTIVES))}."
        )
    module, cls = OBJECTIVES[cfg.objective.name].split(":")
    try:
        objective_cls = getattr(importlib.import_module(module), cls)
    except (ModuleNotFoundError, AttributeError):
        raise ConfigError(f"objective '{cfg.objective.name}' is not available in this version of depthstream.") from None
    return objective_cls(cfg)


def train_experiment(cfg: ExperimentConfig, resume: bool = False, on_step=None) -> Path:
    """Train the experiment described by ``cfg``; returns its run directory."""
    from depthstream.data.sequences import build_dataset
    from depthstream.models.depth_net import build_depth_net

    objective = build_objective(cfg)  # fail on a bad objective before reading any data
    train_set = build_dataset(cfg.data, "train", train=True)
    try:
        val_set = build_dataset(cfg.data, "val", train=False)
    except FileNotFoundError:
        val_set = None
    if val_set is not None and len(val_set) == 0:
        val_set = None
    model = build_depth_net(cfg.model)
    if cfg.model.init_from and not resume:
        from depthstream.models.preload import preload_weights

        parts = cfg.model.init_parts
        copied = preload_weights(model, cfg.model.init_from, prefixes=tuple(f"{p}." for p in parts))
        print(f"initialised {len(copied)} tensors of the {', '.join(parts)} from {cfg.model.init_from}")
    extra = {"input_size": [cfg.data.height, cfg.data.width], "data_config": to_dict(cfg.data)}
    return fit(
        cfg,
        model,
        objective,
        train_set,
        val_set,
        validate=make_depth_validator(objective, cfg.eval),
        resume=resume,
        panel=depth_panel,
        on_step=on_step,
        extra_checkpoint=extra,
    )
