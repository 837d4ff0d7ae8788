"""Geometry in float32, whatever the caller's autocast.

Mixed-precision training (``train.amp``) runs the objectives under ``torch.autocast``, which
casts every matrix product to bf16/fp16 and lets network outputs (poses, flows) arrive in
half precision. Pixel coordinates do not survive that: bf16 has 8 significant bits, so
``u = 600`` is only known to ±2 pixels, a ``63 · 64 + 63`` splat index rounds out of the
image, and SSIM's ``E[x²] - μ²`` cancels to noise. The functions decorated here (the
camera model, the one warp, the photometric error, the pose parameterisations) run with
autocast disabled on float32 copies of their half-precision tensor arguments (float64
stays float64); gradients flow back to the half-precision inputs through the casts.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, TypeVar

import torch
from torch import Tensor

_Fn = TypeVar("_Fn", bound=Callable[..., Any])
_HALF = (torch.float16, torch.bfloat16)


def _to_float32(value: Any) -> Any:
    if isinstance(value, Tensor) and value.dtype in _HALF:
        return value.float()
    return value


def _device_type(args: tuple, kwargs: dict) -> str | None:
    for value in (*args, *kwargs.values()):
        if isinstance(value, Tensor):
            return value.device.type
    return None


def float32_geometry(fn: _Fn) -> _Fn:
    """Decorate ``fn`` to run in float32 with autocast off (see the module docstring).

    bf16/fp16 tensors among the positional and keyword arguments are cast to float32;
    outside autocast and without half-precision inputs the call is unchanged.
    """

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        device_type = _device_type(args, kwargs)
        args = tuple(_to_float32(a) for a in args)
        kwargs = {k: _to_float32(v) for k, v in kwargs.items()}
        if device_type is None or not torch.is_autocast_enabled(device_type):
            return fn(*args, **kwargs)
        with torch.autocast(device_type=device_type, enabled=False):
            return fn(*args, **kwargs)

    return wrapper  # type: ignore[return-value]
