"""Table 3 of the recurrent-attention paper: time per frame and fps of the online models.

Measures, in one run and through one inference path, the five rows of the paper's Table
3 at batch 1 (default 192x640): Baseline, convGRU, convGRU + attention, convLSTM,
convLSTM + attention. Each row's network is the one its Table 1 config builds
(``configs/recurrent/*.yaml``; random weights: time does not depend on their values).

Inference path: every row runs through the project's default inference path,
:func:`depthstream.inference.backends.make_runner` (``--backend``, default ``auto``: on a
CPU OpenVINO on the exported graph, bf16 where the CPU has it natively; on CUDA torch
fp16; ``--backend torch`` is :func:`~depthstream.models.depth_net.optimize_for_inference`),
called once per frame with the state of the previous frame carried, as
``DepthPredictor.predict`` and ``Streamer`` run it. The baseline goes the same way (its
state is ``None``).

Measurement: every round times one frame of every item in turn (round-robin, the order
rotated every round), so a load change on a shared machine hits all rows alike; per row the
median and the standard deviation over the rounds are reported (fps from the per-frame
times), and "vs baseline" is the median over the rounds of the row's time over the
baseline's in the same round (:func:`relative_to`). Wall time and the
process's CPU time are both reported: with one thread the CPU time is the frame's compute
without the waits for cores that other processes hold. Each recurrent row keeps its
state across rounds, like a long video. ``--runs N`` repeats the whole interleaved
measurement N times and prints each run's "vs baseline" with their median and range, so a
reader can see whether a difference is beyond the run-to-run noise.

With ``--backend torch`` a second table checks that streaming adds nothing:
:meth:`Streamer.step` (inside the mode's autocast, on the same converted model) of each
recurrent model against the baseline's per-frame forward plus that model's recurrent
bottleneck alone (on the encoder's deepest feature, carrying its state), timed in the same
rounds.

Usage::

    python benchmarks/recurrent_speed.py                        # 192x640, 1 and 2 threads
    python benchmarks/recurrent_speed.py --threads 2 --repeats 20 --runs 5
    python benchmarks/recurrent_speed.py --extra                # + attention at 128/256 and 512/512 channels
    python benchmarks/recurrent_speed.py --backend torch --mode fp32   # torch fp32 channels_last
    python benchmarks/recurrent_speed.py --device cuda --threads 0
    python benchmarks/recurrent_speed.py --threads 2 --profile 30     # OpenVINO per-node profile, grouped

``--profile FRAMES`` times nothing: it compiles the baseline and the recurrent rows with
OpenVINO's ``PERF_COUNT`` and prints, per row, the per-node times (median over the frames)
summed over the encoder, the recurrent convolutions, the rest of the recurrent block (gates,
attention, history shift), the reorders / converts at the state inputs and outputs and the
decoder, and the same per kernel type: where a row's extra time per frame goes.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import torch
from torch import Tensor, nn

from depthstream.config import ModelConfig, load_config
from depthstream.inference.backends import BACKENDS, GraphRunner, make_runner
from depthstream.inference.speed import count_gflops, machine_description, synchronize
from depthstream.inference.streaming import Streamer
from depthstream.models.depth_net import (
    INFERENCE_MODES,
    InferenceRunner,
    build_depth_net,
)

CONFIGS = Path(__file__).resolve().parents[1] / "configs" / "recurrent"

# Table 3 row -> the Table 1 config whose network it times
ROWS: dict[str, str] = {
    "Baseline": "baseline.yaml",
    "convGRU": "convgru.yaml",
    "convGRU + Attention": "convgru_weights_mod3.yaml",
    "convLSTM": "convlstm.yaml",
    "convLSTM + Attention": "convlstm_weights_mod3.yaml",
}
# the paper's Table 3 (ms per frame, GTX-1060 Max-Q)
PAPER_MS = {
    "Baseline": 14.2,
    "convGRU": 15.7,
    "convGRU + Attention": 17.4,
    "convLSTM": 15.9,
    "convLSTM + Attention": 17.6,
}
GOAL = 0.15  # issue 4: attention costs at most +15% over the baseline's time per frame


def row_model_config(row: str, hidden_channels: int | list[int] | None = None) -> ModelConfig:
    """The :class:`ModelConfig` of a Table 3 row, read from its Table 1 config.

    ``init_from`` is cleared (timing needs no trained weights); ``hidden_channels``
    overrides the recurrent width (the ``--extra`` rows).
    """
    cfg = load_config(CONFIGS / ROWS[row]).model
    args = dict(cfg.bottleneck_args)
    if hidden_channels is not None:
        args["hidden_channels"] = hidden_channels
    return replace(cfg, init_from="", pretrained="none", bottleneck_args=args)


@dataclass
class Item:
    """One timed callable, its per-round wall times and process CPU times (ms)."""

    name: str
    run: Callable[[], object]
    times: list[float]
    cpu_times: list[float] = field(default_factory=list)




def time_round_robin(items: list[Item], rounds: int, warmup: int, device: torch.device) -> None:
    """Call every item once per round (the order rotated every round), ``warmup`` untimed rounds first.

    Appends the wall time (``time.perf_counter``) to ``item.times`` and the CPU time of this
    process (``time.process_time``, all its threads) to ``item.cpu_times``, both in ms. With
    one thread on a CPU the CPU time is the frame's compute without the time spent waiting
    for cores that other processes hold: the load-robust figure on a shared machine.
    """
    for r in range(warmup + rounds):
        shift = r % len(items)  # a different item goes first in each round: no fixed position bias
        for item in items[shift:] + items[:shift]:
            synchronize(device)
            cpu0, start = time.process_time(), time.perf_counter()
            item.run()
            synchronize(device)
            wall, cpu = time.perf_counter() - start, time.process_time() - cpu0
            if r >= warmup:
                item.times.append(wall * 1e3)
                item.cpu_times.append(cpu * 1e3)


def relative_to(item: list[float], baseline: list[float]) -> float:
    """Median over the rounds of ``item / baseline - 1``, both timed in the same round.

    On a shared machine whose speed drifts between rounds (other guests, steal time), the
    ratio within a round cancels the drift that a ratio of the two medians keeps."""
    return statistics.median(t / b for t, b in zip(item, baseline, strict=True)) - 1.0


def _std(values: list[float]) -> float:
    return statistics.stdev(values) if len(values) > 1 else 0.0


def _autocast(runner: InferenceRunner) -> contextlib.AbstractContextManager:
    """The autocast context of ``runner``'s mode (a no-op context for fp32 modes)."""
    if runner.dtype is None:
        return contextlib.nullcontext()
    return torch.autocast(runner.device.type, dtype=runner.dtype)


def runner_step(runner: InferenceRunner, image: Tensor) -> Callable[[], object]:
    """One frame through the inference path, carrying the state (what ``DepthPredictor.predict`` runs)."""
    holder: dict[str, object] = {"state": None}

    def run() -> object:
        out = runner(image, holder["state"])
        holder["state"] = out["state"]
        return out["depth"]

    return run


def streamer_step(runner: InferenceRunner, frame: Tensor, size: tuple[int, int]) -> Callable[[], object]:
    """:meth:`Streamer.step` on ``runner``'s (converted) model, inside the runner's autocast."""
    streamer = Streamer(runner.model, device=runner.device, input_size=size)

    def run() -> object:
        with _autocast(runner):
            return streamer.step(frame)

    return run


def bottleneck_only(runner: InferenceRunner, image: Tensor) -> Callable[[], object]:
    """The model's recurrent bottleneck alone, on its encoder's features of ``image``, carrying its state."""
    model = runner.model
    with torch.inference_mode(), _autocast(runner):
        features = model.encoder(image.contiguous(memory_format=torch.channels_last)
                                 if runner.channels_last else image)
    holder: dict[str, object] = {"state": None}

    def run() -> object:
        with torch.inference_mode(), _autocast(runner):
            out, holder["state"] = model.bottleneck(features, holder["state"])
        return out

    return run


def _gflops(model: nn.Module, image: Tensor) -> float:
    flags = [p.requires_grad for p in model.parameters()]
    model.requires_grad_(False)  # FlopCounterMode's module hooks trip over the learnt h0 otherwise
    try:
        return count_gflops(model, image)
    finally:
        for p, flag in zip(model.parameters(), flags):
            p.requires_grad_(flag)


def measure(
    height: int, width: int, device: torch.device, backend: str, mode: str, extra: bool,
) -> tuple[list[tuple[str, float, Item]], list[tuple[str, Item, Item, Item]], list[Item], str]:
    """Build every row's runner; returns (rows, streaming-check rows, all items to time, resolved path)."""
    specs: list[tuple[str, ModelConfig]] = [(row, row_model_config(row)) for row in ROWS]
    if extra:  # other widths of the attention block (the configs: 256 per layer)
        specs += [
            (f"{row}, {'/'.join(map(str, c))} ch.", row_model_config(row, c))
            for c in ([128, 256], [512, 512])
            for row in ("convGRU + Attention", "convLSTM + Attention")
        ]
    frame = torch.rand(3, height, width, generator=torch.Generator().manual_seed(0)).to(device)
    image = frame.unsqueeze(0)
    rows: list[tuple[str, float, Item]] = []
    checks: list[tuple[str, Item, Item, Item]] = []
    items: list[Item] = []
    baseline_forward: Item | None = None
    resolved = mode
    for name, cfg in specs:
        torch.manual_seed(0)
        model = build_depth_net(cfg).to(device).eval()
        gflops = _gflops(model, image)
        runner = make_runner(model, backend, mode)
        resolved = runner.mode
        step = Item(f"{name}: step", runner_step(runner, image), [])
        step.run()  # compile / export outside the timed rounds (cached on disk)
        items.append(step)
        rows.append((name, gflops, step))
        if not isinstance(runner, InferenceRunner):
            continue  # the streaming check below needs the torch modules
        if name == "Baseline":
            baseline_forward = Item("Baseline: forward", runner_step(runner, image), [])
            items.append(baseline_forward)
        elif baseline_forward is not None and getattr(model.bottleneck, "stateful", False):
            stream = Item(f"{name}: Streamer.step", streamer_step(runner, frame, (height, width)), [])
            cell = Item(f"{name}: bottleneck", bottleneck_only(runner, image), [])
            items += [stream, cell]
            checks.append((name, stream, baseline_forward, cell))
    return rows, checks, items, resolved


def print_runs(rows: list[tuple[str, float, Item]], per_run: list[dict[str, float]]) -> None:
    """Each run's "vs baseline" per row, with the median and range over the runs."""
    names = [name for name, _, _ in rows[1:]]
    print(f"\n| vs baseline, {len(per_run)} interleaved runs | " + " | ".join(f"run {i + 1}" for i in range(len(per_run)))
          + " | median | min ... max |")
    print("|---|" + "---:|" * (len(per_run) + 2))
    for name in names:
        values = [run[name] for run in per_run]
        cells = " | ".join(f"{100 * v:+.1f}%" for v in values)
        print(f"| {name} | {cells} | {100 * statistics.median(values):+.1f}% | "
              f"{100 * min(values):+.1f} ... {100 * max(values):+.1f}% |")
    for name in names:
        if "Attention" in name and "ch." not in name:
            values = [run[name] for run in per_run]
            verdict = "meets" if max(values) <= GOAL else ("median meets" if statistics.median(values) <= GOAL else "misses")
            print(f"goal over {len(per_run)} runs: {name} median {100 * statistics.median(values):+.1f}% "
                  f"(range {100 * min(values):+.1f} ... {100 * max(values):+.1f}%): {verdict} the +{100 * GOAL:.0f}% goal")


def print_tables(rows: list[tuple[str, float, Item]], checks: list[tuple[str, Item, Item, Item]]) -> None:
    """Print Table 3 (markdown) and the streaming check."""
    print("| Approach | GFLOPs/frame | Time (ms per frame) | Speed (fps) | vs baseline | CPU ms | CPU vs baseline | paper |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for name, gflops, item in rows:
        ms, cpu = statistics.median(item.times), statistics.median(item.cpu_times)
        fps = [1e3 / t for t in item.times]
        paper = PAPER_MS.get(name)
        paper_txt = f"{100 * (paper / PAPER_MS['Baseline'] - 1):+.0f}%" if paper else ""
        first = item is rows[0][2]
        rel = "" if first else f"{100 * relative_to(item.times, rows[0][2].times):+.1f}%"
        rel_cpu = "" if first else f"{100 * relative_to(item.cpu_times, rows[0][2].cpu_times):+.1f}%"
        print(
            f"| {name} | {gflops:.2f} | {ms:.1f} ± {_std(item.times):.1f} | "
            f"{statistics.median(fps):.2f} ± {_std(fps):.2f} | {rel} | {cpu:.1f} | {rel_cpu} | {paper_txt} |"
        )
    for name, _, item in rows:
        if "Attention" in name and "ch." not in name:
            over = relative_to(item.times, rows[0][2].times)
            over_cpu = relative_to(item.cpu_times, rows[0][2].cpu_times)
            verdict = "meets" if over <= GOAL else "misses"
            print(f"goal: {name} {100 * over:+.1f}% over the baseline (CPU time {100 * over_cpu:+.1f}%), "
                  f"{verdict} the +{100 * GOAL:.0f}% goal on wall time")
    if checks:
        print("\n| Streaming check | Streamer.step (ms) | per-frame forward + bottleneck alone (ms) | streaming overhead |")
        print("|---|---:|---:|---:|")
        for name, step, forward, cell in checks:
            s = statistics.median(step.times)
            # per round: the baseline forward and the bottleneck measured in the same round
            parts = [f + c for f, c in zip(forward.times, cell.times)]
            p = statistics.median(parts)
            print(f"| {name} | {s:.1f} | {p:.1f} ({statistics.median(forward.times):.1f} + "
                  f"{statistics.median(cell.times):.1f}) | {s - p:+.1f} ms ({100 * (s / p - 1):+.1f}%) |")


PROFILE_GROUPS = (
    "encoder", "recurrent convolutions", "recurrent gates, attention, history", "state inputs/outputs",
    "decoder", "image input, depth output",
)


def profile_group(name: str, kind: str) -> str:
    """The :data:`PROFILE_GROUPS` entry of an OpenVINO node (by its name, which keeps the ONNX scope)."""
    if "state_in" in name or "state_out" in name:
        return "state inputs/outputs"
    if "/bottleneck/" in name:
        return "recurrent convolutions" if kind.startswith("Convolution") else "recurrent gates, attention, history"
    if "/encoder/" in name:
        return "encoder"
    if "/decoder/" in name:
        return "decoder"
    return "image input, depth output"


def profile_rows(rows: list[str], height: int, width: int, frames: int, threads: int) -> None:
    """OpenVINO's per-node profile (``PERF_COUNT``) of each row on the default graph backend,
    grouped (:func:`profile_group`): per node the median over ``frames`` frames (state carried,
    rows interleaved frame by frame), summed per group, and the same for every kernel type."""
    image = torch.rand(1, 3, height, width, generator=torch.Generator().manual_seed(0))
    runners, carried, samples = {}, {}, {}
    for row in rows:
        torch.manual_seed(0)
        runners[row] = GraphRunner(build_depth_net(row_model_config(row)).eval(), "openvino", "auto",
                                   threads=threads, profile=True)
        carried[row], samples[row] = runners[row](image)["state"], {}
    for frame in range(frames + 3):
        for row in rows if frame % 2 else rows[::-1]:
            carried[row] = runners[row](image, carried[row])["state"]
            for name, (kind, ms) in runners[row].profile_ms(image.shape).items():
                if frame >= 3:
                    samples[row].setdefault((name, kind), []).append(ms)
    totals = {row: {} for row in rows}
    kinds = {row: {} for row in rows}
    for row in rows:
        for (name, kind), values in samples[row].items():
            ms = statistics.median(values)
            group = profile_group(name, kind)
            totals[row][group] = totals[row].get(group, 0.0) + ms
            kinds[row][kind] = kinds[row].get(kind, 0.0) + ms
    print(f"\n## OpenVINO per-node profile ({runners[rows[0]].mode}, {threads} threads), ms per frame, "
          f"median over {frames} frames per node\n")
    print("| group | " + " | ".join(rows) + " |")
    print("|---|" + "---:|" * len(rows))
    for group in PROFILE_GROUPS:
        print(f"| {group} | " + " | ".join(f"{totals[row].get(group, 0.0):.2f}" for row in rows) + " |")
    print("| **sum of nodes** | " + " | ".join(f"**{sum(totals[row].values()):.2f}**" for row in rows) + " |")
    top = sorted(set().union(*kinds.values()), key=lambda k: -max(kinds[row].get(k, 0.0) for row in rows))[:12]
    print("\n| kernel | " + " | ".join(rows) + " |")
    print("|---|" + "---:|" * len(rows))
    for kind in top:
        print(f"| {kind} | " + " | ".join(f"{kinds[row].get(kind, 0.0):.2f}" for row in rows) + " |")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--height", type=int, default=192)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--repeats", type=int, default=20, help="timed rounds (every row once per round)")
    parser.add_argument("--warmup", type=int, default=3, help="untimed rounds first")
    parser.add_argument("--threads", default="1,2", help="comma-separated torch thread counts; 0: torch's default")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--backend", default="auto", choices=BACKENDS,
                        help="inference backend (make_runner): auto is the project default")
    parser.add_argument("--mode", default="auto", choices=INFERENCE_MODES,
                        help="precision: auto (bf16 where native), fp32, bf16; torch also eager, fp16")
    parser.add_argument("--runs", type=int, default=1, help="repeat the interleaved measurement this many times")
    parser.add_argument(
        "--extra", action="store_true", help="also time attention at 128/256 and 512/512 channels"
    )
    parser.add_argument(
        "--profile", type=int, default=0, metavar="FRAMES",
        help="instead of timing: OpenVINO's per-node profile of the baseline and the attention rows over FRAMES frames",
    )
    args = parser.parse_args(argv)
    device = torch.device(args.device)
    threads = [int(t) for t in args.threads.split(",") if t.strip()]
    torch.set_flush_denormal(True)
    if args.profile:
        torch.set_num_threads(threads[-1] or torch.get_num_threads())
        print(machine_description(device))
        profile_rows(["Baseline", "convGRU", "convGRU + Attention", "convLSTM + Attention"],
                     args.height, args.width, args.profile, torch.get_num_threads())
        print(f"\nload average at the end: {', '.join(f'{x:.1f}' for x in os.getloadavg())}")
        return 0
    for n in threads:
        if n > 0:
            torch.set_num_threads(n)
        t0 = time.perf_counter()
        rows, checks, items, mode = measure(args.height, args.width, device, args.backend, args.mode, args.extra)
        per_run: list[dict[str, float]] = []
        for _ in range(max(1, args.runs)):
            start = {item.name: len(item.times) for item in items}
            time_round_robin(items, args.repeats, args.warmup, device)
            base = rows[0][2]
            per_run.append({
                name: relative_to(item.times[start[item.name]:], base.times[start[base.name]:])
                for name, _, item in rows[1:]
            })
        print(f"\n## {args.height}x{args.width}, batch 1, device {device}, inference path {mode!r} "
              f"(--backend {args.backend} --mode {args.mode}), {args.runs} run(s) of {args.repeats} rounds "
              f"after {args.warmup} warm-up each")
        print(machine_description(device))
        print()
        print_tables(rows, checks)
        if args.runs > 1:
            print_runs(rows, per_run)
        print(f"\nload average at the end: {', '.join(f'{x:.1f}' for x in os.getloadavg())} "
              f"(above {os.cpu_count()} means the timings were contended); {time.perf_counter() - t0:.0f} s")
        sys.stdout.flush()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
