"""benchmarks/monocular_head_init_probe.py: shifting the sigmoid heads' biases by logit(σ0) starts
the depth at 1 / (a σ0 + b) (disp_to_depth), and at monodepth2's σ ≈ 0.5 the depth floor is at
most a factor 2 below the initial depth, whatever min_depth and max_depth are."""

from __future__ import annotations

import pytest
import torch

from bench_scripts import REPO, load_benchmark
from depthstream.config import load_config
from depthstream.models.depth_net import build_depth_net

probe = load_benchmark("monocular_head_init_probe.py")


@pytest.mark.parametrize("min_depth, max_depth", [(0.1, 100.0), (0.01, 100.0), (1e-3, 10.0)])
def test_sigmoid_half_puts_the_floor_within_a_factor_two_of_the_initial_depth(min_depth, max_depth):
    start = probe.initial_depth(0.5, min_depth, max_depth)
    assert 0.5 <= min_depth / start < 0.51
    assert min_depth / probe.initial_depth(0.05, min_depth, max_depth) < 0.06  # σ0 = 0.05: a factor ~20


def test_shifted_heads_start_at_the_depth_of_sigmoid_init():
    cfg = load_config(REPO / "configs" / "monodepth2_recipe_drives20.yaml")
    torch.manual_seed(0)
    model = build_depth_net(cfg.model).eval()
    with torch.no_grad():
        for head in model.decoder.heads.modules():
            if isinstance(head, torch.nn.Conv2d):
                head.weight.zero_(), head.bias.zero_()
    assert probe.shift_head_biases(model, 0.05) == cfg.model.num_scales
    with torch.no_grad():
        out = model(torch.rand(1, 3, cfg.data.height, cfg.data.width))
    for disp in out["disp"]:
        torch.testing.assert_close(disp, torch.full_like(disp, 0.05))
    expected = probe.initial_depth(0.05, cfg.model.min_depth, cfg.model.max_depth)
    torch.testing.assert_close(out["depth"], torch.full_like(out["depth"], expected), rtol=1e-5, atol=0)
    with pytest.raises(ValueError, match="sigmoid-init"):
        probe.shift_head_biases(model, 1.0)
