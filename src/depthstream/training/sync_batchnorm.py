"""BatchNorm over the batches of every DDP process, on the CPU (gloo) as on GPUs.

Under DistributedDataParallel each process sees ``B / N`` of the batch; a plain BatchNorm
layer normalises over that slice only, so its output, its gradients and its running
statistics differ from one process on the combined batch. Synchronised BatchNorm takes the
batch mean and variance over all processes instead. ``torch.nn.SyncBatchNorm`` refuses CPU
tensors, so :class:`SyncBatchNorm` here does the same with two autograd-aware all-reduces
(:func:`torch.distributed.nn.functional.all_reduce`): the sums that give the mean, then the
squared deviations that give the (biased) variance, both over every process. Gradients
flow through the reductions, so the backward pass equals the one-process backward on the
combined batch, as torch's SyncBatchNorm does. Outside training mode, or without a process
group of more than one process, it is a plain BatchNorm (the same parameters and buffers,
so checkpoints load either way).
"""

from __future__ import annotations

import torch
import torch.distributed as dist
from torch import Tensor, nn


def _world_size() -> int:
    return dist.get_world_size() if dist.is_available() and dist.is_initialized() else 1


def _all_reduce(x: Tensor) -> Tensor:
    """Sum of ``x`` over every process, differentiable (the backward sums the gradients)."""
    import warnings

    from torch.distributed.nn.functional import all_reduce

    with warnings.catch_warnings():  # deprecated in favour of a private API; its autograd is what we need
        warnings.simplefilter("ignore", FutureWarning)
        return all_reduce(x)


def global_batch_moments(x: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Mean and biased variance per channel over the batches of every process.

    Args:
        x: ``(B, C, ...)`` this process's input.

    Returns:
        ``(mean, var, count)``: ``(C,)``, ``(C,)`` and the scalar number of values per
        channel over all processes (two-pass: deviations from the global mean).
    """
    dims = [0, *range(2, x.dim())]
    count = x.new_tensor([x.numel() / x.shape[1]])
    sums = _all_reduce(torch.cat([x.sum(dims), count]))
    n = sums[-1]
    mean = sums[:-1] / n
    shape = [1, -1] + [1] * (x.dim() - 2)
    var = _all_reduce(((x - mean.view(shape)) ** 2).sum(dims)) / n
    return mean, var, n


class SyncBatchNorm(nn.modules.batchnorm._BatchNorm):
    """BatchNorm (1-, 2- or 3-d) whose training statistics cover every process's batch."""

    def _check_input_dim(self, input: Tensor) -> None:
        if input.dim() < 2:
            raise ValueError(f"SyncBatchNorm expects (B, C, ...) input, got {input.dim()} dimensions.")

    def forward(self, input: Tensor) -> Tensor:
        """Normalise ``input`` ``(B, C, ...)`` by the statistics of all processes' batches."""
        if not self.training or _world_size() == 1:
            return super().forward(input)
        self._check_input_dim(input)
        x = input.float()
        mean, var, n = global_batch_moments(x)
        shape = [1, -1] + [1] * (x.dim() - 2)
        y = (x - mean.view(shape)) * torch.rsqrt(var.view(shape) + self.eps)
        if self.affine:
            y = y * self.weight.view(shape) + self.bias.view(shape)
        if self.track_running_stats and self.running_mean is not None:
            with torch.no_grad():
                self.num_batches_tracked.add_(1)
                m = 1.0 / float(self.num_batches_tracked) if self.momentum is None else self.momentum
                unbiased = var * n / (n - 1).clamp(min=1)
                self.running_mean.mul_(1 - m).add_(m * mean)
                self.running_var.mul_(1 - m).add_(m * unbiased)
        return y.to(input.dtype)


def convert_sync_batchnorm(module: nn.Module) -> nn.Module:
    """``module`` with every ``nn.BatchNorm1d/2d/3d`` replaced by :class:`SyncBatchNorm`.

    The new layers share the old ones' parameters and copy their buffers; the state-dict
    keys are unchanged. Returns ``module`` itself (changed in place) unless it is a
    BatchNorm layer.
    """
    if isinstance(module, nn.modules.batchnorm._BatchNorm) and not isinstance(module, SyncBatchNorm):
        new = SyncBatchNorm(module.num_features, module.eps, module.momentum, module.affine, module.track_running_stats)
        if module.affine:
            new.weight, new.bias = module.weight, module.bias
        if module.track_running_stats:
            new.running_mean, new.running_var = module.running_mean, module.running_var
            new.num_batches_tracked = module.num_batches_tracked
        new.train(module.training)
        return new
    for name, child in module.named_children():
        converted = convert_sync_batchnorm(child)
        if converted is not child:
            setattr(module, name, converted)
    return module
