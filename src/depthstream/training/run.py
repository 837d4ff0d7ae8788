"""From a config to a trained run: build the data, the model and the objective, then fit.

This is what ``depthstream train`` calls; each paradigm contributes one objective class
to :data:`OBJECTIVES` and nothing else.
"""

from __future__ import annotations

import importlib
import sys
from pathlib import Path
from typing import Any

from depthstream.config import ConfigError, ExperimentConfig, to_dict
from depthstream.core.checkpoint import seed_everything
from depthstream.training.supervised import depth_panel, make_validator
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


def has_ground_truth(dataset: Any) -> bool:
    """Whether a :class:`~depthstream.data.sequences.FrameDataset` / ``ClipDataset`` reads GT depth."""
    return bool(getattr(getattr(dataset, "loader", None), "has_depth", False))


def _why_none(dataset: Any) -> str:
    reason = getattr(getattr(dataset, "loader", None), "no_depth_reason", "")
    return f" ({reason.rstrip('.')})" if reason else ""


def choose_validation_score(cfg: ExperimentConfig, objective: Any, train_set: Any, val_set: Any) -> str | None:
    """The validation metric that picks ``best.pt`` (``train.val_score``; ``None`` without a
    validation set), checked against the data before the first epoch.

    ``auto``: ``abs_rel`` where the validation set has ground truth, else the objective's own
    ``validation_score`` (the photometric reprojection error of the self-supervised ones).

    Raises:
        ConfigError: the objective needs ground truth the data lack, or the chosen score
            cannot be computed on this validation set.
    """
    where = f"data.root '{cfg.data.root}' (data.format {cfg.data.format})"
    own = getattr(objective, "validation_score", None)
    if own is None and not has_ground_truth(train_set):
        raise ConfigError(
            f"objective '{cfg.objective.name}' trains on ground-truth depth, but the training split of {where} "
            f"has none{_why_none(train_set)}; train a self-supervised objective (objective.name=monocular, endoscopic or stereo) instead."
        )
    if val_set is None:
        return None
    gt = has_ground_truth(val_set)
    choice = cfg.train.val_score
    if choice == "auto":
        choice = "abs_rel" if gt else own
    if choice is None:
        raise ConfigError(
            f"objective '{cfg.objective.name}' is validated against ground-truth depth, but the validation split "
            f"of {where} has none{_why_none(val_set)}; give a validation split with ground truth (data.split_dir) or "
            "set train.val_score=loss."
        )
    if choice == "abs_rel" and not gt:
        raise ConfigError(
            f"config field 'train.val_score' is abs_rel, but the validation split of {where} has no ground-truth "
            f"depth; use auto{', ' + own if own else ''} or loss."
        )
    if choice == "photometric" and own != "photometric":
        raise ConfigError(
            f"config field 'train.val_score' is photometric, which objective '{cfg.objective.name}' does not "
            "compute; use auto, abs_rel or loss."
        )
    return choice


def check_input_size(model: Any, cfg: ExperimentConfig) -> None:
    """Reject a ``data.height`` x ``data.width`` that the encoder's output stride cannot take.

    The coarsest feature map (stride ``s = max(encoder.strides)``) must be at least 2 x 2
    pixels for the decoder's reflect padding, i.e. each side larger than ``s``.

    Raises:
        ConfigError: naming the sizes the config accepts.
    """
    strides = getattr(getattr(model, "encoder", None), "strides", None)
    if not strides:
        return
    s = int(max(strides))
    h, w = cfg.data.height, cfg.data.width
    if -(-h // s) >= 2 and -(-w // s) >= 2:
        return
    smallest = (s // 32 + 1) * 32  # the smallest multiple of 32 (config rule) above s
    raise ConfigError(
        f"data.height x data.width = {h}x{w} is too small for model.encoder '{cfg.model.encoder}' at output "
        f"stride {s} (its coarsest feature map would be {-(-h // s)}x{-(-w // s)} pixels, the decoder needs "
        f"at least 2x2); this config accepts heights and widths that are multiples of 32 and at least {smallest}."
    )


def train_experiment(cfg: ExperimentConfig, resume: bool = False, on_step=None) -> Path:
    """Train the experiment described by ``cfg``; returns its run directory.

    ``train.seed`` seeds python, numpy and torch before the objective's networks, then again
    before the depth net are built, and the training augmentation draws from it too: two
    runs of one config start from the same weights and see the same batches.
    """
    from depthstream.data.sequences import build_dataset
    from depthstream.models.depth_net import build_depth_net

    seed = cfg.train.seed
    seed_everything(seed)
    objective = build_objective(cfg)  # fail on a bad objective before reading any data
    train_set = build_dataset(cfg.data, "train", train=True, seed=seed)
    try:
        val_set = build_dataset(cfg.data, "val", train=False)
    except FileNotFoundError:
        val_set = None
    if val_set is not None and len(val_set) == 0:
        val_set = None
    score = choose_validation_score(cfg, objective, train_set, val_set)
    seed_everything(seed + 1)  # the depth net's weights do not depend on the objective's networks
    model = build_depth_net(cfg.model)
    check_input_size(model, cfg)
    if cfg.model.init_from and not resume:
        from depthstream.models.preload import preload_weights

        parts = cfg.model.init_parts
        copied = preload_weights(model, cfg.model.init_from, prefixes=tuple(f"{p}." for p in parts))
        print(f"initialised {len(copied)} tensors of the {', '.join(parts)} from {cfg.model.init_from}", file=sys.stderr)
    extra = {"input_size": [cfg.data.height, cfg.data.width], "data_config": to_dict(cfg.data)}
    return fit(
        cfg,
        model,
        objective,
        train_set,
        val_set,
        validate=make_validator(objective, cfg.eval, score or "loss"),
        resume=resume,
        panel=depth_panel,
        on_step=on_step,
        extra_checkpoint=extra,
    )
