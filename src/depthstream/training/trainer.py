"""The one training loop, for every paradigm.

The loop knows nothing about depth, stereo or pose: an *objective* turns a batch into
named losses (``objective(model, batch) -> (losses, outputs)`` with ``losses["loss"]``
the total), and the loop does the rest: optimiser and schedule, AMP, gradient clipping,
DistributedDataParallel under ``torchrun``, TensorBoard, a progress bar, validation each
epoch, and checkpoints (last + best, atomic) from which a killed run resumes exactly.

The loop alone calls ``zero_grad``, ``backward`` and ``step``. An objective that trains a
network of its own in a separate optimisation (the endoscopic paper's correspondence stage)
declares it as a :class:`Stage` (``objective.stages()``: its losses, optimiser, schedule and
the modes of its modules), and :func:`train_step` runs every stage before the main loss.
:func:`fit` is a short loop over the named steps of a :class:`TrainingRun` (set-up, train
epoch, end of epoch with ``last.pt``, validation with ``best.pt``, ``metrics.json``).

Repeatable runs: each epoch's sample order is a permutation drawn from ``seed + epoch``;
a dataset draws every sample's augmentation from its own generator seeded by ``(seed,
epoch, index)`` (its ``set_epoch`` is called before each epoch; the global generators are
never reseeded per sample), so the batches do not depend on ``data.num_workers``, and a
resumed run sees the same batches as an uninterrupted one. The DataLoader gets a generator
of its own, so loading data never draws from the global torch generator that the loop's
own randomness (dropout, tie-break noise) uses; that one is seeded from ``train.seed`` here
and saved in every checkpoint. The networks' initial weights are the caller's: build them
after :func:`~depthstream.core.checkpoint.seed_everything` (as
:func:`depthstream.training.run.train_experiment` does).

Validation: ``validate(model, loader) -> metrics`` runs after ``last.pt`` is written, so a
failing or killed validation never costs the epoch; ``validate.score`` (when set) names
the metric that picks ``best.pt`` (lower is better), and each ``metrics.json`` record says
which one it was (``"score"``) and whether it improved (``"best"``).

Under DDP with ``train.sync_batchnorm`` (default), BatchNorm layers of the model and of the
objective's networks normalise over the batch of every process
(:mod:`depthstream.training.sync_batchnorm`).
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable, Iterable, Sequence
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import torch
import torch.distributed as dist
from torch import Tensor, nn
from torch.utils.data import DataLoader, Dataset

from depthstream.config import ExperimentConfig, OptimConfig, save_config, to_dict
from depthstream.core.checkpoint import (
    load_checkpoint,
    rng_state,
    save_checkpoint,
    seed_everything,
    set_rng_state,
)
from depthstream.core.device import select_device
from depthstream.training.sync_batchnorm import convert_sync_batchnorm


class NonFiniteLossError(RuntimeError):
    """The loss became NaN or infinite; the last good checkpoint is left intact."""


class Objective(Protocol):
    """Turns a batch into losses. ``losses["loss"]`` is what the loop minimises.

    An objective may also have ``stages() -> list[Stage]``: optimisation stages of its own
    networks that the loop runs before this loss in every training step (:class:`Stage`).
    """

    def __call__(self, model: nn.Module, batch: dict[str, Any]) -> tuple[dict[str, Tensor], dict[str, Any]]: ...


# ----------------------------------------------------------------------------- helpers


def move_to_device(batch: Any, device: torch.device) -> Any:
    """Move every tensor inside nested dicts / lists to ``device``."""
    if isinstance(batch, Tensor):
        return batch.to(device, non_blocking=True)
    if isinstance(batch, dict):
        return {k: move_to_device(v, device) for k, v in batch.items()}
    if isinstance(batch, (list, tuple)):
        return type(batch)(move_to_device(v, device) for v in batch)
    return batch


def build_optimizer(params: Iterable[nn.Parameter], cfg: OptimConfig) -> torch.optim.Optimizer:
    """Adam with the configured lr, betas, eps and weight decay."""
    return torch.optim.Adam(
        [p for p in params if p.requires_grad],
        lr=cfg.lr,
        betas=(cfg.betas[0], cfg.betas[1]),
        eps=cfg.eps,
        weight_decay=cfg.weight_decay,
    )


def lr_factor(epoch: int, cfg: OptimConfig) -> float:
    """Multiplier of the base learning rate at ``epoch`` (0-based).

    * ``exponential``: ``lr_decay ** epoch`` (the recurrent paper: 0.96 per epoch);
    * ``step``: 1 before ``step_start``, then ``lr_decay`` more every ``step_size`` epochs
      (the stereo paper: constant 30 epochs then halved every 10 → start 30, size 10, 0.5);
      ``step_size`` none: one drop at ``step_start`` (monodepth2: ×0.1 after 15 epochs);
    * ``constant``: 1.
    """
    if cfg.schedule == "exponential":
        return cfg.lr_decay**epoch
    if cfg.schedule == "step":
        if epoch < cfg.step_start:
            return 1.0
        drops = 1 if cfg.step_size is None else (epoch - cfg.step_start) // cfg.step_size + 1
        return cfg.lr_decay**drops
    return 1.0


def epoch_order(num_samples: int, seed: int, epoch: int) -> list[int]:
    """The sample order of one epoch: a permutation seeded by ``seed + epoch``."""
    generator = torch.Generator().manual_seed(seed + 7919 * epoch)
    return torch.randperm(num_samples, generator=generator).tolist()


@dataclass
class DistributedContext:
    """Rank and world size; ``world_size == 1`` means no DDP."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def init_distributed(device_name: str = "auto") -> DistributedContext:
    """Join the process group when started under ``torchrun`` (gloo on CPU, nccl on CUDA)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return DistributedContext()
    if not dist.is_initialized():
        use_cuda = select_device(device_name).type == "cuda"
        dist.init_process_group(backend="nccl" if use_cuda else "gloo")
    ctx = DistributedContext(dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", "0")))
    return ctx


def resolve_amp(amp: bool | str, device: torch.device) -> tuple[torch.dtype | None, torch.amp.GradScaler | None, bool]:
    """``train.amp`` on ``device`` → (autocast dtype or None, GradScaler or None, channels_last).

    ``"auto"`` and ``true``: fp16 autocast + GradScaler + channels_last on CUDA; bf16 autocast +
    channels_last on CPUs with native bf16 (AVX512-BF16 / AMX, the inference path's check,
    :func:`~depthstream.models.depth_net.cpu_has_fast_bf16`); float32 otherwise (emulated
    bf16 is slower than float32). ``false``: float32, default memory format.
    """
    from depthstream.models.depth_net import cpu_has_fast_bf16

    if amp is False or amp == "false":
        return None, None, False
    if device.type == "cuda":
        return torch.float16, torch.amp.GradScaler("cuda"), True
    if device.type == "cpu" and cpu_has_fast_bf16():
        return torch.bfloat16, None, True
    return None, None, False


@dataclass
class Stage:
    """An optimisation stage an objective declares (``objective.stages()``); the trainer runs
    each one, in order, before the objective's main loss in every training step.

    The objective computes the stage's losses; the trainer alone calls ``zero_grad``,
    ``backward`` and ``step`` (:func:`run_stage`). A stage runs in float32 (it has no gradient
    scaler); under DDP the trainer averages its gradients over the processes by hand (its
    parameters are not in any DDP wrapper).

    Attributes:
        name: prefix of the stage's losses in the step's record (``"<name>/loss"``) and in
            the message of a non-finite loss.
        losses: ``batch -> {"loss": scalar, ...}``, computed inside ``mode``.
        optimizer: the stage's own optimiser (its parameters only).
        mode: a context manager factory that puts the modules into the stage's state (which
            trains and requires grad, which stays in eval mode) and restores them after the step.
        lr_at: the stage's schedule, ``epoch -> learning rate`` (applied at every epoch start
            by :func:`set_stage_epoch`); ``None`` keeps the optimiser's lr.
        grad_clip: gradient-norm clip of the stage's step; 0 disables.
    """

    name: str
    losses: Callable[[dict[str, Any]], dict[str, Tensor]]
    optimizer: torch.optim.Optimizer
    mode: Callable[[], AbstractContextManager] = nullcontext
    lr_at: Callable[[int], float] | None = None
    grad_clip: float = 0.0


def objective_stages(objective: Any) -> list[Stage]:
    """The stages ``objective`` (or the module inside its DDP wrapper) declares; ``[]`` if none."""
    inner = objective.module if isinstance(objective, nn.parallel.DistributedDataParallel) else objective
    declared = getattr(inner, "stages", None)
    return list(declared()) if callable(declared) else []


def set_stage_epoch(stage: Stage, epoch: int) -> None:
    """Set the learning rate of ``stage``'s optimiser to its schedule's ``lr_at(epoch)``."""
    if stage.lr_at is None:
        return
    lr = stage.lr_at(int(epoch))
    for group in stage.optimizer.param_groups:
        group["lr"] = lr


def apply_gradients(
    loss: Tensor,
    optimizer: torch.optim.Optimizer,
    scaler: torch.amp.GradScaler | None = None,
    grad_clip: float = 0.0,
    average_over_processes: bool = False,
) -> None:
    """``backward`` (scaled with ``scaler``), optional gradient averaging over the DDP
    processes (for parameters no DDP wrapper averages), norm clipping, ``step``.

    The caller zeroes the gradients first (before the forward, which then holds no old ones).
    """
    if scaler is not None:
        scaler.scale(loss).backward()
        scaler.unscale_(optimizer)
    else:
        loss.backward()
    params = [p for group in optimizer.param_groups for p in group["params"]]
    if average_over_processes and dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1:
        world = dist.get_world_size()
        for p in params:
            if p.grad is not None:
                dist.all_reduce(p.grad)
                p.grad.div_(world)
    if grad_clip > 0:
        nn.utils.clip_grad_norm_([p for p in params if p.grad is not None], grad_clip)
    if scaler is not None:
        scaler.step(optimizer)
        scaler.update()
    else:
        optimizer.step()


def _check_finite(loss: Tensor, what: str) -> None:
    if not torch.isfinite(loss.detach()).all():
        raise NonFiniteLossError(f"the {what} loss became {loss.item()}")


def run_stage(stage: Stage, batch: dict[str, Any]) -> dict[str, Tensor]:
    """One optimiser step of ``stage`` on ``batch``; returns its losses, detached, as ``"<name>/<key>"``.

    Raises:
        NonFiniteLossError: before the step, if the stage's loss is not finite.
    """
    with stage.mode():
        stage.optimizer.zero_grad(set_to_none=True)
        with torch.autocast(device_type=_device_type(stage.optimizer), enabled=False):
            losses = stage.losses(batch)
        _check_finite(losses["loss"], f"{stage.name}-stage")
        apply_gradients(losses["loss"], stage.optimizer, grad_clip=stage.grad_clip, average_over_processes=True)
        stage.optimizer.zero_grad(set_to_none=True)
    return {f"{stage.name}/{k}": v.detach() for k, v in losses.items()}


def _device_type(optimizer: torch.optim.Optimizer) -> str:
    params = [p for group in optimizer.param_groups for p in group["params"]]
    return params[0].device.type if params else "cpu"


def train_step(
    model: nn.Module,
    objective: Objective,
    batch: dict[str, Any],
    optimizer: torch.optim.Optimizer,
    scaler: torch.amp.GradScaler | None = None,
    amp_dtype: torch.dtype | None = None,
    grad_clip: float = 0.0,
    stages: Sequence[Stage] | None = None,
) -> tuple[dict[str, Tensor], dict[str, Any]]:
    """One training step: the objective's stages (:func:`run_stage`), then the main one
    (forward, objective, backward, clip, step of ``optimizer``).

    Args:
        stages: the objective's stages; ``None`` asks the objective (:func:`objective_stages`).

    Returns:
        The main losses followed by every stage's (``"<stage>/<key>"``), detached, and the
        objective's outputs.

    Raises:
        NonFiniteLossError: before the parameters of a stage are touched, if its loss is not finite.
    """
    stage_losses: dict[str, Tensor] = {}
    for stage in objective_stages(objective) if stages is None else stages:
        stage_losses.update(run_stage(stage, batch))
    device_type = next(model.parameters()).device.type
    optimizer.zero_grad(set_to_none=True)
    with torch.autocast(device_type=device_type, dtype=amp_dtype or torch.bfloat16, enabled=amp_dtype is not None):
        losses, outputs = objective(model, batch)
    _check_finite(losses["loss"], "training")
    apply_gradients(losses["loss"], optimizer, scaler, grad_clip)
    return {**{k: v.detach() for k, v in losses.items()}, **stage_losses}, outputs


# ----------------------------------------------------------------------------- the loop


@dataclass
class TrainerState:
    """Where the run is; saved in every checkpoint."""

    epoch: int = 0
    step_in_epoch: int = 0
    global_step: int = 0
    best_metric: float = math.inf
    history: list[dict[str, float]] = field(default_factory=list)


def restore_validation(state: TrainerState, metrics_path: Path) -> TrainerState:
    """``state`` (from ``last.pt``, written before its epoch's validation) with the validation
    records of ``metrics.json`` merged back into its history and ``best_metric`` recomputed
    from the records marked ``best``."""
    if not metrics_path.is_file():
        return state
    try:
        saved = {int(r["epoch"]): r for r in json.loads(metrics_path.read_text()) if "epoch" in r}
    except (ValueError, TypeError, KeyError):
        return state
    for record in state.history:
        val = saved.get(int(record.get("epoch", -1)), {})
        record.update({k: v for k, v in val.items() if k.startswith("val_") or k in ("score", "best")})
        if record.get("best") and record.get(record.get("score", ""), None) is not None:
            state.best_metric = min(state.best_metric, float(record[record["score"]]))
    return state


def _unwrap(model: nn.Module) -> nn.Module:
    return model.module if isinstance(model, nn.parallel.DistributedDataParallel) else model


def inference_state(module: nn.Module) -> dict[str, Any]:
    """``module.state_dict()`` without its modules' extra state, where objectives keep their
    stages' optimiser state (:class:`~depthstream.training.monocular.EndoscopicObjective`):
    what ``best.pt`` stores of an objective."""
    return {k: v for k, v in module.state_dict().items() if not k.endswith("_extra_state")}


def fit(
    cfg: ExperimentConfig,
    model: nn.Module,
    objective: Objective,
    train_set: Dataset,
    val_set: Dataset | None = None,
    validate: Callable[[nn.Module, DataLoader], dict[str, float]] | None = None,
    resume: bool = False,
    panel: Callable[[dict[str, Any], dict[str, Any]], Tensor] | None = None,
    on_step: Callable[[TrainerState], None] | None = None,
    extra_checkpoint: dict[str, Any] | None = None,
) -> Path:
    """Train ``model`` with ``objective``; returns the run directory.

    The run directory (``cfg.train.out_dir``) holds ``config.yaml`` (the resolved config),
    ``last.pt`` (everything a resumed run needs: weights, optimiser, schedule, scaler and RNG
    states) and ``best.pt`` (for inference: weights, config, trainer state with the epoch and
    metrics; no optimiser, schedule or RNG state), TensorBoard logs under ``tb/`` and
    ``metrics.json`` (one entry per epoch).

    Args:
        validate: ``validate(model, val_loader) -> metrics``, run after ``last.pt`` is
            written; the metric named by ``validate.score`` (else ``abs_rel`` if present,
            else ``loss``) picks the best checkpoint (lower is better).
        resume: continue from ``last.pt`` in the run directory.
        panel: ``panel(batch, outputs) -> (3, H, W)`` image for TensorBoard.
        on_step: called after every step (tests use it to simulate a crash).
        extra_checkpoint: more entries stored in every checkpoint (e.g. the input size).
    """
    run = TrainingRun(cfg, model, objective, len(train_set), panel, on_step, extra_checkpoint)
    try:
        run.set_up(resume)
        while run.state.epoch < cfg.train.epochs:
            record = run.train_epoch(train_set)
            run.end_epoch(record)
            if val_set is not None and validate is not None and run.ctx.is_main:
                run.validate(validate, val_set, record)
            run.log_epoch()
        run.finish()
    finally:
        run.close()
    return run.run_dir


class TrainingRun:
    """The state of one :func:`fit`: devices, networks, optimisers, writer and progress.

    :func:`fit` calls its named steps in order: :meth:`set_up`, then per epoch
    :meth:`train_epoch`, :meth:`end_epoch` (schedule, ``last.pt``), :meth:`validate`
    (``best.pt``) and :meth:`log_epoch` (``metrics.json``), then :meth:`finish` and :meth:`close`.
    """

    def __init__(
        self,
        cfg: ExperimentConfig,
        model: nn.Module,
        objective: Objective,
        num_samples: int,
        panel: Callable[[dict[str, Any], dict[str, Any]], Tensor] | None = None,
        on_step: Callable[[TrainerState], None] | None = None,
        extra_checkpoint: dict[str, Any] | None = None,
    ) -> None:
        self.cfg, self.model, self.objective = cfg, model, objective
        self.panel, self.on_step, self.extra_checkpoint = panel, on_step, extra_checkpoint or {}
        self.ctx = init_distributed(cfg.train.device)
        self.device = select_device(cfg.train.device)
        if self.device.type == "cuda" and self.ctx.world_size > 1:
            self.device = torch.device("cuda", self.ctx.local_rank)
        self.run_dir = Path(cfg.train.out_dir)
        self.last_path, self.best_path = self.run_dir / "last.pt", self.run_dir / "best.pt"
        self.steps_per_epoch = _steps_per_epoch(num_samples, cfg, self.ctx.world_size)
        # An objective may own networks of its own (a pose net, an appearance-flow net): they
        # train with the depth net and are saved beside it under "objective".
        self.objective_module = objective if isinstance(objective, nn.Module) else None
        self.state = TrainerState()
        self.writer: Any = None

    # ------------------------------------------------------------------ set-up

    def set_up(self, resume: bool) -> None:
        """Run folder and config, seeds, devices, optimisers and schedules, AMP, the resumed
        state of ``last.pt``, DDP wrappers and the TensorBoard writer."""
        cfg, ctx = self.cfg, self.ctx
        if ctx.is_main:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            save_config(cfg, self.run_dir / "config.yaml")
        seed_everything(cfg.train.seed)
        self._place_networks()
        params = list(self.model.parameters())
        if self.objective_module is not None:
            params += list(self.objective_module.parameters())
        self.optimizer = build_optimizer(params, cfg.optim)
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(self.optimizer, lambda e: lr_factor(e, cfg.optim))
        self.stages = objective_stages(self.objective)
        self.amp_dtype, self.scaler, channels_last = resolve_amp(cfg.train.amp, self.device)
        if channels_last:
            self.model.to(memory_format=torch.channels_last)
            if self.objective_module is not None:
                self.objective_module.to(memory_format=torch.channels_last)
        if resume:
            self._resume()
        if ctx.world_size > 1:
            self._wrap_ddp()
        if ctx.is_main:
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(str(self.run_dir / "tb"))

    def _place_networks(self) -> None:
        """Move the model and the objective's networks to the device; SyncBatchNorm under DDP."""
        self.model.to(self.device)
        if self.objective_module is not None:
            self.objective_module.to(self.device)
        if self.ctx.world_size > 1 and self.cfg.train.sync_batchnorm:
            self.model = convert_sync_batchnorm(self.model)
            if self.objective_module is not None:
                self.objective_module = convert_sync_batchnorm(self.objective_module)
                self.objective = self.objective_module

    def _resume(self) -> None:
        """Load weights, optimiser, schedule, scaler, trainer state and RNG from ``last.pt``."""
        ckpt = load_checkpoint(self.last_path, map_location=self.device)
        _unwrap(self.model).load_state_dict(ckpt["model"])
        if self.objective_module is not None and "objective" in ckpt:
            self.objective_module.load_state_dict(ckpt["objective"])
        self.optimizer.load_state_dict(ckpt["optimizer"])
        self.scheduler.load_state_dict(ckpt["scheduler"])
        if self.scaler is not None and "scaler" in ckpt:
            self.scaler.load_state_dict(ckpt["scaler"])
        self.state = restore_validation(TrainerState(**ckpt["trainer_state"]), self.run_dir / "metrics.json")
        set_rng_state(ckpt["rng"])

    def _wrap_ddp(self) -> None:
        ids = [self.device.index] if self.device.type == "cuda" else None
        self.model = nn.parallel.DistributedDataParallel(self.model, device_ids=ids)
        module = self.objective_module
        if module is not None and any(p.requires_grad for p in module.parameters()):
            # gradients of the objective's own networks are all-reduced by a second DDP wrapper
            self.objective = nn.parallel.DistributedDataParallel(module, device_ids=ids)

    # ------------------------------------------------------------------ one epoch

    def train_epoch(self, train_set: Dataset) -> dict[str, Any]:
        """The rest of the current epoch (from ``state.step_in_epoch``); returns its record
        (mean training losses of this session's steps, epoch, lr, seconds)."""
        cfg, state = self.cfg, self.state
        if hasattr(train_set, "set_epoch"):
            train_set.set_epoch(state.epoch)  # augmentation draws depend on (seed, epoch, index)
        for stage in self.stages:
            set_stage_epoch(stage, state.epoch)  # stages with their own optimisers follow their schedule
        if self.objective_module is not None and hasattr(self.objective_module, "set_epoch"):
            self.objective_module.set_epoch(state.epoch)  # epoch-dependent objectives (auto-mask warm-up)
        loader = self._epoch_loader(train_set)
        self.model.train()
        if self.objective_module is not None:
            self.objective_module.train()
        progress = _progress(loader, self.ctx.is_main and cfg.train.progress, state, cfg, self.steps_per_epoch)
        sums: dict[str, float] = {}
        steps, t0 = 0, time.time()
        for batch in progress:
            batch = move_to_device(batch, self.device)
            losses, outputs = self._step(batch)
            state.step_in_epoch += 1
            state.global_step += 1
            steps += 1
            for key, value in losses.items():
                sums[key] = sums.get(key, 0.0) + float(value)
            if hasattr(progress, "set_postfix"):
                progress.set_postfix(loss=f"{float(losses['loss']):.4f}")
            self._log_step(batch, losses, outputs)
            if cfg.train.checkpoint_every > 0 and state.global_step % cfg.train.checkpoint_every == 0:
                self.save_last()
            if self.on_step is not None:
                self.on_step(state)
        record: dict[str, Any] = {f"train_{k}": v / max(steps, 1) for k, v in sums.items()}
        record.update(epoch=state.epoch + 1, lr=self.optimizer.param_groups[0]["lr"], seconds=time.time() - t0)
        return record

    def _epoch_loader(self, train_set: Dataset) -> DataLoader:
        """This process's share of the epoch's sample order, from the current step on."""
        cfg, state, batch = self.cfg, self.state, self.cfg.train.batch_size
        order = epoch_order(len(train_set), cfg.train.seed, state.epoch)
        per_rank = order[self.ctx.rank :: self.ctx.world_size]
        return DataLoader(
            train_set,
            batch_size=batch,
            sampler=per_rank[state.step_in_epoch * batch : self.steps_per_epoch * batch],
            num_workers=cfg.data.num_workers,
            pin_memory=self.device.type == "cuda",
            drop_last=True,
            persistent_workers=False,
            generator=torch.Generator().manual_seed(cfg.train.seed + 7919 * state.epoch),
        )

    def _step(self, batch: dict[str, Any]) -> tuple[dict[str, Tensor], dict[str, Any]]:
        try:
            return train_step(
                self.model, self.objective, batch, self.optimizer, self.scaler, self.amp_dtype,
                self.cfg.optim.grad_clip, stages=self.stages,
            )
        except NonFiniteLossError as err:
            raise NonFiniteLossError(
                f"{err} at epoch {self.state.epoch + 1}, step {self.state.step_in_epoch + 1}; training stopped "
                f"and the last good checkpoint '{self.last_path}' is intact (try a lower optim.lr or "
                f"train.grad_clip)."
            ) from None

    def _log_step(self, batch: dict[str, Any], losses: dict[str, Tensor], outputs: dict[str, Any]) -> None:
        """TensorBoard scalars every ``train.log_every`` steps, the panel every ``image_every``."""
        if self.writer is None:
            return
        step, train = self.state.global_step, self.cfg.train
        if step % train.log_every == 0:
            for key, value in losses.items():
                self.writer.add_scalar(f"train/{key}", float(value), step)
            self.writer.add_scalar("train/lr", self.optimizer.param_groups[0]["lr"], step)
        if self.panel is not None and step % train.image_every == 0:
            self.writer.add_image("train/panel", self.panel(batch, outputs), step)

    # ------------------------------------------------------------------ end of epoch

    def end_epoch(self, record: dict[str, Any]) -> None:
        """Step the schedule, close the epoch in the state and write ``last.pt`` (before the
        validation, so a failing or killed validation never costs the epoch)."""
        self.scheduler.step()
        self.state.history.append(record)
        self.state.epoch += 1
        self.state.step_in_epoch = 0
        self.save_last()

    def validate(
        self, validate: Callable[[nn.Module, DataLoader], dict[str, float]], val_set: Dataset, record: dict[str, Any]
    ) -> None:
        """Score the epoch (:func:`_validate_epoch`) and write ``best.pt`` when it improved.

        ``last.pt`` is not rewritten for the validation record: ``metrics.json`` holds it, and
        a resumed run reads it back (:func:`restore_validation`)."""
        if _validate_epoch(self.cfg, self.model, self.objective_module, validate, val_set, record, self.state, self.writer):
            self.save_best()

    def log_epoch(self) -> None:
        """Write ``metrics.json``, the history of every epoch."""
        if self.ctx.is_main:
            (self.run_dir / "metrics.json").write_text(json.dumps(self.state.history, indent=2))

    def finish(self) -> None:
        """``best.pt`` for a run without validation; every DDP process leaves together."""
        if self.ctx.is_main and not self.best_path.exists():
            self.save_best()
        if self.ctx.world_size > 1:
            # a rank that exits while rank 0 still writes its checkpoints tears gloo's
            # connections down under it (an abort at exit)
            dist.barrier()

    def close(self) -> None:
        """Close the TensorBoard writer."""
        if self.writer is not None:
            self.writer.close()

    # ------------------------------------------------------------------ checkpoints

    def checkpoint(self, training_state: bool = True) -> dict[str, Any]:
        """The checkpoint payload: weights (model and objective), config, trainer state and the
        extra entries; with ``training_state`` also optimiser, schedule, scaler and RNG states."""
        core = _unwrap(self.model)
        payload: dict[str, Any] = {
            "model": core.state_dict(),
            "trainer_state": self.state.__dict__.copy(),
            "config": to_dict(self.cfg),
        }
        if training_state:
            payload.update(optimizer=self.optimizer.state_dict(), scheduler=self.scheduler.state_dict(), rng=rng_state())
            if self.scaler is not None:
                payload["scaler"] = self.scaler.state_dict()
        if self.objective_module is not None:
            module = self.objective_module
            payload["objective"] = module.state_dict() if training_state else inference_state(module)
        if hasattr(core, "model_config"):
            payload["model_config"] = to_dict(core.model_config)
        payload.update(self.extra_checkpoint)
        return payload

    def save_last(self) -> None:
        """``last.pt``: everything a resumed run needs (main process only)."""
        if self.ctx.is_main:
            save_checkpoint(self.checkpoint(), self.last_path)

    def save_best(self) -> None:
        """``best.pt``: for inference, without optimiser, schedule or RNG state."""
        save_checkpoint(self.checkpoint(training_state=False), self.best_path)


def _steps_per_epoch(num_samples: int, cfg: ExperimentConfig, world_size: int) -> int:
    """Steps of one epoch: full batches per process, at most ``train.max_steps_per_epoch``.

    Raises:
        ValueError: not one full batch per process.
    """
    steps = num_samples // (cfg.train.batch_size * world_size)
    if cfg.train.max_steps_per_epoch > 0:
        steps = min(steps, cfg.train.max_steps_per_epoch)
    if steps == 0:
        raise ValueError(
            f"the training set has {num_samples} samples, fewer than one batch of "
            f"train.batch_size={cfg.train.batch_size} per process; lower train.batch_size."
        )
    return steps


def _validate_epoch(
    cfg: ExperimentConfig,
    model: nn.Module,
    objective_module: nn.Module | None,
    validate: Callable[[nn.Module, DataLoader], dict[str, float]],
    val_set: Dataset,
    record: dict[str, Any],
    state: TrainerState,
    writer: Any,
) -> bool:
    """Run ``validate`` on ``val_set``, add ``val_*``, ``score`` and ``best`` to ``record``;
    returns whether the score improved on ``state.best_metric`` (then updated)."""
    loader = DataLoader(val_set, batch_size=cfg.eval.batch_size, shuffle=False, num_workers=cfg.data.num_workers)
    model.eval()
    if objective_module is not None:
        objective_module.eval()
    with torch.no_grad():
        metrics = validate(_unwrap(model), loader)
    record.update({f"val_{k}": v for k, v in metrics.items()})
    key = getattr(validate, "score", None) or ("abs_rel" if "abs_rel" in metrics else "loss")
    value = float(metrics.get(key, math.nan))
    record["score"] = f"val_{key}"
    record["best"] = bool(value < state.best_metric)  # NaN (no score this epoch) never wins
    if writer is not None:
        for k, v in metrics.items():
            writer.add_scalar(f"val/{k}", v, state.global_step)
    if record["best"]:
        state.best_metric = value
    return record["best"]


def _progress(loader: DataLoader, enabled: bool, state: TrainerState, cfg: ExperimentConfig, steps: int):
    if not enabled:
        return loader
    from tqdm.auto import tqdm

    return tqdm(
        loader,
        total=steps - state.step_in_epoch,
        desc=f"epoch {state.epoch + 1}/{cfg.train.epochs}",
        dynamic_ncols=True,
        leave=False,
    )
