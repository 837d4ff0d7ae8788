"""ASPP block and bottleneck (atrous paper, sections 3.2 and 3.4, Tables D.2-D.3)."""

import pytest
import torch
from torch import nn

from depthstream.models.bottlenecks.aspp import ASPP, ASPPBottleneck
from depthstream.models.registry import BOTTLENECKS, lookup


def n_params(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


@pytest.mark.parametrize("use_bn", [True, False])
@pytest.mark.parametrize("image_pooling", [True, False])
def test_each_added_module_adds_exactly_one_3x3_conv(use_bn, image_pooling):
    c_in, c = 8, 4
    counts = [
        n_params(ASPP(c_in, [1] * n, out_channels=c, use_bn=use_bn, image_pooling=image_pooling))
        for n in range(1, 6)
    ]
    # one 3x3 conv C_in -> C, its BN (gamma, beta) or its bias, and C more inputs to the 1x1 projection
    per_module = c_in * c * 9 + (2 * c if use_bn else c) + c * c
    assert [b - a for a, b in zip(counts, counts[1:], strict=False)] == [per_module] * 4
    # the smallest block, hand-counted: 1x1 module, [pooling 1x1 (bias, never BN)], projection
    norm = 2 * c if use_bn else c  # BN affine or conv bias, per conv
    maps = 2 if image_pooling else 1
    expected = (c_in * c + norm) + (c_in * c + c if image_pooling else 0) + (maps * c * c + norm)
    assert counts[0] == expected


def test_paper_widths_give_tables_4_8_million_per_module():
    # Table D.3: "The number of parameters increases by about 4.8 million for each additional convolution."
    with torch.device("meta"):
        small = n_params(ASPP(2048, [1, 1, 1], out_channels=256))
        large = n_params(ASPP(2048, [1, 1, 1, 1], out_channels=256))
    assert large - small == 2048 * 256 * 9 + 2 * 256 + 256 * 256 == 4_784_640


def test_atrous_module_samples_the_input_at_its_rate():
    # eq. 2: g(i) = sum_k x(i + r k) w(k): an impulse spreads to a 3x3 grid with spacing r
    rate = 3
    aspp = ASPP(1, [1, rate], out_channels=1, use_bn=False, image_pooling=False)
    conv = aspp.branches[1][0]
    assert (
        conv.dilation == (rate, rate)
        and conv.padding == (rate, rate)
        and conv.kernel_size == (3, 3)
    )
    with torch.no_grad():
        conv.weight.fill_(1.0)
        conv.bias.zero_()
    x = torch.zeros(1, 1, 15, 15)
    x[0, 0, 7, 7] = 1.0
    out = aspp.branches[1](x)[0, 0]
    nonzero = {tuple(p) for p in (out > 0).nonzero().tolist()}
    assert nonzero == {(7 + dy, 7 + dx) for dy in (-rate, 0, rate) for dx in (-rate, 0, rate)}
    assert aspp.branches[0][0].kernel_size == (1, 1)  # the first module is the 1x1 convolution


def test_image_pooling_branch_sees_only_the_spatial_mean():
    aspp = ASPP(3, [1, 2], out_channels=5).eval()
    x = torch.rand(2, 3, 6, 10)
    shuffled = x.flatten(2)[..., torch.randperm(60)].view_as(x)  # same mean, other layout
    pooled = aspp.pooling(x)
    assert pooled.shape == (2, 5, 1, 1)
    torch.testing.assert_close(pooled, aspp.pooling(shuffled))
    # and it enters the projection as a spatially constant map: a spatially constant input
    # gives a spatially constant output everywhere away from the 3x3 zero padding
    const = torch.rand(1, 3, 1, 1).expand(1, 3, 8, 8).contiguous()
    out = aspp(const)
    torch.testing.assert_close(out[..., 2:-2, 2:-2], out[..., 2:3, 2:3].expand(-1, -1, 4, 4))


def test_output_keeps_the_input_size_for_large_rates():
    aspp = ASPP(16, [1, 6, 12, 18], out_channels=8).eval()
    out = aspp(torch.rand(2, 16, 4, 8))
    assert out.shape == (2, 8, 4, 8)
    assert len(aspp.branches) == 4 and [b[0].dilation[0] for b in aspp.branches[1:]] == [6, 12, 18]


def test_batch_norm_option():
    with_bn, without = (
        ASPP(4, [1, 2], out_channels=4),
        ASPP(4, [1, 2], out_channels=4, use_bn=False, activation="elu"),
    )
    convs_bn = [m for m in with_bn.modules() if isinstance(m, nn.Conv2d)]
    convs = [m for m in without.modules() if isinstance(m, nn.Conv2d)]
    # 1x1, 3x3 and projection normalised; the pooling branch's conv has a bias instead
    assert sum(isinstance(m, nn.BatchNorm2d) for m in with_bn.modules()) == len(convs_bn) - 1 == 3
    assert [c.bias is None for c in convs_bn] == [True, True, False, True]
    with_bn.train()(torch.rand(1, 4, 3, 3))  # a training batch of one works
    assert not any(isinstance(m, nn.BatchNorm2d) for m in without.modules())
    assert all(c.bias is not None for c in convs)
    assert any(isinstance(m, nn.ELU) for m in without.modules()) and not any(
        isinstance(m, nn.ReLU) for m in without.modules()
    )


def test_bottleneck_replaces_only_its_level():
    builder = lookup(BOTTLENECKS, "bottleneck", "aspp")
    block = builder(in_channels=[4, 8, 16], rates=[1, 2], out_channels=6)
    assert isinstance(block, ASPPBottleneck) and block.stateful is False
    assert block.out_channels == [4, 8, 6]
    feats = [torch.rand(2, 4, 16, 16), torch.rand(2, 8, 8, 8), torch.rand(2, 16, 4, 4)]
    out, state = block.eval()(feats)
    assert state is None
    assert out[0] is feats[0] and out[1] is feats[1]
    torch.testing.assert_close(out[2], block.aspp(feats[2]))
    mid = builder(in_channels=[4, 8, 16], level=1, out_channels=3)
    assert mid.out_channels == [4, 3, 16]
    out, _ = mid.eval()(feats)
    assert out[1].shape == (2, 3, 8, 8) and out[2] is feats[2]


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"rates": []}, "at least one"),
        ({"rates": [2, 1]}, "first ASPP module"),
        ({"rates": [1, 0]}, "positive"),
        ({"activation": "tanh"}, "activation"),
    ],
)
def test_bad_arguments_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ASPP(4, **kwargs)


def test_bad_level_is_named():
    with pytest.raises(ValueError, match="level 5"):
        ASPPBottleneck([4, 8], level=5)
