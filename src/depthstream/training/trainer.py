"""The one training loop, for every paradigm.

The loop knows nothing about depth, stereo or pose: an *objective* turns a batch into
named losses (``objective(model, batch) -> (losses, outputs)`` with ``losses["loss"]``
the total), and the loop does the rest: optimiser and schedule, AMP, gradient clipping,
DistributedDataParallel under ``torchrun``, TensorBoard, a progress bar, validation each
epoch, and checkpoints (last + best, atomic) from which a killed run resumes exactly.

Repeatable runs: each epoch's sample order is a permutation drawn from ``seed + epoch``;
a dataset draws every sample's augmentation from its own generator seeded by ``(seed,
epoch, index)`` (its ``set_epoch`` is called before each epoch; the global generators are
never reseeded per sample), so the batches do not depend on ``data.num_workers``, and a
resumed run sees the same batches as an uninterrupted one. The DataLoader gets a generator
of its own, so loading data never draws from the global torch generator that the loop's
own randomness (dropout, tie-break noise) uses; that one is seeded from ``train.seed`` here
and saved in every checkpoint. The networks' initial weights are the caller's: build them
after :func:`~depthstream.training.checkpoint.seed_everything` (as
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
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import torch
import torch.distributed as dist
from torch import Tensor, nn
from torch.utils.data import DataLoader, Dataset

from depthstream.config import ExperimentConfig, OptimConfig, save_config, to_dict
from depthstream.training.checkpoint import (
    load_checkpoint,
    rng_state,
    save_checkpoint,
    seed_everything,
    set_rng_state,
)
from depthstream.training.sync_batchnorm import convert_sync_batchnorm


class NonFiniteLossError(RuntimeError):
    """The loss became NaN or infinite; the last good checkpoint is left intact."""


class Objective(Protocol):
    """Turns a batch into losses. ``losses["loss"]`` is what the loop minimises."""

    def __call__(self, model: nn.Module, batch: dict[str, Any]) -> tuple[dict[str, Tensor], dict[str, Any]]: ...


# ----------------------------------------------------------------------------- helpers


def select_device(name: str = "auto") -> torch.device:
    """``auto`` → CUDA when available, else CPU; otherwise the named device."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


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


def train_step(
    model: nn.Module,
    objective: Objective,
    batch: dict[str, Any],
    optimizer: torch.optim.Optimizer,
    scaler: torch.amp.GradScaler | None = None,
    amp_dtype: torch.dtype | None = None,
    grad_clip: float = 0.0,
) -> tuple[dict[str, Tensor], dict[str, Any]]:
    """One optimisation step: forward, objective, backward, clip, step.

    Raises:
        NonFiniteLossError: before any parameter is touched, if the loss is not finite.
    """
    device_type = next(model.parameters()).device.type
    optimizer.zero_grad(set_to_none=True)
    with torch.autocast(device_type=device_type, dtype=amp_dtype or torch.bfloat16, enabled=amp_dtype is not None):
        losses, outputs = objective(model, batch)
    loss = losses["loss"]
    if not torch.isfinite(loss.detach()).all():
        raise NonFiniteLossError(f"the training loss became {loss.item()}")
    if scaler is not None:
        scaler.scale(loss).backward()
        scaler.unscale_(optimizer)
    else:
        loss.backward()
    if grad_clip > 0:
        nn.utils.clip_grad_norm_([p for group in optimizer.param_groups for p in group["params"]], grad_clip)
    if scaler is not None:
        scaler.step(optimizer)
        scaler.update()
    else:
        optimizer.step()
    return {k: v.detach() for k, v in losses.items()}, outputs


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
    ``last.pt`` and ``best.pt`` checkpoints, TensorBoard logs under ``tb/`` and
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
    ctx = init_distributed(cfg.train.device)
    device = select_device(cfg.train.device)
    if device.type == "cuda" and ctx.world_size > 1:
        device = torch.device("cuda", ctx.local_rank)
    run_dir = Path(cfg.train.out_dir)
    last_path, best_path = run_dir / "last.pt", run_dir / "best.pt"
    if ctx.is_main:
        run_dir.mkdir(parents=True, exist_ok=True)
        save_config(cfg, run_dir / "config.yaml")

    seed_everything(cfg.train.seed)
    model.to(device)
    # An objective may own networks of its own (a pose net, an appearance-flow net): they
    # train with the depth net and are saved beside it under "objective".
    objective_module = objective if isinstance(objective, nn.Module) else None
    if objective_module is not None:
        objective_module.to(device)
    if ctx.world_size > 1 and cfg.train.sync_batchnorm:
        model = convert_sync_batchnorm(model)
        if objective_module is not None:
            objective_module = convert_sync_batchnorm(objective_module)
            objective = objective_module
    params = list(model.parameters())
    if objective_module is not None:
        params += list(objective_module.parameters())
    optimizer = build_optimizer(params, cfg.optim)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda e: lr_factor(e, cfg.optim))
    amp_dtype, scaler, channels_last = resolve_amp(cfg.train.amp, device)
    if channels_last:
        model.to(memory_format=torch.channels_last)
        if objective_module is not None:
            objective_module.to(memory_format=torch.channels_last)

    state = TrainerState()
    if resume:
        ckpt = load_checkpoint(last_path, map_location=device)
        _unwrap(model).load_state_dict(ckpt["model"])
        if objective_module is not None and "objective" in ckpt:
            objective_module.load_state_dict(ckpt["objective"])
        optimizer.load_state_dict(ckpt["optimizer"])
        scheduler.load_state_dict(ckpt["scheduler"])
        if scaler is not None and "scaler" in ckpt:
            scaler.load_state_dict(ckpt["scaler"])
        state = restore_validation(TrainerState(**ckpt["trainer_state"]), run_dir / "metrics.json")
        set_rng_state(ckpt["rng"])

    if ctx.world_size > 1:
        ids = [device.index] if device.type == "cuda" else None
        model = nn.parallel.DistributedDataParallel(model, device_ids=ids)
        if objective_module is not None and any(p.requires_grad for p in objective_module.parameters()):
            # gradients of the objective's own networks are all-reduced by a second DDP wrapper
            objective = nn.parallel.DistributedDataParallel(objective_module, device_ids=ids)

    writer = None
    if ctx.is_main:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(str(run_dir / "tb"))

    steps_per_epoch = len(train_set) // (cfg.train.batch_size * ctx.world_size)
    if cfg.train.max_steps_per_epoch > 0:
        steps_per_epoch = min(steps_per_epoch, cfg.train.max_steps_per_epoch)
    if steps_per_epoch == 0:
        raise ValueError(
            f"the training set has {len(train_set)} samples, fewer than one batch of "
            f"train.batch_size={cfg.train.batch_size} per process; lower train.batch_size."
        )

    def checkpoint_payload() -> dict[str, Any]:
        core = _unwrap(model)
        payload = {
            "model": core.state_dict(),
            "optimizer": optimizer.state_dict(),
            "scheduler": scheduler.state_dict(),
            "trainer_state": state.__dict__.copy(),
            "rng": rng_state(),
            "config": to_dict(cfg),
        }
        if objective_module is not None:
            payload["objective"] = objective_module.state_dict()
        if hasattr(core, "model_config"):
            payload["model_config"] = to_dict(core.model_config)
        if scaler is not None:
            payload["scaler"] = scaler.state_dict()
        payload.update(extra_checkpoint or {})
        return payload

    def save_last() -> None:
        if ctx.is_main:
            save_checkpoint(checkpoint_payload(), last_path)

    try:
        while state.epoch < cfg.train.epochs:
            if hasattr(train_set, "set_epoch"):
                train_set.set_epoch(state.epoch)  # augmentation draws depend on (seed, epoch, index)
            if objective_module is not None and hasattr(objective_module, "set_epoch"):
                objective_module.set_epoch(state.epoch)  # objectives with their own optimisers follow the schedule
            order = epoch_order(len(train_set), cfg.train.seed, state.epoch)
            per_rank = order[ctx.rank :: ctx.world_size]
            start = state.step_in_epoch * cfg.train.batch_size
            stop = steps_per_epoch * cfg.train.batch_size
            loader = DataLoader(
                train_set,
                batch_size=cfg.train.batch_size,
                sampler=per_rank[start:stop],
                num_workers=cfg.data.num_workers,
                pin_memory=device.type == "cuda",
                drop_last=True,
                persistent_workers=False,
                generator=torch.Generator().manual_seed(cfg.train.seed + 7919 * state.epoch),
            )
            model.train()
            if objective_module is not None:
                objective_module.train()
            progress = _progress(loader, ctx.is_main and cfg.train.progress, state, cfg, steps_per_epoch)
            epoch_sums: dict[str, float] = {}
            steps_this_session = 0
            t0 = time.time()
            for batch in progress:
                batch = move_to_device(batch, device)
                try:
                    losses, outputs = train_step(
                        model, objective, batch, optimizer, scaler, amp_dtype, cfg.optim.grad_clip
                    )
                except NonFiniteLossError as err:
                    raise NonFiniteLossError(
                        f"{err} at epoch {state.epoch + 1}, step {state.step_in_epoch + 1}; training stopped "
                        f"and the last good checkpoint '{last_path}' is intact (try a lower optim.lr or "
                        f"train.grad_clip)."
                    ) from None
                state.step_in_epoch += 1
                state.global_step += 1
                steps_this_session += 1
                for key, value in losses.items():
                    epoch_sums[key] = epoch_sums.get(key, 0.0) + float(value)
                if hasattr(progress, "set_postfix"):
                    progress.set_postfix(loss=f"{float(losses['loss']):.4f}")
                if writer is not None and state.global_step % cfg.train.log_every == 0:
                    for key, value in losses.items():
                        writer.add_scalar(f"train/{key}", float(value), state.global_step)
                    writer.add_scalar("train/lr", optimizer.param_groups[0]["lr"], state.global_step)
                if writer is not None and panel is not None and state.global_step % cfg.train.image_every == 0:
                    writer.add_image("train/panel", panel(batch, outputs), state.global_step)
                if cfg.train.checkpoint_every > 0 and state.global_step % cfg.train.checkpoint_every == 0:
                    save_last()
                if on_step is not None:
                    on_step(state)
            # ---- end of epoch: last.pt first, so a failing or killed validation never costs the epoch
            record = {f"train_{k}": v / max(steps_this_session, 1) for k, v in epoch_sums.items()}
            record["epoch"] = state.epoch + 1
            record["lr"] = optimizer.param_groups[0]["lr"]
            record["seconds"] = time.time() - t0
            scheduler.step()
            state.history.append(record)
            state.epoch += 1
            state.step_in_epoch = 0
            save_last()
            if val_set is not None and validate is not None and ctx.is_main:
                if _validate_epoch(cfg, model, objective_module, validate, val_set, record, state, writer):
                    save_checkpoint(checkpoint_payload(), best_path)
                # last.pt is not rewritten for the validation record: metrics.json holds it, and
                # a resumed run reads it back (restore_validation)
            if ctx.is_main:
                (run_dir / "metrics.json").write_text(json.dumps(state.history, indent=2))
        if ctx.is_main and not best_path.exists():
            save_checkpoint(checkpoint_payload(), best_path)
        if ctx.world_size > 1:
            # every rank leaves together: a rank that exits while rank 0 still writes its
            # checkpoints tears gloo's connections down under it (an abort at exit)
            dist.barrier()
    finally:
        if writer is not None:
            writer.close()
    return run_dir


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
