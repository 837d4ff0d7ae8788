"""``model.decoder_args.head_sigmoid_start`` (models/decoders.py): shifting the sigmoid heads'
biases by logit(σ0) starts the depth at 1 / (a σ0 + b) (monodepth2's ``disp_to_depth``), leaves
every other weight as the default draw, and at monodepth2's σ ≈ 0.5 the depth floor is at most a
factor 2 below the initial depth, whatever min_depth and max_depth are."""

from __future__ import annotations

import pytest
import torch

from bench_scripts import REPO
from depthstream.config import load_config
from depthstream.models.decoders import DepthDecoder
from depthstream.models.depth_net import build_depth_net


def initial_depth(sigmoid: float, min_depth: float, max_depth: float) -> float:
    """monodepth2 ``layers.py`` ``disp_to_depth``: depth ``1 / (min_disp + (max_disp - min_disp) σ)``."""
    min_disp, max_disp = 1.0 / max_depth, 1.0 / min_depth
    return 1.0 / (min_disp + (max_disp - min_disp) * sigmoid)


@pytest.mark.parametrize("min_depth, max_depth", [(0.1, 100.0), (0.01, 100.0), (1e-3, 10.0)])
def test_sigmoid_half_puts_the_floor_within_a_factor_two_of_the_initial_depth(min_depth, max_depth):
    assert 0.5 <= min_depth / initial_depth(0.5, min_depth, max_depth) < 0.51
    assert min_depth / initial_depth(0.05, min_depth, max_depth) < 0.06  # σ0 = 0.05: a factor ~20


def test_the_floor_recipe_starts_at_the_depth_of_its_sigmoid_start():
    cfg = load_config(REPO / "configs" / "monodepth2_recipe_floor.yaml")
    assert cfg.model.decoder_args["head_sigmoid_start"] == 0.05
    torch.manual_seed(0)
    model = build_depth_net(cfg.model).eval()
    with torch.no_grad():  # heads with no input term: σ(bias) is exactly the start
        for head in model.decoder.heads.modules():
            if isinstance(head, torch.nn.Conv2d):
                head.weight.zero_()
        out = model(torch.rand(1, 3, cfg.data.height, cfg.data.width))
    logit = torch.logit(torch.tensor(0.05))
    for disp, head in zip(out["disp"], model.decoder.heads, strict=True):
        conv = head[1]  # Conv3x3 = (ReflectionPad2d, Conv2d)
        torch.testing.assert_close(disp, torch.sigmoid(conv.bias).expand_as(disp))
        bound = 1.0 / conv.weight[0].numel() ** 0.5  # torch's default bias draw: U(±1/√fan_in)
        assert (conv.bias - logit).abs().max() <= bound
    expected = initial_depth(0.05, cfg.model.min_depth, cfg.model.max_depth)
    assert 0.19 < expected < 0.2  # the 20-drive recipe's start (σ 0.5 between 0.1 and 100: 0.2)
    torch.testing.assert_close(out["depth"].median(), torch.tensor(expected), rtol=0.1, atol=0)


def test_the_shift_is_logit_of_the_start_and_nothing_else_changes():
    torch.manual_seed(1)
    plain = DepthDecoder([64, 64, 128, 256, 512])
    torch.manual_seed(1)
    shifted = DepthDecoder([64, 64, 128, 256, 512], head_sigmoid_start=0.05)
    logit = torch.logit(torch.tensor(0.05)).item()
    for (name, a), (_, b) in zip(plain.named_parameters(), shifted.named_parameters(), strict=True):
        if name.startswith("heads.") and name.endswith("bias"):
            torch.testing.assert_close(b - a, torch.full_like(a, logit))
        else:
            torch.testing.assert_close(a, b, rtol=0, atol=0)
    with pytest.raises(ValueError, match="head_sigmoid_start"):
        DepthDecoder([64, 64, 128, 256, 512], head_sigmoid_start=1.0)
