"""TSDF fusion speed, mesh agreement and memory: depthstream against Open3D 0.19.

Renders a synthetic sequence (endoscopy by default: 50 frames of 256x320 with ground-truth
depth and poses), builds the voxel lattice ``reconstruct_sequence`` builds for it (the box
of the back-projected depths plus truncation and one voxel, ``--resolution`` voxels along
its longest side, truncation 4 voxels) and fuses every frame, with colour, into

* depthstream's dense box (``TSDFVolume``) and sparse voxel blocks (``SparseTSDFVolume``,
  allocated from every pixel, its default, and from every 4th pixel along each axis);
* Open3D's ``ScalableTSDFVolume`` with its defaults (``depth_sampling_stride=4``: blocks
  allocated from every 4th pixel along each axis; ``volume_unit_resolution=16``), tensor
  ``VoxelBlockGrid`` (8³ blocks, allocation from every pixel) and ``UniformTSDFVolume``
  (a cube, so it holds more voxels than the box), at the same voxel size and truncation
  (``pip install 'depthstream[bench]'``: Open3D is pinned to 0.19.0, whose scalable
  volume reads ``depth_scale`` correctly; 0.20's does not).

On CPU depthstream runs its compiled Numba loops (``reconstruction/tsdf_kernels.py``);
their first call in a process compiles them or loads Numba's on-disk cache, so every
method is run once before the timed rounds.

The methods run in interleaved rounds (each round runs every method once, in a rotated
order); the table gives the median fusion wall time and CPU time (``process_time``, the
fairer figure on a loaded machine: every method runs one thread) and mesh-extraction time
over the rounds, the
symmetric vertex chamfer of each mesh to the dense mesh in voxels, and the voxels and
memory each volume holds. It prints the machine and ``uptime`` before and after.

    python benchmarks/bench_tsdf.py                       # 50 frames, resolution 192
    python benchmarks/bench_tsdf.py --resolution 128 --rounds 5 --threads 1
    python benchmarks/bench_tsdf.py --skip dense --device cuda
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import time
from collections.abc import Callable

import numpy as np
import torch

from depthstream.inference.speed import processor_name

BYTES_PER_VOXEL = 20  # tsdf, weight and RGB as float32 (all five volumes)


def _uptime() -> str:
    """``uptime``'s line (or the load averages where it is missing)."""
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "load average: " + ", ".join(f"{x:.2f}" for x in os.getloadavg())


def scene(args) -> dict:
    """Render the frames and build ``reconstruct_sequence``'s lattice for them."""
    from depthstream.data.synth.renderer import render_sequence
    from depthstream.geometry.pose import invert_transform
    from depthstream.reconstruction.pipeline import default_voxel_size
    from depthstream.reconstruction.tsdf import bounds_from_frames

    seq = render_sequence(args.scene, args.frames, args.height, args.width, seed=args.seed)
    poses = torch.from_numpy(seq.poses)
    poses = invert_transform(poses[:1]) @ poses  # world = first camera, as the pipeline
    K = torch.from_numpy(seq.K)
    depths = [torch.from_numpy(d) for d in seq.depth]
    lower, upper = bounds_from_frames(depths, K, list(poses), stride=1)
    voxel = default_voxel_size(lower, upper, args.resolution)
    trunc = 4.0 * voxel
    lower, upper = lower - (trunc + voxel), upper + (trunc + voxel)
    dims = [int(np.ceil(float(e) / voxel)) + 1 for e in (upper - lower)]
    return dict(
        rgb=seq.rgb, depth=seq.depth, depths=depths, K=K, poses=poses, lower=lower,
        dims=dims, voxel=voxel, trunc=trunc, unit=seq.unit,
    )  # fmt: skip


def run_depthstream(s: dict, sparse: bool, device: str, alloc_stride: int = 1) -> dict:
    """Fuse with depthstream's dense or sparse volume; times, mesh and held voxels."""
    from depthstream.reconstruction.tsdf import SparseTSDFVolume, TSDFVolume

    dev = torch.device(device)
    if sparse:
        vol = SparseTSDFVolume(
            s["voxel"], trunc=s["trunc"], origin=s["lower"], device=dev, alloc_stride=alloc_stride
        )
    else:
        vol = TSDFVolume(s["lower"], s["voxel"], s["dims"], trunc=s["trunc"], device=dev)
    rgb = [torch.from_numpy(c).to(dev) for c in s["rgb"]]
    depths = [d.to(dev) for d in s["depths"]]
    K, poses = s["K"].to(dev), s["poses"].to(dev)
    _sync(dev)
    t0, c0 = time.perf_counter(), time.process_time()
    for d, T, c in zip(depths, poses, rgb, strict=True):
        vol.integrate(d, K, T, color=c)
    _sync(dev)
    t1, c1 = time.perf_counter(), time.process_time()
    verts, _, _ = vol.extract_mesh()
    t2 = time.perf_counter()
    return dict(fuse=t1 - t0, cpu=c1 - c0, mesh=t2 - t1, verts=verts, voxels=vol.num_voxels)


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def _o3d_frames(s: dict, o3d, shift: np.ndarray) -> list:
    """Open3D RGB-D images and extrinsics (world-to-camera, world moved by ``-shift``)."""
    frames = []
    for d, c, T in zip(s["depth"], s["rgb"], s["poses"].numpy(), strict=True):
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(np.ascontiguousarray(c)),
            o3d.geometry.Image(np.ascontiguousarray(d.astype(np.float32))),
            depth_scale=1.0,
            depth_trunc=1e9,
            convert_rgb_to_intensity=False,
        )
        T = T.copy()
        T[:3, 3] -= shift
        frames.append((rgbd, np.linalg.inv(T)))
    return frames


def run_open3d_legacy(s: dict, o3d, uniform: bool) -> dict:
    """Open3D's ScalableTSDFVolume or UniformTSDFVolume. Their voxel centres are at
    ``(i + ½)·voxel`` of their origin, so the world is shifted to put them on our lattice."""
    integ = o3d.pipelines.integration
    shift = s["lower"].double().numpy() - s["voxel"] / 2
    h, w = s["depth"].shape[1:]
    K = s["K"].numpy()
    intr = o3d.camera.PinholeCameraIntrinsic(w, h, K[0, 0], K[1, 1], K[0, 2], K[1, 2])
    color = integ.TSDFVolumeColorType.RGB8
    if uniform:
        res = max(s["dims"])
        vol = integ.UniformTSDFVolume(s["voxel"] * res, res, s["trunc"], color)
        voxels = res**3
    else:
        vol = integ.ScalableTSDFVolume(s["voxel"], s["trunc"], color)
        voxels = None  # Open3D does not expose its unit count
    frames = _o3d_frames(s, o3d, shift)
    t0, c0 = time.perf_counter(), time.process_time()
    for rgbd, extrinsic in frames:
        vol.integrate(rgbd, intr, extrinsic)
    t1, c1 = time.perf_counter(), time.process_time()
    verts = np.asarray(vol.extract_triangle_mesh().vertices) + shift
    t2 = time.perf_counter()
    return dict(fuse=t1 - t0, cpu=c1 - c0, mesh=t2 - t1, verts=verts, voxels=voxels)


def run_open3d_vbg(s: dict, o3d) -> dict:
    """Open3D's tensor VoxelBlockGrid (blocks of 8³, as ours), CPU."""
    core = o3d.core
    f32 = core.float32
    vbg = o3d.t.geometry.VoxelBlockGrid(
        ["tsdf", "weight", "color"], [f32, f32, f32], [[1], [1], [3]],
        voxel_size=s["voxel"], block_resolution=8, block_count=200_000,
    )  # fmt: skip
    shift = s["lower"].double().numpy()  # its voxel centres are at i·voxel
    K = core.Tensor(s["K"].numpy(), core.float64)
    mult = s["trunc"] / s["voxel"]
    frames = [
        (
            o3d.t.geometry.Image(core.Tensor(np.ascontiguousarray(d.astype(np.float32)))),
            o3d.t.geometry.Image(core.Tensor(np.ascontiguousarray(c, np.float32) / 255)),
            core.Tensor(extrinsic, core.float64),
        )
        for (_, extrinsic), d, c in zip(
            _o3d_frames(s, o3d, shift), s["depth"], s["rgb"], strict=True
        )
    ]
    t0, c0 = time.perf_counter(), time.process_time()
    for depth, color, extrinsic in frames:
        blocks = vbg.compute_unique_block_coordinates(depth, K, extrinsic, 1.0, 1e9, mult)
        vbg.integrate(blocks, depth, color, K, extrinsic, 1.0, 1e9, mult)
    t1, c1 = time.perf_counter(), time.process_time()
    # every observed voxel (its default, 3, drops voxels seen fewer than three times)
    mesh = vbg.extract_triangle_mesh(weight_threshold=1.0)
    verts = mesh.vertex.positions.numpy() + shift
    t2 = time.perf_counter()
    return dict(
        fuse=t1 - t0, cpu=c1 - c0, mesh=t2 - t1, verts=verts, voxels=vbg.hashmap().size() * 8**3
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scene", default="endoscopy", choices=["endoscopy", "driving"])
    parser.add_argument("--frames", type=int, default=50)
    parser.add_argument("--height", type=int, default=256)
    parser.add_argument("--width", type=int, default=320)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--resolution", type=int, default=192, help="voxels along the longest side")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--threads", type=int, default=None, help="torch and OpenMP threads")
    parser.add_argument("--device", default="cpu", help="depthstream's device (Open3D: CPU)")
    parser.add_argument("--skip", nargs="*", default=[], help="methods to leave out: dense, open3d")
    args = parser.parse_args()
    if args.threads:
        os.environ["OMP_NUM_THREADS"] = str(args.threads)  # before Open3D loads OpenMP
        torch.set_num_threads(args.threads)
    try:
        import open3d as o3d
    except ImportError:
        o3d = None
    print(
        f"machine: {platform.platform()} | processor: {processor_name()} | cores: {os.cpu_count()}"
    )
    print(
        f"torch {torch.__version__} ({torch.get_num_threads()} threads, depthstream on {args.device})"
        f" | open3d {getattr(o3d, '__version__', 'not installed')}"
        f" (OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')})"
    )
    print(f"before: {_uptime()}")
    s = scene(args)
    n_box = int(np.prod(s["dims"]))
    print(
        f"{args.frames} {args.scene} frames of {args.height}x{args.width}; voxel {s['voxel']:.4g} "
        f"{s['unit']}, truncation 4 voxels, box {s['dims'][0]}x{s['dims'][1]}x{s['dims'][2]} = "
        f"{n_box / 1e6:.2f} M voxels; {args.rounds} interleaved rounds after one warm-up; "
        "Open3D Scalable at its default depth_sampling_stride 4"
    )
    runners: dict[str, Callable[[], dict]] = {
        "depthstream dense": lambda: run_depthstream(s, False, args.device),
        "depthstream sparse": lambda: run_depthstream(s, True, args.device),
        # allocation from every 4th pixel along each axis, as Open3D's scalable volume
        "depthstream sparse, alloc_stride 4": lambda: run_depthstream(s, True, args.device, 4),
    }
    if o3d is not None and "open3d" not in args.skip:
        runners["Open3D Scalable"] = lambda: run_open3d_legacy(s, o3d, uniform=False)
        runners["Open3D VoxelBlockGrid"] = lambda: run_open3d_vbg(s, o3d)
        runners["Open3D Uniform"] = lambda: run_open3d_legacy(s, o3d, uniform=True)
    if "dense" in args.skip:
        runners.pop("depthstream dense")
    names = list(runners)
    for n in names:  # warm-up: Numba's compilation / cache load, Open3D's first call
        runners[n]()
    results: dict[str, list[dict]] = {n: [] for n in names}
    for r in range(args.rounds):
        for n in names[r % len(names) :] + names[: r % len(names)]:  # rotated order
            results[n].append(runners[n]())
    print(f"after: {_uptime()}\n")
    _table(results, s, n_box)


def _table(results: dict[str, list[dict]], s: dict, n_box: int) -> None:
    """Print the one table (times are medians over the rounds)."""
    from depthstream.reconstruction.mesh import vertex_chamfer

    ref_name = "depthstream dense" if "depthstream dense" in results else "depthstream sparse"
    ref = results[ref_name][-1]["verts"]
    peer = results.get("Open3D Scalable", results[ref_name])
    base = statistics.median(r["fuse"] for r in peer)
    base_cpu = statistics.median(r["cpu"] for r in peer)
    print(
        f"| method | fusion s (median) | ms/frame | × Open3D Scalable | CPU s | × Open3D (CPU) "
        f"| mesh s | vertices | chamfer to {ref_name.split()[-1]} (voxels) | voxels held "
        f"| memory MB |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for name, runs in results.items():
        fuse = statistics.median(r["fuse"] for r in runs)
        cpu = statistics.median(r["cpu"] for r in runs)
        mesh = statistics.median(r["mesh"] for r in runs)
        verts = runs[-1]["verts"]
        chamfer = vertex_chamfer(verts, ref)[0] / s["voxel"]
        vox = runs[-1]["voxels"]
        held = "n/a" if vox is None else f"{vox / 1e6:.2f} M ({100 * vox / n_box:.0f} % of box)"
        mem = "n/a" if vox is None else f"{vox * BYTES_PER_VOXEL / 2**20:.0f}"
        print(
            f"| {name} | {fuse:.3f} | {1e3 * fuse / len(s['depths']):.1f} | {fuse / base:.2f} "
            f"| {cpu:.3f} | {cpu / base_cpu:.2f} | {mesh:.3f} | {len(verts)} | {chamfer:.4f} | {held} | {mem} |"
        )


if __name__ == "__main__":
    main()
