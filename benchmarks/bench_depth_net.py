"""Speed of the depth network (ResNet-18 U-Net, identity bottleneck) per inference variant.

Prints one table: parameters, GFLOPs per frame (``torch.utils.flop_counter``), ms per frame
at batch 1 (median of ``--repeats`` after warm-up) for each inference variant, with the
largest and the mean relative depth difference to plain fp32 eager (the mean bounds how
much abs_rel can change: |abs_rel' - abs_rel| <= mean |d' - d| / d), and training images/s
(batch 4, forward + backward + Adam step).

Usage::

    python benchmarks/bench_depth_net.py                       # 192x640, every variant
    python benchmarks/bench_depth_net.py --variants eager,bf16 --repeats 10
    python benchmarks/bench_depth_net.py --checkpoint runs/x/best.pt   # trained weights
    python benchmarks/bench_depth_net.py --device cuda --variants eager,inference_cl,fp16,bf16,compile

Variants: eager (plain fp32, no_grad), inference_cl (inference_mode + channels_last),
bf16_recast (+ bf16 autocast over the fp32 weights, which autocast casts at every call),
bf16 (+ bf16 autocast with the weights cast once: optimize_for_inference's default path),
fp16 (the same with fp16, CUDA), jit (torch.jit.trace + freeze,
oneDNN fusion; CPU), compile (torch.compile), onnx (ONNX Runtime CPUExecutionProvider,
CPU), openvino_f32 / openvino_bf16 (OpenVINO on the exported graph with
INFERENCE_PRECISION_HINT f32 / bf16, through depthstream.inference.backends.GraphRunner,
CPU), default (what DepthPredictor, Streamer, predict, evaluate and the quickstart run:
make_runner(net, "auto"), i.e. OpenVINO bf16 on CPUs with native bf16), train (images/s).
The "first call" column is the setup cost of the first frame (tracing, export, compile;
the graph backends read an on-disk cache on later runs: set DEPTHSTREAM_CACHE to an empty
folder to measure a cold start).
"""

from __future__ import annotations

import argparse
import copy
import io
import os
import time
import warnings
from collections.abc import Callable

import torch
from torch import Tensor, nn

from depthstream.config import ModelConfig
from depthstream.geometry.depth import disp_to_depth
from depthstream.inference.speed import count_gflops, machine_description, time_ms, time_round_robin
from depthstream.losses import supervised_depth_loss
from depthstream.models import DepthNet, build_depth_net, cast_weights_for_autocast

ALL_VARIANTS = ("eager", "inference_cl", "bf16_recast", "bf16", "fp16", "jit", "compile", "onnx",
                "openvino_f32", "openvino_bf16", "default", "train")


class DepthOnly(nn.Module):
    """``image -> depth`` wrapper (tracing and ONNX export need plain tensor outputs)."""

    def __init__(self, net: DepthNet):
        super().__init__()
        self.net = net

    def forward(self, image: Tensor) -> Tensor:
        return self.net(image)["depth"]


def make_variant(name: str, net: DepthNet, image: Tensor) -> Callable[[], Tensor]:
    """A zero-argument callable returning the depth of ``image`` the way ``name`` computes it."""
    device = image.device
    if name == "eager":

        def run() -> Tensor:
            with torch.no_grad():
                return net(image)["depth"]

        return run
    cl_net = net  # the caller passes its channels_last copy of the model for these variants
    cl_image = image.contiguous(memory_format=torch.channels_last)
    if name in ("inference_cl", "bf16_recast", "bf16", "fp16"):
        dtype = {"bf16": torch.bfloat16, "bf16_recast": torch.bfloat16, "fp16": torch.float16}.get(name)
        if name == "fp16" and device.type != "cuda":
            raise RuntimeError("fp16 autocast is a CUDA variant")
        if name in ("bf16", "fp16"):  # the project's path: weights cast once (optimize_for_inference)
            cl_net = cast_weights_for_autocast(cl_net, dtype)

        def run() -> Tensor:
            with torch.inference_mode():
                if dtype is None:
                    return cl_net(cl_image)["depth"]
                with torch.autocast(device.type, dtype=dtype):
                    return cl_net(cl_image)["depth"].float()

        return run
    if name == "jit":
        if device.type != "cpu":
            raise RuntimeError("the jit/oneDNN variant is for CPU")
        wrapped = DepthOnly(cl_net).eval()
        with torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            traced = torch.jit.trace(wrapped, cl_image, check_trace=False)
            frozen = torch.jit.optimize_for_inference(torch.jit.freeze(traced))

        def run() -> Tensor:
            with torch.no_grad():
                return frozen(cl_image)

        return run
    if name == "compile":
        compiled = torch.compile(DepthOnly(cl_net).eval())

        def run() -> Tensor:
            with torch.inference_mode():
                return compiled(cl_image)

        return run
    if name == "onnx":
        import onnxruntime as ort

        if device.type != "cpu":
            raise RuntimeError("the ONNX Runtime variant runs on CPUExecutionProvider")
        buffer = io.BytesIO()
        wrapped = DepthOnly(net).eval()  # export restores the wrapper's mode: make it eval
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            torch.onnx.export(
                wrapped,
                (image,),
                buffer,
                dynamo=False,
                opset_version=17,
                input_names=["image"],
                output_names=["depth"],
            )
        options = ort.SessionOptions()
        options.intra_op_num_threads = torch.get_num_threads()
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        session = ort.InferenceSession(
            buffer.getvalue(), options, providers=["CPUExecutionProvider"]
        )
        feed = {"image": image.numpy()}

        def run() -> Tensor:
            return torch.from_numpy(session.run(None, feed)[0])

        return run
    if name in ("openvino_f32", "openvino_bf16", "default"):
        from depthstream.inference.backends import GraphRunner, make_runner

        if name == "default":
            runner = make_runner(net, "auto")
        else:
            runner = GraphRunner(net, "openvino", "fp32" if name == "openvino_f32" else "bf16")

        def run() -> Tensor:
            return runner(image)["depth"]

        return run
    raise ValueError(f"unknown variant {name!r}; choose from {', '.join(ALL_VARIANTS)}.")


def training_images_per_s(
    cfg: ModelConfig, height: int, width: int, batch: int, steps: int, device: torch.device
) -> float:
    """Images/s of forward + supervised loss + backward + Adam step at ``batch`` (median step)."""
    torch.manual_seed(0)
    net = build_depth_net(cfg).to(device).train()
    optim = torch.optim.Adam(net.parameters(), lr=1e-4)
    image = torch.rand(batch, 3, height, width, device=device)
    gt = torch.rand(batch, 1, height, width, device=device) * 80
    gt[gt < 40] = 0

    def step() -> None:
        out = net(image)
        depths = [disp_to_depth(d, net.min_depth, net.max_depth)[1] for d in out["disp"]]
        loss = supervised_depth_loss(depths, gt, image)["loss"]
        optim.zero_grad(set_to_none=True)
        loss.backward()
        optim.step()

    ms = time_ms(step, repeats=steps, warmup=1, device=device)
    return batch / (ms / 1e3)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--height", type=int, default=192)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--repeats", type=int, default=20, help="timed calls per variant (median)")
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument(
        "--variants",
        default="eager,inference_cl,bf16,jit,onnx,openvino_f32,openvino_bf16,default,train",
        help=f"comma-separated subset of {','.join(ALL_VARIANTS)}",
    )
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    parser.add_argument("--device", default="cpu")
    parser.add_argument(
        "--checkpoint", default="", help="DepthNet checkpoint (default: random init)"
    )
    parser.add_argument(
        "--logit-shift",
        type=float,
        default=-5.0,
        help="added to the scale-0 head bias of a random-init model: random weights give "
        "sigmoid ~0.5 (depth ~0.2 m), where low-precision errors look smaller than at "
        "road depths; -5 puts the median depth near 12 m (ignored with --checkpoint)",
    )
    parser.add_argument("--train-batch", type=int, default=4)
    parser.add_argument("--train-steps", type=int, default=3)
    args = parser.parse_args(argv)
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    variants = [v for v in ALL_VARIANTS if v in variants] + [
        v for v in variants if v not in ALL_VARIANTS
    ]
    unknown = [v for v in variants if v not in ALL_VARIANTS]
    if unknown:
        parser.error(
            f"unknown variants {', '.join(unknown)}; choose from {', '.join(ALL_VARIANTS)}."
        )
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)

    torch.manual_seed(0)
    cfg = ModelConfig(encoder="resnet18", bottleneck="identity", pretrained="none")
    net = DepthNet.from_checkpoint(args.checkpoint) if args.checkpoint else build_depth_net(cfg)
    net = net.to(device).eval()
    if not args.checkpoint and args.logit_shift:
        with torch.no_grad():
            net.decoder.heads[0][-1].bias.add_(args.logit_shift)
    image = torch.rand(1, 3, args.height, args.width, device=device)

    print(machine_description(device))
    print(
        f"model: {net.model_config.encoder if net.model_config else '?'} + identity + unet, "
        f"{'checkpoint ' + args.checkpoint if args.checkpoint else 'random init'}, "
        f"input {args.height}x{args.width}, device {device}"
    )
    with torch.no_grad():
        median_depth = net(image)["depth"].median().item()
    print(
        f"median predicted depth: {median_depth:.2f} m"
        + ("" if args.checkpoint else f" (scale-0 head bias shifted by {args.logit_shift:g})")
    )
    params = sum(p.numel() for p in net.parameters()) / 1e6
    gflops = count_gflops(net, image)
    print(f"parameters: {params:.2f} M   GFLOPs/frame: {gflops:.2f}\n")

    with torch.no_grad():
        reference = net(image)["depth"].float().cpu()
    cl_net = copy.deepcopy(net).to(memory_format=torch.channels_last)
    runs: dict[str, Callable[[], Tensor]] = {}
    rows: dict[str, str] = {}
    for name in variants:
        if name == "train":
            continue
        start = time.perf_counter()
        try:
            graph = name in ("eager", "onnx", "openvino_f32", "openvino_bf16", "default")
            run = make_variant(name, net if graph else cl_net, image)
            depth = run().float().cpu()  # first call: compilation / tracing happens here
        except Exception as err:  # noqa: BLE001 - a variant that fails is reported, not fatal
            rows[name] = f"failed: {type(err).__name__}: {str(err).splitlines()[0][:90]}"
            continue
        setup_s = time.perf_counter() - start
        rel = (depth - reference).abs() / reference
        rows[name] = f"{rel.max().item():>16.2e}{rel.mean().item():>17.2e}{setup_s:>14.1f}"
        runs[name] = run
    # round robin: every variant sees the same background load, which varies on shared cores
    times = time_round_robin(runs, args.repeats, args.warmup, device)
    print(f"{'variant':<14}{'ms/frame':>10}{'fps':>8}{'max rel Δdepth':>16}{'mean rel Δdepth':>17}{'first call s':>14}")
    for name, row in rows.items():
        if name in times:
            ms = times[name]
            print(f"{name:<14}{ms:>10.1f}{1e3 / ms:>8.1f}{row}")
        else:
            print(f"{name:<14}   {row}")
    if "train" in variants:
        train_cfg = net.model_config or cfg
        ips = training_images_per_s(
            train_cfg, args.height, args.width, args.train_batch, args.train_steps, device
        )
        print(
            f"\ntraining: {ips:.2f} images/s (batch {args.train_batch}, fwd + bwd + Adam, "
            f"median of {args.train_steps} steps)"
        )
    print(
        f"\nload average at the end: {', '.join(f'{x:.1f}' for x in os.getloadavg())} "
        f"(above the core count means the timings were contended)"
    )
    return 0 if runs or "train" in variants else 1


if __name__ == "__main__":
    raise SystemExit(main())
