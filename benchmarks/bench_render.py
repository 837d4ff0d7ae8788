"""Rendering speed of the built-in synthetic scenes.

Prints a table: scene, resolution, views per frame, frames, seconds, frames/s (median
and best of the repeats), with the machine (platform / processor), device and torch
thread count. Scene construction (layout, textures) is timed separately.

    python benchmarks/bench_render.py                      # driving 192x640 + endoscopy 256x320
    python benchmarks/bench_render.py --threads 1 --frames 20 --repeats 3
    python benchmarks/bench_render.py --device cuda

The driving scene renders the left and right view and both depth maps per frame, the
endoscopy scene one view and its depth; on CPU, views render in up to two threads (see
``render_sequence``), so ``--threads 1`` measures one core and the default both. On a shared machine the best repeat is the
least disturbed one, and the process CPU time per frame (all threads) tells how much work
a frame is (on an idle machine, wall time ≈ CPU time / number of busy threads). The steal
column is the share of all CPU time the hypervisor gave to other guests during the repeats
(``/proc/stat``): on a shared VM it lowers frames/s without being this process's work.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import torch

from depthstream.data.synth.renderer import render_model
from depthstream.data.synth.scenes import build_scene
from depthstream.inference.speed import processor_name

CASES = [("driving", 192, 640), ("driving", 375, 1242), ("endoscopy", 256, 320)]


def _cpu_ticks() -> tuple[int, int] | None:
    """``(steal, total)`` jiffies of all CPUs from ``/proc/stat`` (Linux), else None.

    Steal time is time the hypervisor gave this VM's virtual CPUs to someone else: on a
    shared cloud machine it slows every wall-clock figure without showing in CPU time."""
    try:
        with open("/proc/stat") as f:
            fields = [int(v) for v in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    return (fields[7] if len(fields) > 7 else 0), sum(fields[:8])


def bench(scene: str, height: int, width: int, frames: int, repeats: int, device: str) -> dict:
    """Time ``frames`` frames of ``scene`` at ``height × width``, ``repeats`` times, through
    :func:`render_model` (the path of :func:`render_sequence`, without scene construction)."""
    t0 = time.perf_counter()
    model = build_scene(scene, seed=0, num_frames=frames, device=device)
    build_s = time.perf_counter() - t0
    views = 2 if model.baseline is not None else 1
    model.render(0, "left", height, width)  # warm-up

    def run() -> tuple[float, float]:
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        start, cpu = time.perf_counter(), time.process_time()
        render_model(model, height, width)
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        return time.perf_counter() - start, time.process_time() - cpu

    ticks0 = _cpu_ticks()
    runs = [run() for _ in range(repeats)]
    ticks1 = _cpu_ticks()
    steal = (
        100.0 * (ticks1[0] - ticks0[0]) / max(1, ticks1[1] - ticks0[1])
        if ticks0 and ticks1
        else float("nan")
    )
    times = [r[0] for r in runs]
    return {
        "scene": scene,
        "size": f"{height}x{width}",
        "views": views,
        "frames": frames,
        "build_s": build_s,
        "median_s": statistics.median(times),
        "best_s": min(times),
        "cpu_s": min(r[1] for r in runs),
        "steal_pct": steal,
    }



def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--threads", type=int, default=None, help="torch.set_num_threads (default: torch's)"
    )
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--scenes", nargs="*", default=None, help="subset of: driving endoscopy")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"machine: {platform.platform()} | processor: {processor_name()} | cores: {os.cpu_count()}")
    print(
        f"device: {args.device} | torch {torch.__version__} | threads: {torch.get_num_threads()} | load average at start: {load:.2f}"
    )
    print()
    print(
        "| scene | resolution | views | frames | build s | seconds (median) | frames/s (median) | frames/s (best) | CPU ms/frame (best) | steal % |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for scene, h, w in CASES:
        if args.scenes and scene not in args.scenes:
            continue
        r = bench(scene, h, w, args.frames, args.repeats, args.device)
        print(
            f"| {r['scene']} | {r['size']} | {r['views']} | {r['frames']} | {r['build_s']:.2f} | {r['median_s']:.3f} "
            f"| {r['frames'] / r['median_s']:.1f} | {r['frames'] / r['best_s']:.1f} | {1e3 * r['cpu_s'] / r['frames']:.0f} | {r['steal_pct']:.0f} |"
        )
    if hasattr(os, "getloadavg"):
        print(
            f"\nload average at end: {os.getloadavg()[0]:.2f} (above ~{os.cpu_count()} the numbers are contended)"
        )


if __name__ == "__main__":
    main()
