"""Experiment configuration: typed dataclasses, YAML files and ``key=value`` overrides.

A config is a tree of dataclasses (:class:`ExperimentConfig` at the root). YAML files
hold any subset of its fields; ``key=value`` overrides address nested fields with dots
(``optim.lr=2e-4``). Everything is validated before any work starts: an unknown key or a
value of the wrong type raises :class:`ConfigError` with one sentence naming the field.

Plain dataclasses + PyYAML rather than omegaconf: the tree is small, and errors must
name the field in words a user understands.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml


class ConfigError(ValueError):
    """A config file or override is invalid; the message names the field."""


@dataclass
class AugmentConfig:
    """Training augmentation (the supervised paper's defaults)."""

    flip_prob: float = 0.5
    brightness: float = 0.2
    contrast: float = 0.2
    saturation: float = 0.2
    hue: float = 0.1
    jitter_prob: float = 0.5  # share of samples that get colour jitter (monodepth2: 0.5)
    # stereo-style photometric augmentation (Godard et al. 2017); [1, 1] disables each
    gamma: list[float] = field(default_factory=lambda: [1.0, 1.0])
    brightness_scale: list[float] = field(default_factory=lambda: [1.0, 1.0])
    color_shift: list[float] = field(default_factory=lambda: [1.0, 1.0])
    stereo_photometric_prob: float = 0.5
    enabled: bool = True


@dataclass
class DataConfig:
    """Where the frames are and how samples are cut from them."""

    format: str = "kitti_raw"  # kitti_raw | kitti_stereo2015 | scared | cityscapes | video
    root: str = ""
    split_dir: str = ""  # folder holding train_files.txt / val_files.txt / test_files.txt
    height: int = 192
    width: int = 640
    depth_source: str = "proj_depth"  # proj_depth | velodyne | dense
    frame_offsets: list[int] = field(default_factory=lambda: [0])
    stereo: bool = False
    sequence_length: int = 1  # T > 1 gives clips of consecutive frames
    num_workers: int = 0
    layout_args: dict[str, Any] = field(default_factory=dict)  # extra reader arguments (e.g. video intrinsics)
    augment: AugmentConfig = field(default_factory=AugmentConfig)


@dataclass
class ModelConfig:
    """Which parts the depth network is built from (names resolve in ``models.registry``)."""

    encoder: str = "resnet18"
    encoder_args: dict[str, Any] = field(default_factory=dict)  # e.g. {output_stride: 16}
    pretrained: str = "none"  # none | imagenet | path to a torchvision state-dict file
    init_from: str = ""  # a trained checkpoint whose matching weights are copied in first
    init_parts: list[str] = field(default_factory=lambda: ["encoder", "decoder"])  # which parts init_from copies
    bottleneck: str = "identity"
    bottleneck_args: dict[str, Any] = field(default_factory=dict)
    decoder: str = "unet"
    decoder_args: dict[str, Any] = field(default_factory=dict)
    num_scales: int = 4
    min_depth: float = 0.1
    max_depth: float = 100.0


@dataclass
class ObjectiveConfig:
    """The training signal. ``name`` picks the objective; the rest are its weights."""

    name: str = "supervised"  # supervised | stereo | monocular | endoscopic
    depth_loss: str = "l1"  # l1 | berhu | l2
    smoothness_weight: float = 1e-3
    # self-supervised photometric terms (stereo, monocular, endoscopic)
    ssim_weight: float = 0.85  # α of α·(1-SSIM)/2 + (1-α)·L1
    # stereo (Godard et al. 2017)
    lr_consistency_weight: float = 1.0
    appearance_weight: float = 1.0
    disparity_scale: float = 0.3  # disparity = scale · sigmoid, as a fraction of the width
    # monocular / endoscopic (monodepth2, AF-SfMLearner)
    automasking: bool = True
    pose_encoder: str = "resnet18"
    pose_pretrained: str = "none"
    appearance: bool = True  # endoscopic: appearance-flow brightness calibration
    correspondence: bool = True  # endoscopic: optical-flow correspondence module
    lambdas: list[float] = field(default_factory=lambda: [0.1, 0.01, 0.001])  # eqs. 9-11 weights
    level_weights: list[float] = field(default_factory=list)  # eq. 12 k_i; empty: 1/n each
    position_smoothness: float = 1e-3


@dataclass
class OptimConfig:
    """Optimiser and learning-rate schedule."""

    lr: float = 1e-4
    betas: list[float] = field(default_factory=lambda: [0.9, 0.999])
    eps: float = 1e-8
    weight_decay: float = 0.0
    schedule: str = "exponential"  # exponential | step | constant
    lr_decay: float = 0.96  # per epoch (exponential) or per step_size epochs (step)
    step_size: int = 10
    step_start: int = 0  # step schedule: first epoch at which decay begins
    grad_clip: float = 0.0  # max gradient norm; 0 disables


@dataclass
class TrainConfig:
    """The loop: how long, on what, logging and checkpoints."""

    epochs: int = 20
    batch_size: int = 24
    seed: int = 0
    device: str = "auto"  # auto | cpu | cuda | cuda:N
    # mixed precision (training.trainer.resolve_amp): "auto" = bf16 autocast + channels_last on CPUs
    # with native bf16, fp16 + GradScaler on CUDA, float32 otherwise; true behaves as "auto"; false = float32.
    # Default false: on the quickstart the bf16 losses leave bf16 rounding of the fp32 ones after ~10 steps
    # (steps 1-10 within 0.9 %, 26-50 up to 28 %; benchmarks/bench_train_step.py --loss-curve 50)
    amp: bool | str = False
    max_steps_per_epoch: int = 0  # 0: the whole epoch
    log_every: int = 10
    image_every: int = 200
    checkpoint_every: int = 0  # steps between mid-epoch checkpoints; 0: end of epoch only
    out_dir: str = "runs/experiment"
    progress: bool = True
    # DDP (world size > 1): BatchNorm over every process's batch, so a step equals one process
    # on the combined batch (depthstream.training.sync_batchnorm); no effect in one process
    sync_batchnorm: bool = True
    # the validation metric that picks best.pt (lower is better): auto = abs_rel where the
    # validation set has ground truth, else the objective's photometric reprojection error
    val_score: str = "auto"  # auto | abs_rel | photometric | loss


@dataclass
class EvalConfig:
    """Evaluation protocol."""

    min_depth: float = 1e-3
    max_depth: float = 80.0
    crop: str = "garg"  # garg | eigen | none
    median_scaling: bool = False
    post_process: bool = False  # Godard's flip averaging of the prediction
    split: str = "test"
    batch_size: int = 4
    gt_mask: str = "range"  # range (min < gt < max, monodepth2 eigen) | positive (gt > 0, eigen_benchmark)
    resize: str = "disparity"  # prediction -> GT size: disparity (monodepth2) | depth


@dataclass
class ExperimentConfig:
    """The whole experiment."""

    name: str = "experiment"
    data: DataConfig = field(default_factory=DataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    objective: ObjectiveConfig = field(default_factory=ObjectiveConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)


_CHOICES: dict[str, tuple[str, ...]] = {
    "data.format": ("kitti_raw", "kitti_stereo2015", "scared", "cityscapes", "video"),
    "data.depth_source": ("proj_depth", "velodyne", "dense"),
    "objective.name": ("supervised", "stereo", "monocular", "endoscopic"),
    "objective.depth_loss": ("l1", "berhu", "l2"),
    "optim.schedule": ("exponential", "step", "constant"),
    "eval.crop": ("garg", "eigen", "none"),
    "eval.gt_mask": ("range", "positive"),
    "eval.resize": ("disparity", "depth"),
    "train.val_score": ("auto", "abs_rel", "photometric", "loss"),
}


def _coerce(value: Any, annotation: Any, path: str) -> Any:
    """Check ``value`` against a field's type annotation, converting YAML-compatible forms."""
    origin = typing.get_origin(annotation)
    if annotation is Any:
        return value
    if dataclasses.is_dataclass(annotation):
        if not isinstance(value, dict):
            raise ConfigError(f"config field '{path}' must be a mapping, got {value!r}.")
        return _build(annotation, value, path)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(annotation)
        if value is None and type(None) in args:
            return None
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, path)
            except ConfigError:
                continue
        raise ConfigError(f"config field '{path}' has the wrong type: {value!r}.")
    if origin is list:
        (item_type,) = typing.get_args(annotation) or (Any,)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"config field '{path}' must be a list, got {value!r}.")
        return [_coerce(v, item_type, f"{path}[{i}]") for i, v in enumerate(value)]
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"config field '{path}' must be a mapping, got {value!r}.")
        return dict(value)
    if annotation is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"config field '{path}' must be true or false, got {value!r}.")
    if annotation is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise ConfigError(f"config field '{path}' must be an integer, got {value!r}.")
    if annotation is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        raise ConfigError(f"config field '{path}' must be a number, got {value!r}.")
    if annotation is str:
        if isinstance(value, str):
            return value
        raise ConfigError(f"config field '{path}' must be a string, got {value!r}.")
    return value


def _build(cls: type, values: dict[str, Any], prefix: str = "") -> Any:
    hints = typing.get_type_hints(cls)
    known = {f.name for f in dataclasses.fields(cls)}
    for key in values:
        if key not in known:
            where = f"'{prefix}.{key}'" if prefix else f"'{key}'"
            raise ConfigError(
                f"unknown config key {where}; valid keys here are: {', '.join(sorted(known))}."
            )
    kwargs = {}
    for f in dataclasses.fields(cls):
        path = f"{prefix}.{f.name}" if prefix else f.name
        if f.name in values:
            kwargs[f.name] = _coerce(values[f.name], hints[f.name], path)
        elif dataclasses.is_dataclass(hints[f.name]):
            kwargs[f.name] = _build(hints[f.name], {}, path)
    obj = cls(**kwargs)
    return obj


def validate(cfg: ExperimentConfig) -> ExperimentConfig:
    """Check value ranges and choices that types alone do not express."""
    flat = to_dict(cfg)
    for path, choices in _CHOICES.items():
        section, key = path.split(".")
        value = flat[section][key]
        if value not in choices:
            raise ConfigError(f"config field '{path}' is {value!r}; choose one of {', '.join(choices)}.")
    checks = [
        (cfg.data.height > 0 and cfg.data.height % 32 == 0, "data.height", "a positive multiple of 32"),
        (cfg.data.width > 0 and cfg.data.width % 32 == 0, "data.width", "a positive multiple of 32"),
        (cfg.data.sequence_length >= 1, "data.sequence_length", "at least 1"),
        (0 < cfg.model.min_depth < cfg.model.max_depth, "model.min_depth", "positive and below model.max_depth"),
        (0 <= cfg.eval.min_depth < cfg.eval.max_depth, "eval.min_depth", "non-negative and below eval.max_depth"),
        (cfg.optim.lr > 0, "optim.lr", "positive"),
        (cfg.train.epochs >= 1, "train.epochs", "at least 1"),
        (cfg.train.batch_size >= 1, "train.batch_size", "at least 1"),
        (cfg.train.amp in (True, False, "auto"), "train.amp", "true, false or auto"),
        (1 <= cfg.model.num_scales <= 5, "model.num_scales", "between 1 and 5"),
    ]
    bad_parts = [p for p in cfg.model.init_parts if p not in ("encoder", "bottleneck", "decoder")]
    if bad_parts:
        raise ConfigError(f"config field 'model.init_parts' has {bad_parts!r}; choose from encoder, bottleneck, decoder.")
    for ok, path, what in checks:
        if not ok:
            raise ConfigError(f"config field '{path}' must be {what}.")
    return cfg


def to_dict(cfg: Any) -> dict[str, Any]:
    """The config as plain nested dicts (for YAML dumps and checkpoints)."""
    return dataclasses.asdict(cfg)


def from_dict(values: dict[str, Any]) -> ExperimentConfig:
    """Build and validate an :class:`ExperimentConfig` from nested dicts."""
    return validate(_build(ExperimentConfig, values))


def _deep_merge(base: dict[str, Any], update: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in update.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = value
    return out


def parse_override(text: str) -> dict[str, Any]:
    """``"optim.lr=2e-4"`` → ``{"optim": {"lr": 0.0002}}``; the value is parsed as YAML."""
    if "=" not in text:
        raise ConfigError(f"override '{text}' must look like key=value (e.g. optim.lr=2e-4).")
    key, raw = text.split("=", 1)
    key = key.strip()
    if not key:
        raise ConfigError(f"override '{text}' has an empty key.")
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError:
        value = raw
    # YAML 1.1 reads "1e-4" as a string; accept it as the number a user means.
    if isinstance(value, str):
        try:
            value = float(value) if any(c in value for c in ".eE") else value
        except ValueError:
            pass
    out: dict[str, Any] = {}
    node = out
    parts = key.split(".")
    for part in parts[:-1]:
        node = node.setdefault(part, {})
    node[parts[-1]] = value
    return out


def _read_yaml(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise ConfigError(f"config file '{path}' does not exist.")
    try:
        values = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as err:
        raise ConfigError(f"config file '{path}' is not valid YAML: {err}.") from None
    if not isinstance(values, dict):
        raise ConfigError(f"config file '{path}' must hold a mapping at the top level.")
    base = values.pop("base", None)
    if base is not None:
        values = _deep_merge(_read_yaml(path.parent / base), values)
    return values


def _fix_yaml_floats(values: Any) -> Any:
    if isinstance(values, dict):
        return {k: _fix_yaml_floats(v) for k, v in values.items()}
    if isinstance(values, list):
        return [_fix_yaml_floats(v) for v in values]
    if isinstance(values, str):
        try:
            if any(c in values for c in "eE") and any(c.isdigit() for c in values):
                return float(values)
        except ValueError:
            return values
    return values


def load_config(path: str | Path | None = None, overrides: list[str] | tuple[str, ...] = ()) -> ExperimentConfig:
    """Load a YAML config (which may name a ``base:`` file beside it), apply overrides, validate.

    Args:
        path: YAML file, or ``None`` for the defaults.
        overrides: ``key=value`` strings applied in order.

    Raises:
        ConfigError: one sentence naming the file or field at fault.
    """
    values: dict[str, Any] = {} if path is None else _fix_yaml_floats(_read_yaml(Path(path)))
    for text in overrides:
        values = _deep_merge(values, parse_override(text))
    return from_dict(values)


def save_config(cfg: ExperimentConfig, path: str | Path) -> None:
    """Write the resolved config as YAML."""
    Path(path).write_text(yaml.safe_dump(to_dict(cfg), sort_keys=False))
