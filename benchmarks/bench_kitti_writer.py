"""Write speed of the KITTI raw writer, with and without the grayscale cameras 0 / 1.

Renders one driving sequence once, then writes it with ``write_kitti_raw`` (images 02 / 03,
``proj_depth``, OXTS packets and timestamps; no LiDAR scans) alternately with ``gray=False``
and ``gray=True``, and prints one table: ms per frame (median and best of the repeats), the
CPU ms per frame, and the time of the OXTS packets + timestamps alone, with the machine and
its load.

    python benchmarks/bench_kitti_writer.py --frames 20 --repeats 3
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from depthstream.data.synth.oxts import T_ENU_WORLD, kitti_timestamps, write_oxts
from depthstream.data.synth.renderer import render_sequence
from depthstream.data.synth.writers import write_kitti_raw
from depthstream.inference.speed import processor_name


def _time(fn) -> tuple[float, float]:
    start, cpu = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - start, time.process_time() - cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--height", type=int, default=192)
    parser.add_argument("--width", type=int, default=640)
    args = parser.parse_args()
    seq = render_sequence("driving", args.frames, args.height, args.width, seed=0, progress=False)
    runs: dict[bool, list[tuple[float, float]]] = {False: [], True: []}
    oxts = []
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeats):
            for gray in (False, True) if r % 2 == 0 else (True, False):
                out = Path(tmp) / "k"
                runs[gray].append(_time(lambda g=gray, o=out: write_kitti_raw(o, "2011_09_26", 1, seq, gray=g)))
                shutil.rmtree(out)
            stamps = kitti_timestamps(dt.datetime(2011, 9, 26), args.frames)
            poses = T_ENU_WORLD @ np.asarray(seq.poses)
            oxts.append(_time(lambda p=poses, s=stamps: write_oxts(Path(tmp) / "o", p, s, 10.0))[0])
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    print(f"machine: {platform.platform()} | processor: {processor_name()} | cores: {os.cpu_count()} "
          f"| load average: {load[0]:.2f}, {load[1]:.2f}, {load[2]:.2f}")
    print(f"\n{args.frames} frames at {args.height}x{args.width}, {args.repeats} repeats (alternating order)\n")
    print("| write_kitti_raw | ms/frame (median) | ms/frame (best) | CPU ms/frame (best) |")
    print("|---|---:|---:|---:|")
    for gray, label in ((False, "without image_00/01"), (True, "with grayscale image_00/01 (default)")):
        wall = [w for w, _ in runs[gray]]
        cpu = min(c for _, c in runs[gray])
        print(f"| {label} | {1e3 * statistics.median(wall) / args.frames:.1f} | "
              f"{1e3 * min(wall) / args.frames:.1f} | {1e3 * cpu / args.frames:.1f} |")
    print(f"| OXTS packets + timestamps alone | {1e3 * statistics.median(oxts) / args.frames:.2f} | "
          f"{1e3 * min(oxts) / args.frames:.2f} | |")


if __name__ == "__main__":
    main()
