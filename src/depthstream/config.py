"""Experiment configuration: typed dataclasses, YAML files and ``key=value`` overrides.

A config is a tree of dataclasses (:class:`ExperimentConfig` at the root). YAML files
hold any subset of its fields; ``key=value`` overrides address nested fields with dots
(``optim.lr=2e-4``). ``objective`` is one dataclass per paradigm (:data:`OBJECTIVE_CONFIGS`,
picked by ``objective.name``), and every ``*_args`` map is checked against the dataclass of
the part it configures (:data:`PART_ARGS`). Everything is validated before any work starts:
an unknown key or a value of the wrong type raises :class:`ConfigError` with one sentence
naming the file or override and the field.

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
    """A config file or override is invalid; the message names the field.

    ``key`` is the dotted field at fault (``"optim.lr"``) where one is known: :func:`load_config`
    uses it to name the file or override that set the field.
    """

    def __init__(self, message: str, key: str | None = None):
        super().__init__(message)
        self.key = key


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


# --------------------------------------------------------------------------- objectives
# One dataclass per paradigm: ``objective.name`` picks the class, and a key that is not a
# field of that class is an error. Defaults are each paper's (or its reference code's).


@dataclass
class SupervisedObjectiveConfig:
    """``objective.name: supervised``: masked depth loss + edge-aware smoothness over every
    decoder scale (the recurrent-attention paper's baseline: L1 + 0.001 smoothness)."""

    name: str = "supervised"
    depth_loss: str = "l1"  # l1 | berhu | l2
    smoothness_weight: float = 1e-3


@dataclass
class StereoObjectiveConfig:
    """``objective.name: stereo``: Godard et al.'s left-right consistent loss, eq. 1 of
    "Unsupervised Monocular Depth Estimation with Left-Right Consistency" (arXiv:1609.03677);
    defaults are monodepth's (``monodepth_main.py``: alpha_image_loss 0.85,
    disp_gradient_loss_weight 0.1, lr_loss_weight 1.0; disparity 0.3 · sigmoid)."""

    name: str = "stereo"
    ssim_weight: float = 0.85  # α of α·(1-SSIM)/2 + (1-α)·L1
    appearance_weight: float = 1.0
    smoothness_weight: float = 0.1
    lr_consistency_weight: float = 1.0
    disparity_scale: float = 0.3  # disparity = scale · sigmoid, as a fraction of the width


@dataclass
class MonocularObjectiveConfig:
    """``objective.name: monocular``: monodepth2's per-pixel minimum reprojection with
    auto-masking ("Digging Into Self-Supervised Monocular Depth Estimation", arXiv:1806.01260;
    options.py: SSIM weight 0.85, disparity_smoothness 1e-3)."""

    name: str = "monocular"
    ssim_weight: float = 0.85
    smoothness_weight: float = 1e-3
    automasking: bool = True
    pose_encoder: str = "resnet18"
    pose_pretrained: str = "none"  # none | imagenet | path to a torchvision state-dict file
    # a departure, off by default (0 = monodepth2): with automasking, train the first N epochs
    # on the plain per-pixel minimum reprojection, then with monodepth2's auto-mask (eq. 5)
    automask_start_epoch: int = 0


@dataclass
class EndoscopicObjectiveConfig:
    """``objective.name: endoscopic``: the endoscopic paper's loss (eqs. 7-12 of
    "Self-supervised neural network-based endoscopic monocular 3D reconstruction") on
    AF-SfMLearner's motion, appearance-flow and optical-flow modules (arXiv:2112.08122;
    λ = (0.1, 0.01, 0.001), α = 0.85)."""

    name: str = "endoscopic"
    ssim_weight: float = 0.85
    pose_encoder: str = "resnet18"
    pose_pretrained: str = "none"
    appearance: bool = True  # appearance-flow brightness calibration
    correspondence: bool = True  # optical-flow correspondence module
    lambdas: list[float] = field(default_factory=lambda: [0.1, 0.01, 0.001])  # eq. 7 (λ1, λ2, λ3)
    level_weights: list[float] = field(default_factory=list)  # eq. 12 k_i; empty: 1/n each
    position_smoothness: float = 1e-3


#: ``objective.name`` → its config class
OBJECTIVE_CONFIGS: dict[str, type] = {
    "supervised": SupervisedObjectiveConfig,
    "stereo": StereoObjectiveConfig,
    "monocular": MonocularObjectiveConfig,
    "endoscopic": EndoscopicObjectiveConfig,
}
#: the training signal: one of the classes of :data:`OBJECTIVE_CONFIGS`
ObjectiveConfig = (
    SupervisedObjectiveConfig | StereoObjectiveConfig | MonocularObjectiveConfig | EndoscopicObjectiveConfig
)
#: the fields of the flat objective config that checkpoints saved before the typed ones
LEGACY_OBJECTIVE_FIELDS = frozenset({
    "name", "depth_loss", "smoothness_weight", "ssim_weight", "lr_consistency_weight",
    "appearance_weight", "disparity_scale", "automasking", "pose_encoder", "pose_pretrained",
    "appearance", "correspondence", "lambdas", "level_weights", "position_smoothness",
})


@dataclass
class OptimConfig:
    """Optimiser and learning-rate schedule."""

    lr: float = 1e-4
    betas: list[float] = field(default_factory=lambda: [0.9, 0.999])
    eps: float = 1e-8
    weight_decay: float = 0.0
    schedule: str = "exponential"  # exponential | step | constant
    lr_decay: float = 0.96  # per epoch (exponential) or per step_size epochs (step)
    step_size: int | None = 10  # step schedule: epochs between drops; none: one drop at step_start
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
    # Default auto: on the quickstart the bf16 losses stay within the fp32 run-to-run envelope (an fp32 run
    # with its weights one ulp off drifts as far: benchmarks/bench_train_step.py --loss-curve 50)
    amp: bool | str = "auto"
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
    objective: ObjectiveConfig = field(default_factory=SupervisedObjectiveConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)


# --------------------------------------------------------------------------- part arguments
# ``model.encoder_args`` / ``bottleneck_args`` / ``decoder_args`` and ``data.layout_args`` are
# validated against the dataclass of the part they configure (the tables below): a key that
# is not a field is an error. The dicts keep the keys given, so the part's own defaults apply;
# the defaults here are the builders' (tests/test_config.py compares them with the signatures).


@dataclass
class ResNetEncoderArgs:
    """``resnet18`` / ``resnet34`` / ``resnet50`` (models/encoders.py)."""

    num_input_images: int = 1
    output_stride: int = 32  # 32 | 16 | 8 (dilated last stages)


@dataclass
class ASPPArgs:
    """An ASPP module (models/bottlenecks/aspp.py ``ASPP``; the stereo paper's section 3.4)."""

    rates: list[int] = field(default_factory=lambda: [1, 1, 1, 1])
    out_channels: int = 256
    image_pooling: bool = True
    use_bn: bool = True
    activation: str = "relu"


@dataclass
class DilatedResNet50Args:
    """``resnet50_os`` (models/stereo_encoders.py)."""

    num_input_images: int = 1
    output_stride: int = 32
    block_rates: list[int] | None = None
    aspp_after: str = "none"  # none | block1
    aspp_args: ASPPArgs | None = None


@dataclass
class GodardResNet50Args:
    """``godard_resnet50``: Godard et al.'s BN-free ResNet-50 (models/stereo_encoders.py)."""

    num_input_images: int = 1
    output_stride: int = 64
    block_rates: list[int] | None = None
    dilate: bool = False
    aspp_after: str = "none"  # none | block1
    aspp_args: ASPPArgs | None = None
    always_project: bool = True


@dataclass
class EndoEncoderArgs:
    """``endo_resnet18``: the endoscopic paper's encoder with its attention module (models/endo_depth.py)."""

    num_input_images: int = 1
    attention: bool = True
    attention_pool: int = 2


@dataclass
class NoArgs:
    """A part that takes no arguments (``identity`` bottleneck, ``scared`` layout)."""


@dataclass
class ASPPBottleneckArgs(ASPPArgs):
    """``aspp`` bottleneck: an :class:`ASPPArgs` module on encoder level ``level``."""

    level: int = -1


@dataclass
class NonLocalArgs:
    """``nonlocal`` bottleneck: the endoscopic paper's spatial attention, eqs. 3-6."""

    levels: list[int] = field(default_factory=lambda: [-1])
    inter_channels: int | None = None
    pool: int = 1


@dataclass
class RecurrentArgs:
    """``recurrent`` bottleneck: ConvGRU / ConvLSTM, eqs. 6-7 and modifications 1-3 of the
    recurrent-attention paper (models/bottlenecks/recurrent.py ``RecurrentBottleneck``)."""

    cell: str = "convgru"  # convgru | convlstm
    num_layers: int | None = None
    hidden_channels: int | list[int] | None = None
    kernel_size: int = 3
    activation: str = "tanh"
    modification: str = "none"  # none | fusion | concat | attention
    attention_k: int = 3
    learnable_h0: bool = False
    h0_size: list[int] | None = None
    h0_trainable: bool = True
    residual: bool = False  # decoder gets Z_t + zero-initialised 1x1 conv(output): starts as the baseline


@dataclass
class UNetDecoderArgs:
    """``unet`` decoder (models/decoders.py; ``num_scales`` comes from ``model.num_scales``)."""

    num_output_channels: int = 1
    upsample_mode: str = "nearest"
    channels: list[int] = field(default_factory=lambda: [16, 32, 64, 128, 256])
    use_skips: bool = True
    head_sigmoid_start: float | None = None  # σ0 the heads start at (None: monodepth2's ≈ 0.5)


@dataclass
class EndoDecoderArgs:
    """``endo`` decoder (models/endo_depth.py; ``num_scales`` comes from ``model.num_scales``)."""

    head_layers: int = 2
    upsample_mode: str = "nearest"
    channels: list[int] = field(default_factory=lambda: [16, 32, 64, 128, 256])


@dataclass
class KittiRawLayoutArgs:
    """``data.format: kitti_raw`` reader options beyond ``depth_source`` / ``split_dir``."""

    velodyne_depth: str = "forward"  # forward | camera_z
    velodyne_duplicates: str = "monodepth2"  # monodepth2 | nearest
    pixel_convention: str = "devkit"  # devkit | zero_based


@dataclass
class KittiStereo2015LayoutArgs:
    """``data.format: kitti_stereo2015`` reader options."""

    subset: str = "training"
    disparity: str = "noc"  # noc | occ


@dataclass
class CityscapesLayoutArgs:
    """``data.format: cityscapes`` reader options."""

    images: str = "standard"  # standard (leftImg8bit) | sequence (leftImg8bit_sequence)


@dataclass
class VideoLayoutArgs:
    """``data.format: video`` (an MP4 or a folder of frames): K at the native resolution."""

    intrinsics: list[float] | list[list[float]] | str | None = None  # fx, fy, cx, cy | 3x3 | file
    name: str | None = None


#: part kind → part name → the dataclass of its arguments (built-in parts; a part registered
#: elsewhere is checked only by its builder's signature, in ``models.depth_net``)
PART_ARGS: dict[str, dict[str, type]] = {
    "encoder": {
        "resnet18": ResNetEncoderArgs, "resnet34": ResNetEncoderArgs, "resnet50": ResNetEncoderArgs,
        "resnet50_os": DilatedResNet50Args, "godard_resnet50": GodardResNet50Args,
        "endo_resnet18": EndoEncoderArgs,
    },
    "bottleneck": {
        "identity": NoArgs, "aspp": ASPPBottleneckArgs, "nonlocal": NonLocalArgs, "recurrent": RecurrentArgs,
    },
    "decoder": {"unet": UNetDecoderArgs, "endo": EndoDecoderArgs},
    "layout": {
        "kitti_raw": KittiRawLayoutArgs, "kitti_stereo2015": KittiStereo2015LayoutArgs,
        "scared": NoArgs, "cityscapes": CityscapesLayoutArgs, "video": VideoLayoutArgs,
    },
}
#: where each part's name and arguments sit in the config
_PART_FIELDS = (
    ("encoder", "model.encoder", "model.encoder_args"),
    ("bottleneck", "model.bottleneck", "model.bottleneck_args"),
    ("decoder", "model.decoder", "model.decoder_args"),
    ("layout", "data.format", "data.layout_args"),
)


_CHOICES: dict[str, tuple[str, ...]] = {
    "data.format": ("kitti_raw", "kitti_stereo2015", "scared", "cityscapes", "video"),
    "data.depth_source": ("proj_depth", "velodyne", "dense"),
    "objective.depth_loss": ("l1", "berhu", "l2"),
    "optim.schedule": ("exponential", "step", "constant"),
    "eval.crop": ("garg", "eigen", "none"),
    "eval.gt_mask": ("range", "positive"),
    "eval.resize": ("disparity", "depth"),
    "train.val_score": ("auto", "abs_rel", "photometric", "loss"),
}


def _describe(cls: type, prefix: str) -> str:
    """How an unknown-key message names the dataclass ``cls`` found at ``prefix``."""
    for name, objective in OBJECTIVE_CONFIGS.items():
        if cls is objective:
            return f"a field of the {name} objective"
    return f"a field of '{prefix}'" if prefix else "a top-level field"


def _reject_unknown(cls: type, values: dict[str, Any], prefix: str, what: str) -> None:
    """Raise naming the first key of ``values`` that is not a field of the dataclass ``cls``."""
    known = sorted(f.name for f in dataclasses.fields(cls))
    for key in values:
        if key not in known:
            path = f"{prefix}.{key}" if prefix else str(key)
            raise ConfigError(
                f"unknown config key '{path}', which is not {what} (fields: {', '.join(known) or 'none'}).", path
            )


def _objective(value: Any, path: str) -> Any:
    """The objective dataclass ``value["name"]`` picks (:data:`OBJECTIVE_CONFIGS`), built from ``value``."""
    if not isinstance(value, dict):
        raise ConfigError(f"config field '{path}' must be a mapping, got {value!r}.", path)
    name = value.get("name", "supervised")
    if name not in OBJECTIVE_CONFIGS:
        raise ConfigError(
            f"config field '{path}.name' is {name!r}; choose one of {', '.join(OBJECTIVE_CONFIGS)}.", f"{path}.name"
        )
    return _build(OBJECTIVE_CONFIGS[name], value, path)


def _coerce_union(value: Any, args: tuple, path: str) -> Any:
    """``value`` as the first alternative of a union annotation it fits (``none`` = null)."""
    if type(None) in args and (value is None or (value == "none" and str not in args)):
        return None
    for arg in args:
        if arg is type(None):
            continue
        try:
            return _coerce(value, arg, path)
        except ConfigError:
            continue
    raise ConfigError(f"config field '{path}' has the wrong type: {value!r}.", path)


def _coerce_scalar(value: Any, annotation: Any, path: str) -> Any:
    """``value`` checked against ``bool`` / ``int`` / ``float`` / ``str`` (ints pass as floats)."""
    if annotation is bool and not isinstance(value, bool):
        raise ConfigError(f"config field '{path}' must be true or false, got {value!r}.", path)
    if annotation is int and (not isinstance(value, int) or isinstance(value, bool)):
        raise ConfigError(f"config field '{path}' must be an integer, got {value!r}.", path)
    if annotation is float:
        if not isinstance(value, (int, float)) or isinstance(value, bool):
            raise ConfigError(f"config field '{path}' must be a number, got {value!r}.", path)
        return float(value)
    if annotation is str and not isinstance(value, str):
        raise ConfigError(f"config field '{path}' must be a string, got {value!r}.", path)
    return value


def _coerce(value: Any, annotation: Any, path: str) -> Any:
    """Check ``value`` against a field's type annotation, converting YAML-compatible forms."""
    origin = typing.get_origin(annotation)
    if annotation is Any:
        return value
    if dataclasses.is_dataclass(annotation):
        if not isinstance(value, dict):
            raise ConfigError(f"config field '{path}' must be a mapping, got {value!r}.", path)
        return _build(annotation, value, path)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(annotation)
        if set(args) == set(OBJECTIVE_CONFIGS.values()):
            return _objective(value, path)
        return _coerce_union(value, args, path)
    if origin is list:
        (item_type,) = typing.get_args(annotation) or (Any,)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"config field '{path}' must be a list, got {value!r}.", path)
        return [_coerce(v, item_type, f"{path}[{i}]") for i, v in enumerate(value)]
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"config field '{path}' must be a mapping, got {value!r}.", path)
        return dict(value)
    return _coerce_scalar(value, annotation, path)


def _build(cls: type, values: dict[str, Any], prefix: str = "") -> Any:
    """The dataclass ``cls`` from ``values`` (missing fields keep their defaults), every value checked."""
    hints = typing.get_type_hints(cls)
    _reject_unknown(cls, values, prefix, _describe(cls, prefix))
    kwargs = {}
    for f in dataclasses.fields(cls):
        path = f"{prefix}.{f.name}" if prefix else f.name
        if f.name in values:
            kwargs[f.name] = _coerce(values[f.name], hints[f.name], path)
        elif dataclasses.is_dataclass(hints[f.name]):
            kwargs[f.name] = _build(hints[f.name], {}, path)
    return cls(**kwargs)


def _check_args(cls: type, values: dict[str, Any], path: str, what: str) -> dict[str, Any]:
    """``values`` checked against the part-arguments dataclass ``cls``: the same keys, typed values."""
    if not isinstance(values, dict):
        raise ConfigError(f"config field '{path}' must be a mapping, got {values!r}.", path)
    _reject_unknown(cls, values, path, what)
    hints = typing.get_type_hints(cls)
    out = {}
    for key, value in values.items():
        annotation, key_path = hints[key], f"{path}.{key}"
        nested = [a for a in (annotation, *typing.get_args(annotation)) if dataclasses.is_dataclass(a)]
        if nested and value is not None:
            out[key] = _check_args(nested[0], value, key_path, f"an argument of {nested[0].__name__}")
        else:
            out[key] = _coerce(value, annotation, key_path)
    return out


def check_part_args(kind: str, name: str, args: dict[str, Any], path: str) -> dict[str, Any]:
    """The arguments ``args`` of part ``name`` of ``kind`` (``encoder``, ``bottleneck``,
    ``decoder`` or ``layout``) checked against its dataclass in :data:`PART_ARGS`.

    Returns the same keys with typed values; ``args`` unchanged for a part without a table
    entry (an unknown name is reported where the part is built).

    Raises:
        ConfigError: a key that is not an argument of the part, or a value of the wrong type;
            the message names ``path`` and the key.
    """
    cls = PART_ARGS.get(kind, {}).get(name)
    if cls is None:
        return dict(args)
    what = f"an argument of the {name} layout" if kind == "layout" else f"an argument of {kind} '{name}'"
    return _check_args(cls, args, path, what)


def _check_parts(cfg: ExperimentConfig) -> ExperimentConfig:
    """Every ``*_args`` map of ``cfg`` checked against its part's dataclass (:func:`check_part_args`)."""
    for kind, name_field, args_field in _PART_FIELDS:
        section, name_key = name_field.split(".")
        args_key = args_field.split(".")[1]
        node = getattr(cfg, section)
        setattr(node, args_key, check_part_args(kind, getattr(node, name_key), getattr(node, args_key), args_field))
    return cfg


def validate(cfg: ExperimentConfig) -> ExperimentConfig:
    """Check value ranges and choices that types alone do not express."""
    flat = to_dict(cfg)
    for path, choices in _CHOICES.items():
        section, key = path.split(".")
        if key not in flat[section]:  # a field of another objective
            continue
        value = flat[section][key]
        if value not in choices:
            raise ConfigError(f"config field '{path}' is {value!r}; choose one of {', '.join(choices)}.", path)
    checks = [
        (cfg.data.height > 0 and cfg.data.height % 32 == 0, "data.height", "a positive multiple of 32"),
        (cfg.data.width > 0 and cfg.data.width % 32 == 0, "data.width", "a positive multiple of 32"),
        (cfg.data.sequence_length >= 1, "data.sequence_length", "at least 1"),
        (0 < cfg.model.min_depth < cfg.model.max_depth, "model.min_depth", "positive and below model.max_depth"),
        (0 <= cfg.eval.min_depth < cfg.eval.max_depth, "eval.min_depth", "non-negative and below eval.max_depth"),
        (cfg.optim.lr > 0, "optim.lr", "positive"),
        (cfg.optim.step_size is None or cfg.optim.step_size >= 1, "optim.step_size", "at least 1 or none"),
        (cfg.train.epochs >= 1, "train.epochs", "at least 1"),
        (cfg.train.batch_size >= 1, "train.batch_size", "at least 1"),
        (cfg.train.amp in (True, False, "auto"), "train.amp", "true, false or auto"),
        (1 <= cfg.model.num_scales <= 5, "model.num_scales", "between 1 and 5"),
    ]
    bad_parts = [p for p in cfg.model.init_parts if p not in ("encoder", "bottleneck", "decoder")]
    if bad_parts:
        raise ConfigError(
            f"config field 'model.init_parts' has {bad_parts!r}; choose from encoder, bottleneck, decoder.",
            "model.init_parts",
        )
    for ok, path, what in checks:
        if not ok:
            raise ConfigError(f"config field '{path}' must be {what}.", path)
    return cfg


def to_dict(cfg: Any) -> dict[str, Any]:
    """The config as plain nested dicts (for YAML dumps and checkpoints)."""
    return dataclasses.asdict(cfg)


def upgrade_objective(values: dict[str, Any], full_only: bool = False) -> dict[str, Any]:
    """An objective mapping in the flat shape of checkpoints saved before the typed objectives
    (every paradigm's weights in one, :data:`LEGACY_OBJECTIVE_FIELDS`) → the fields of the
    objective it names; the others were never read by that objective and are dropped.

    Args:
        values: the ``objective`` mapping.
        full_only: map only a complete flat dump (all of :data:`LEGACY_OBJECTIVE_FIELDS`, as a
            resolved ``config.yaml`` of such a run holds it); else any flat key is mapped.

    Returns:
        ``values`` unchanged when it is not in the flat shape (unknown keys stay, to be reported).
    """
    cls = OBJECTIVE_CONFIGS.get(values.get("name", "supervised"))
    keys = set(values)
    flat = keys == LEGACY_OBJECTIVE_FIELDS if full_only else keys <= LEGACY_OBJECTIVE_FIELDS
    if cls is None or not flat:
        return values
    own = {f.name for f in dataclasses.fields(cls)}
    return {k: v for k, v in values.items() if k in own}


def _from_values(values: dict[str, Any], full_only: bool) -> ExperimentConfig:
    """Build, check the part arguments of and validate a config; flat objectives upgraded."""
    if not isinstance(values, dict):
        raise ConfigError(f"a config must be a mapping, got {values!r}.")
    if isinstance(values.get("objective"), dict):
        values = {**values, "objective": upgrade_objective(values["objective"], full_only)}
    return validate(_check_parts(_build(ExperimentConfig, values)))


def from_dict(values: dict[str, Any]) -> ExperimentConfig:
    """Build and validate an :class:`ExperimentConfig` from nested dicts (e.g. a checkpoint's
    ``"config"``). An objective in the flat shape of older checkpoints is mapped to its typed
    class (:func:`upgrade_objective`); unknown keys anywhere else raise :class:`ConfigError`."""
    return _from_values(values, full_only=False)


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


def _origins(values: dict[str, Any], source: str, prefix: str = "") -> dict[str, str]:
    """Every dotted key of ``values`` (``"optim.lr"``, ``"optim"``) → ``source``."""
    out: dict[str, str] = {}
    for key, value in values.items():
        path = f"{prefix}.{key}" if prefix else str(key)
        out[path] = source
        if isinstance(value, dict):
            out.update(_origins(value, source, path))
    return out


def _source_of(key: str | None, origins: dict[str, str]) -> str | None:
    """The file or override that set ``key`` or its nearest parent, if any did."""
    key = (key or "").split("[")[0]
    while key:
        if key in origins:
            return origins[key]
        key = key.rpartition(".")[0]
    return None


def _read_yaml(path: Path) -> tuple[dict[str, Any], dict[str, str]]:
    """A YAML config merged onto its ``base:`` chain, and the file that set each dotted key."""
    if not path.is_file():
        raise ConfigError(f"config file '{path}' does not exist.")
    try:
        values = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as err:
        raise ConfigError(f"config file '{path}' is not valid YAML: {' '.join(str(err).split())}.") from None
    if not isinstance(values, dict):
        raise ConfigError(f"config file '{path}' must hold a mapping at the top level.")
    base = values.pop("base", None)
    origins = _origins(values, str(path))
    if base is not None:
        base_values, base_origins = _read_yaml(path.parent / base)
        values, origins = _deep_merge(base_values, values), {**base_origins, **origins}
    return values, origins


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

    Every key must be a field of its section, of the objective ``objective.name`` picks, or of
    the part a ``*_args`` map configures (:data:`PART_ARGS`); only a complete flat objective
    (a resolved ``config.yaml`` of a run from before the typed objectives) is mapped.

    Args:
        path: YAML file, or ``None`` for the defaults.
        overrides: ``key=value`` strings applied in order.

    Raises:
        ConfigError: one sentence naming the file or override and the field at fault
            (``configs/x.yaml: unknown config key 'objective.foo': it is not a field of the
            monocular objective (fields: ...)``).
    """
    values, origins = ({}, {}) if path is None else _read_yaml(Path(path))
    values = _fix_yaml_floats(values)
    for text in overrides:
        update = parse_override(text)
        values = _deep_merge(values, update)
        origins.update(_origins(update, f"override '{text}'"))
    try:
        return _from_values(values, full_only=True)
    except ConfigError as err:
        source = _source_of(err.key, origins)
        if source is None:
            raise
        raise ConfigError(f"{source}: {err}", err.key) from None


def save_config(cfg: ExperimentConfig, path: str | Path) -> None:
    """Write the resolved config as YAML."""
    Path(path).write_text(yaml.safe_dump(to_dict(cfg), sort_keys=False))
