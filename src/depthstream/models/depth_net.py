"""The depth network: encoder → bottleneck → decoder, sigmoid → depth, state in and out.

Equation (1) of the recurrent-attention paper, ``Z = f_enc(X)``, ``Ŷ = f_dec(Z)``, with a
bottleneck between them (identity for the per-frame baseline, a recurrent block later, eq.
6-7) that may carry a state from frame to frame. Depth comes from the finest sigmoid map
as ``Ŷ = 1 / (a σ + b)`` bounded to ``[min_depth, max_depth]`` (paper: "Baseline
architecture", 0.1–100 m; monodepth2's ``disp_to_depth``).
"""

from __future__ import annotations

import copy
import dataclasses
import inspect
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from depthstream.config import ConfigError, ModelConfig, check_part_args, from_dict
from depthstream.geometry.depth import disp_to_depth
from depthstream.models.registry import BOTTLENECKS, DECODERS, ENCODERS, lookup


class DepthNet(nn.Module):
    """Encoder + bottleneck + decoder; predicts multi-scale sigmoid maps and metric depth.

    Args:
        encoder: module ``(B, 3, H, W) → list of 5 features`` with ``num_ch_enc``.
        bottleneck: module ``(features, state) → (features, state)`` with ``out_channels`` and
            ``stateful`` (see :mod:`depthstream.models.bottlenecks.identity`).
        decoder: module ``features → list of sigmoid maps``, finest first.
        min_depth, max_depth: depth bounds for :func:`disp_to_depth`.
        model_config: the :class:`~depthstream.config.ModelConfig` it was built from; needed
            by :meth:`checkpoint_payload`.
    """

    def __init__(
        self,
        encoder: nn.Module,
        bottleneck: nn.Module,
        decoder: nn.Module,
        min_depth: float = 0.1,
        max_depth: float = 100.0,
        model_config: ModelConfig | None = None,
    ):
        super().__init__()
        if not 0 < min_depth < max_depth:
            raise ValueError(f"need 0 < min_depth < max_depth, got {min_depth} and {max_depth}.")
        self.encoder = encoder
        self.bottleneck = bottleneck
        self.decoder = decoder
        self.min_depth = float(min_depth)
        self.max_depth = float(max_depth)
        self.model_config = model_config

    @property
    def stateful(self) -> bool:
        """Whether the bottleneck carries a state from frame to frame."""
        return bool(getattr(self.bottleneck, "stateful", False))

    def forward(self, image: Tensor, state: Any = None) -> dict[str, Any]:
        """Predict depth for ``image`` ``(B, 3, H, W)`` in [0, 1], given the bottleneck ``state``.

        Returns:
            ``{"disp": [(B, C, H / 2^s, W / 2^s)] sigmoid maps, finest first,
            "depth": (B, 1, H, W) depth from channel 0 of scale 0 (:func:`disp_to_depth`),
            "state": the bottleneck's new state (``None`` when stateless)}``.
        """
        features = self.encoder(image)
        features, new_state = self.bottleneck(features, state)
        disp = self.decoder(features)
        return {"disp": disp, "depth": self.depth_from_disp(disp[0]), "state": new_state}

    def depth_from_disp(self, disp: Tensor) -> Tensor:
        """Depth ``(N, 1, H, W)`` from channel 0 of the finest sigmoid map ``(N, C, H, W)``
        (:func:`disp_to_depth`), in fp32 even under bf16/fp16 autocast: ``1/(aσ+b)``
        amplifies σ's rounding."""
        return disp_to_depth(disp[:, :1].float(), self.min_depth, self.max_depth)[1]

    def checkpoint_payload(self) -> dict[str, Any]:
        """``{"model_config": dataclasses.asdict(model_config), "model": state_dict}``.

        The trainer adds its own keys (optimiser, epoch, ...) to this dict before saving;
        :meth:`from_checkpoint` reads it back without any config file.
        """
        if self.model_config is None:
            raise ValueError(
                "this DepthNet was built without a ModelConfig; build it with build_depth_net."
            )
        return {"model_config": dataclasses.asdict(self.model_config), "model": self.state_dict()}

    @classmethod
    def from_checkpoint(
        cls, path: str | Path, map_location: str | torch.device = "cpu"
    ) -> DepthNet:
        """Rebuild a :class:`DepthNet` from a checkpoint file written from :meth:`checkpoint_payload`.

        Reads with ``torch.load(weights_only=True)`` (no pickled code runs). The encoder is
        built with ``pretrained="none"`` (the checkpoint holds all weights) while the stored
        config keeps the original value.

        Raises:
            FileNotFoundError: the file does not exist.
            ValueError: naming the file, when it is not such a checkpoint or its weights do
                not fit the stored config.
        """
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"checkpoint '{path}' does not exist.")
        try:
            payload = torch.load(path, map_location=map_location, weights_only=True)
        except Exception as err:  # noqa: BLE001 - one clear message for every unreadable file
            raise ValueError(f"checkpoint '{path}' cannot be read: {err}") from None
        return cls.from_payload(payload, source=str(path)).to(map_location)

    @classmethod
    def from_payload(cls, payload: dict[str, Any], source: str = "the checkpoint") -> DepthNet:
        """Rebuild a :class:`DepthNet` from an already loaded checkpoint dict (see :meth:`from_checkpoint`)."""
        path = source
        if not isinstance(payload, dict) or "model_config" not in payload or "model" not in payload:
            raise ValueError(f"checkpoint '{path}' has no 'model_config' and 'model' entries.")
        try:
            model_cfg = from_dict({"model": payload["model_config"]}).model
        except ConfigError as err:
            raise ValueError(f"checkpoint '{path}' holds an invalid model config: {err}") from None
        model = build_depth_net(dataclasses.replace(model_cfg, pretrained="none"))
        model.model_config = model_cfg
        try:
            model.load_state_dict(payload["model"])
        except RuntimeError as err:
            raise ValueError(f"checkpoint '{path}' does not fit its model config: {err}") from None
        return model


def _build_part(
    table: dict, kind: str, name: str, field: str, args_field: str, args: dict[str, Any], **injected: Any
) -> nn.Module:
    """Look ``name`` up in ``table`` and call its builder with ``args`` (the config's ``*_args``
    map, checked against the part's dataclass by :func:`~depthstream.config.check_part_args`)
    and the ``injected`` arguments (``pretrained``, ``in_channels``, ``num_scales``).

    Config mistakes become :class:`ConfigError` naming the field: an unknown name, an argument
    the part's dataclass does not list, an argument set the builder's signature cannot bind,
    and a ``ValueError`` the builder raises about a value. Any other error raised inside the
    builder (a ``TypeError`` from a bug in a constructor included) surfaces as itself.
    """
    try:
        builder = lookup(table, kind, name)
    except KeyError as err:
        raise ConfigError(f"config field '{field}': {err.args[0]}") from None
    args = check_part_args(kind, name, args, args_field)
    taken = sorted(set(args) & set(injected))
    if taken:
        raise ConfigError(f"config field '{args_field}.{taken[0]}' is set by depthstream itself; remove it.")
    kwargs = {**injected, **args}
    try:
        inspect.signature(builder).bind(**kwargs)
    except TypeError as err:
        raise ConfigError(f"config field '{args_field}' does not fit {kind} '{name}': {err}.") from None
    try:
        return builder(**kwargs)
    except ConfigError:
        raise
    except ValueError as err:
        raise ConfigError(f"config field '{args_field}' ({kind} '{name}'): {err}") from None


def build_depth_net(model_cfg: ModelConfig) -> DepthNet:
    """Build the :class:`DepthNet` a :class:`~depthstream.config.ModelConfig` names.

    Parts resolve through :mod:`depthstream.models.registry`: the encoder gets
    ``pretrained`` (and ``encoder_args`` if the config has that field), the bottleneck gets
    ``in_channels = encoder.num_ch_enc`` plus ``bottleneck_args``, the decoder gets
    ``in_channels = bottleneck.out_channels``, ``num_scales`` plus ``decoder_args``.

    Raises:
        ConfigError: an unknown part name or arguments a part does not accept.
        FileNotFoundError: pretrained weights that are not on disk.
    """
    encoder = _build_part(
        ENCODERS, "encoder", model_cfg.encoder, "model.encoder", "model.encoder_args",
        dict(getattr(model_cfg, "encoder_args", None) or {}), pretrained=model_cfg.pretrained,
    )
    bottleneck = _build_part(
        BOTTLENECKS, "bottleneck", model_cfg.bottleneck, "model.bottleneck", "model.bottleneck_args",
        model_cfg.bottleneck_args, in_channels=list(encoder.num_ch_enc),
    )
    decoder = _build_part(
        DECODERS, "decoder", model_cfg.decoder, "model.decoder", "model.decoder_args",
        model_cfg.decoder_args, in_channels=list(bottleneck.out_channels), num_scales=model_cfg.num_scales,
    )
    return DepthNet(
        encoder, bottleneck, decoder, model_cfg.min_depth, model_cfg.max_depth, model_cfg
    )


INFERENCE_MODES = ("auto", "eager", "fp32", "bf16", "fp16")


def cpu_has_fast_bf16() -> bool:
    """Whether this CPU runs bf16 convolutions natively (AVX512-BF16 or AMX), per torch's checks."""
    checks = [
        getattr(torch.cpu, name, None)
        for name in ("_is_avx512_bf16_supported", "_is_amx_tile_supported")
    ]
    try:
        return any(check() for check in checks if check is not None)
    except RuntimeError:  # pragma: no cover - very old or unusual builds
        return False


def _device_of(model: nn.Module) -> torch.device:
    param = next(model.parameters(), None)
    return param.device if param is not None else torch.device("cpu")


_LOW_PRECISION_LAYERS = (nn.Conv2d, nn.ConvTranspose2d, nn.Linear)


def cast_weights_for_autocast(model: DepthNet, dtype: torch.dtype) -> DepthNet:
    """A frozen copy of ``model`` whose convolution and linear weights are stored in ``dtype``.

    Under bf16/fp16 autocast every convolution casts its fp32 weight at every call (the
    cast cache lives only as long as one autocast region); at batch 1 that is a
    weight-bound third of a recurrent block's time. Casting once keeps autocast's
    arithmetic exactly (the same rounded weights) without the per-frame copies. Left in
    fp32: the decoder's sigmoid heads (they run with autocast disabled), normalisation
    layers and every other parameter (e.g. a learnt initial state).

    Args:
        model: the network; it is not modified.
        dtype: ``torch.bfloat16`` or ``torch.float16``.
    """
    fast = copy.deepcopy(model).requires_grad_(False)
    heads = getattr(getattr(fast, "decoder", None), "heads", None)
    keep = {id(m) for m in heads.modules()} if isinstance(heads, nn.Module) else set()
    for module in fast.modules():
        if isinstance(module, _LOW_PRECISION_LAYERS) and id(module) not in keep:
            module.to(dtype)
    return fast


class InferenceRunner:
    """A :class:`DepthNet` prepared for inference; call it like the model.

    ``runner(image (B, 3, H, W), state=None) -> {"disp", "depth", "state"}`` (as
    :meth:`DepthNet.forward`) under ``torch.inference_mode``, with the image moved to the
    model's device in ``channels_last``, inside the autocast context of :attr:`mode`.
    Outputs are fp32 (the heads and the depth mapping run in fp32 under autocast).
    :attr:`model` is the module that runs: for bf16/fp16 a snapshot of the weights taken
    by :func:`cast_weights_for_autocast` (train the original, then prepare it again).
    """

    def __init__(self, model: DepthNet, mode: str, dtype: torch.dtype | None, channels_last: bool):
        self.model = model
        self.mode = mode
        self.dtype = dtype
        self.channels_last = channels_last
        self.device = _device_of(model)

    def __call__(self, image: Tensor, state: Any = None) -> dict[str, Any]:
        with torch.inference_mode():
            image = image.to(self.device, non_blocking=True)
            if self.channels_last:
                image = image.contiguous(memory_format=torch.channels_last)
            if self.dtype is None:
                return self.model(image, state)
            with torch.autocast(self.device.type, dtype=self.dtype):
                return self.model(image, state)

    def __repr__(self) -> str:
        return f"InferenceRunner(mode={self.mode!r}, device={self.device})"


def optimize_for_inference(model: DepthNet, mode: str = "auto") -> InferenceRunner:
    """The fastest inference variant of ``model`` that keeps the abs_rel change ≤ 1 %.

    Puts ``model`` in eval mode and (except for ``"eager"``) converts its weights to
    ``channels_last`` in place; the returned :class:`InferenceRunner` is called like the
    model. Modes:

    * ``"eager"``: inference_mode, fp32, default memory format (the reference).
    * ``"fp32"``: inference_mode + channels_last.
    * ``"bf16"``: + bf16 autocast (CPU with AVX512-BF16/AMX, or CUDA), the convolution
      weights cast to bf16 once (:func:`cast_weights_for_autocast`).
    * ``"fp16"``: + fp16 autocast (CUDA only), weights cast once likewise.
    * ``"auto"``: CUDA → ``fp16``; CPU with native bf16 → ``bf16``; otherwise ``fp32``.

    Measured with ``python benchmarks/bench_depth_net.py --threads 1 --repeats 9`` (ResNet-18
    U-Net + identity, 192×640, batch 1, random init with the scale-0 logits shifted so the
    median depth is 12 m) on the 2-core Intel Xeon dev machine (AVX512-BF16, AMX; torch
    2.14.1), which other jobs were loading heavily (load average 4-7 on 2 cores). Column A:
    the least-contended run (load ~4, variants timed one after another); column B: variants
    timed in interleaved rounds (load 5-7), so compare ratios within a column::

        variant          A ms   B ms   B / eager   max rel Δdepth   mean rel Δdepth
        eager fp32        218   1059     1.00          0                0
        fp32 (cl)         198    792     0.75          6e-7             2e-8
        bf16 (cl)          73    479     0.45          8e-4             1.5e-4
        jit + freeze      179    875     0.83          6e-7             2e-8
        torch.compile       -    711     0.67          6e-7             2e-8   (compile ~110 s cold)
        ONNX Runtime      141    694     0.66          1e-5             3e-6

    (bf16 here is autocast over fp32 weights; casting the weights once, as this function
    now does, measured 71.5 against 77.8 ms in one idle 2-thread run: README, Benchmarks.)
    16.0 GFLOPs/frame, 14.33 M parameters. bf16 autocast is the clear winner on AMX CPUs
    (3× in the quieter run) and its depth differs from fp32 by 0.015 % on average, far
    inside the 1 % abs_rel bound, because the sigmoid heads and ``1/(aσ+b)`` stay in fp32
    (with bf16 heads the mean difference was 0.98 % at these depths). compile / ONNX give
    ~1.5× in fp32 but cannot carry a recurrent state through this interface, so ``auto``
    does not use them (ONNX export belongs to ``depthstream.inference``). No GPU was
    available to measure ``fp16``; it is chosen on CUDA as the usual fast, precise-enough
    autocast (10-bit mantissa, fp32 heads).

    Raises:
        ValueError: an unknown mode, or one the model's device cannot run.
    """
    if mode not in INFERENCE_MODES:
        raise ValueError(
            f"inference mode must be one of {', '.join(INFERENCE_MODES)}, got {mode!r}."
        )
    device = _device_of(model)
    if mode == "auto":
        if device.type == "cuda":
            mode = "fp16"
        elif device.type == "cpu" and cpu_has_fast_bf16():
            mode = "bf16"
        else:
            mode = "fp32"
    if mode == "fp16" and device.type != "cuda":
        raise ValueError(f"inference mode 'fp16' needs a CUDA model; this one is on {device}.")
    model.eval()
    if mode == "eager":
        return InferenceRunner(model, mode, None, channels_last=False)
    model.to(memory_format=torch.channels_last)
    dtype = {"fp32": None, "bf16": torch.bfloat16, "fp16": torch.float16}[mode]
    if dtype is not None:
        model = cast_weights_for_autocast(model, dtype)
    return InferenceRunner(model, mode, dtype, channels_last=True)
