"""Train a monocular config with the depth decoder's sigmoid heads started at ``σ0`` (issue 17).

monodepth2's depth is ``1 / (a σ + b)`` with ``a = 1/min_depth − 1/max_depth``, ``b = 1/max_depth``
(``disp_to_depth``); its heads start near ``σ = 0.5``, i.e. at depth ``≈ 2 · min_depth``, so the
depth floor ``min_depth`` is only a factor ``(b + a/2) / (a + b) ≥ 1/2`` below the initial depth.
The monocular loss is scale-invariant, and from scratch the learned median stays near that
start (0.20-0.22 over the 20-drive recipe's first epochs, with monodepth2's pose output ×0.01):
anything nearer than about half the median depth is pinned at ``min_depth`` (docs/monocular.md,
"Where the error comes from"). This probe shifts every head's bias by ``logit(σ0)`` after the
depth net is built (no random draw: the weights are otherwise the run's own), so the initial
depth is ``1 / (a σ0 + b)``, and runs ``depthstream train`` with the remaining arguments. With
``model.min_depth=0.01 model.max_depth=10`` and ``σ0 = 0.05`` the start is the recipe's
(0.196) and the floor 20× below it; ``σ0 = 0.05`` alone (start 1.96 at the default bounds)
drove every pixel to the floor within one epoch (the pose did not follow the larger scale):

    OMP_NUM_THREADS=1 python benchmarks/monocular_head_init_probe.py --sigmoid-init 0.05 -- \\
        --config configs/monodepth2_recipe_drives20.yaml data.root=data/md2_20 train.seed=0 \\
        model.min_depth=0.01 model.max_depth=10

A checkpoint of this run loads and predicts like any other (the shift is in its weights).
"""

from __future__ import annotations

import argparse
import math
import sys

import torch
from torch import nn


def shift_head_biases(model: nn.Module, sigmoid_init: float) -> int:
    """Add ``logit(sigmoid_init)`` to the bias of every conv of ``model.decoder.heads``
    (the sigmoid heads, all scales); returns how many biases were shifted."""
    if not 0.0 < sigmoid_init < 1.0:
        raise ValueError(f"--sigmoid-init must lie in (0, 1), got {sigmoid_init}.")
    shift = math.log(sigmoid_init / (1.0 - sigmoid_init))
    convs = [m for m in model.decoder.heads.modules() if isinstance(m, nn.Conv2d) and m.bias is not None]
    with torch.no_grad():
        for conv in convs:
            conv.bias.add_(shift)
    return len(convs)


def initial_depth(sigmoid_init: float, min_depth: float, max_depth: float) -> float:
    """The depth ``1 / (a σ0 + b)`` of a head output ``σ0`` (``disp_to_depth``'s mapping)."""
    a, b = 1.0 / min_depth - 1.0 / max_depth, 1.0 / max_depth
    return 1.0 / (a * sigmoid_init + b)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sigmoid-init", type=float, required=True, help="σ0 the heads start at (e.g. 0.05)")
    parser.add_argument("train_args", nargs=argparse.REMAINDER, help="-- then the `depthstream train` arguments")
    args = parser.parse_args(argv)
    import depthstream.models.depth_net as depth_net
    from depthstream.cli import main as cli_main

    build = depth_net.build_depth_net

    def build_shifted(model_cfg):
        model = build(model_cfg)
        n = shift_head_biases(model, args.sigmoid_init)
        d0 = initial_depth(args.sigmoid_init, model_cfg.min_depth, model_cfg.max_depth)
        print(f"shifted {n} head biases: σ0 = {args.sigmoid_init} (initial depth {d0:.3g})", file=sys.stderr)
        return model

    depth_net.build_depth_net = build_shifted  # training.run imports it at call time
    rest = args.train_args[1:] if args.train_args[:1] == ["--"] else args.train_args
    return cli_main(["train", *rest])


if __name__ == "__main__":
    raise SystemExit(main())
