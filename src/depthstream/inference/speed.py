"""Timing helpers shared by ``depthstream benchmark`` and the scripts in ``benchmarks/``.

Times are wall-clock medians after warm-up, synchronising CUDA around each call; the
machine description names what they were measured on. Nothing here asserts on time.
"""

from __future__ import annotations

import contextlib
import os
import platform
import statistics
import time
from collections.abc import Callable

import torch
from torch import Tensor, nn
from torch.utils.flop_counter import FlopCounterMode

CPU_FLAGS = ("avx512f", "avx512_bf16", "amx_bf16", "amx_tile", "avx512_fp16")


def processor_name() -> str:
    """The CPU's model name (``/proc/cpuinfo`` on Linux, else :func:`platform.processor`)."""
    with contextlib.suppress(OSError):
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def machine_description(device: torch.device) -> str:
    """Processor name, torch threads, relevant CPU flags, load average (and GPU name)."""
    model_name = ""
    flags: set[str] = set()
    with contextlib.suppress(OSError):
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name") and not model_name:
                    model_name = line.split(":", 1)[1].strip()
                if line.startswith("flags"):
                    flags = set(line.split(":", 1)[1].split())
                    break
    present = [f for f in CPU_FLAGS if f in flags]
    parts = [
        f"processor: {platform.processor() or platform.machine()} ({model_name or 'unknown'})",
        f"cores: {os.cpu_count()}, torch threads: {torch.get_num_threads()}",
        f"cpu flags: {', '.join(present) or 'none of ' + ', '.join(CPU_FLAGS)}",
        f"load average: {', '.join(f'{x:.1f}' for x in os.getloadavg())}",
        f"torch {torch.__version__}",
    ]
    if device.type == "cuda":
        parts.append(f"gpu: {torch.cuda.get_device_name(device)}")
    return "\n".join(parts)


def synchronize(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def time_ms(fn: Callable[[], object], repeats: int, warmup: int, device: torch.device) -> float:
    """Median wall time of ``fn()`` in ms over ``repeats`` calls, after ``warmup`` calls."""
    for _ in range(warmup):
        fn()
    synchronize(device)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        synchronize(device)
        times.append((time.perf_counter() - start) * 1e3)
    return statistics.median(times)


def time_round_robin(
    runs: dict[str, Callable[[], object]], repeats: int, warmup: int, device: torch.device
) -> dict[str, float]:
    """Median ms per call of each callable, timed in interleaved rounds after ``warmup`` rounds."""
    samples: dict[str, list[float]] = {name: [] for name in runs}
    for round_index in range(warmup + repeats):
        for name, fn in runs.items():
            synchronize(device)
            start = time.perf_counter()
            fn()
            synchronize(device)
            if round_index >= warmup:
                samples[name].append((time.perf_counter() - start) * 1e3)
    return {name: statistics.median(values) for name, values in samples.items() if values}


def count_gflops(net: nn.Module, image: Tensor) -> float:
    """Floating-point operations of one forward (FlopCounterMode counts a multiply-add as 2)."""
    counter = FlopCounterMode(display=False)
    with torch.no_grad(), counter:
        net(image)
    return counter.get_total_flops() / 1e9 / image.shape[0]


def print_inference_table(height: int = 192, width: int = 640, repeats: int = 10, encoder: str = "resnet18") -> dict[str, float]:
    """Print ms/frame at batch 1 of plain fp32 eager beside each optimised torch path
    (``optimize_for_inference`` modes) and the default backend (``make_runner(net, "auto")``:
    OpenVINO on CPUs) of a freshly built depth net, measured in one run in interleaved
    rounds; returns the medians."""
    import copy

    from depthstream.config import ModelConfig
    from depthstream.models.depth_net import (
        build_depth_net,
        cpu_has_fast_bf16,
        optimize_for_inference,
    )

    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    net = build_depth_net(ModelConfig(encoder=encoder)).to(device).eval()
    image = torch.rand(1, 3, height, width, device=device)
    modes = ["fp32"] + (["bf16"] if device.type == "cuda" or cpu_has_fast_bf16() else []) + (["fp16"] if device.type == "cuda" else [])
    runs: dict[str, Callable[[], object]] = {}

    def eager() -> object:
        with torch.no_grad():
            return net(image)

    runs["eager fp32"] = eager
    for mode in modes:
        runner = optimize_for_inference(copy.deepcopy(net), mode)
        runs[f"{mode} (channels_last, inference_mode)"] = lambda r=runner: r(image)
    from depthstream.inference.backends import make_runner

    default = make_runner(copy.deepcopy(net), "auto")
    default(image)  # export / compile (cached on disk) outside the timed rounds
    runs[f"default backend: {getattr(default, 'mode', 'torch')}"] = lambda: default(image)
    gflops = count_gflops(net, image)
    results = time_round_robin(runs, repeats=repeats, warmup=2, device=device)
    params = sum(p.numel() for p in net.parameters()) / 1e6
    print(machine_description(device))
    print(f"\n{encoder} U-Net at {height}x{width}: {params:.2f} M parameters, {gflops:.1f} GFLOPs per frame\n")
    print("| inference path | ms / frame | speed-up |")
    print("|---|---:|---:|")
    base = results["eager fp32"]
    for name, ms in results.items():
        print(f"| {name} | {ms:.1f} | {base / ms:.2f}x |")
    return results
