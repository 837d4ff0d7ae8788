"""ResNet-50 encoders of the atrous paper: output stride, Godard et al.'s variant, block rates, ASPP after block 1.

Structure and shape checks build the networks on the meta device (exact shapes, no
arithmetic), which keeps these ResNet-50 tests fast on two CPU cores.
"""

import pytest
import torch
import torchvision
from torch import nn

from depthstream.models.bottlenecks.aspp import ASPP
from depthstream.models.registry import BOTTLENECKS, DECODERS, ENCODERS, lookup
from depthstream.models.stereo_encoders import GodardBottleneck, godard_resnet50, resnet50_os

H, W = 64, 128
# module docstring's table: strides and channels of the five levels at each output stride
# output stride 64 is monodepth's six-level pyramid (skips at strides 2, 4, 8, 16, 32)
STRIDES = {
    64: [2, 4, 8, 16, 32, 64],
    32: [2, 4, 8, 16, 32],
    16: [2, 4, 8, 16, 16],
    8: [2, 4, 8, 8, 8],
}
CHANNELS = {64: [64, 64, 256, 512, 1024, 2048], 32: [64, 256, 512, 1024, 2048]}
BUILDERS = {"resnet50_os": resnet50_os, "godard_resnet50": godard_resnet50}




def meta_encoder(name: str, **kwargs) -> nn.Module:
    with torch.device("meta"):
        return lookup(ENCODERS, "encoder", name)(**kwargs)


def n_params(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def stage_convs(stage: nn.Module) -> list[nn.Conv2d]:
    return [m for m in stage.modules() if isinstance(m, nn.Conv2d)]


@pytest.mark.parametrize("name", sorted(BUILDERS))
@pytest.mark.parametrize("output_stride", [8, 16, 32, 64])
def test_output_stride_gives_the_feature_sizes(name, output_stride):
    enc = meta_encoder(name, output_stride=output_stride)
    feats = enc(torch.empty(1, 3, H, W, device="meta"))
    channels = CHANNELS[64] if output_stride == 64 else CHANNELS[32]
    assert enc.strides == STRIDES[output_stride] and enc.num_ch_enc == channels
    assert [tuple(f.shape) for f in feats] == [
        (1, c, H // s, W // s) for c, s in zip(channels, STRIDES[output_stride], strict=True)
    ]
    assert feats[-1].shape[-2:] == (H // output_stride, W // output_stride)  # 8x16, 4x8, 2x4, 1x2


def test_godard_resnet50_has_no_batch_norm_and_uses_elu():
    enc = meta_encoder("godard_resnet50")
    assert not any(isinstance(m, nn.modules.batchnorm._BatchNorm) for m in enc.modules())
    assert any(isinstance(m, nn.ELU) for m in enc.modules()) and not any(
        isinstance(m, nn.ReLU) for m in enc.modules()
    )
    assert all(m.bias is not None for m in enc.modules() if isinstance(m, nn.Conv2d))
    # contrast: torchvision's ResNet-50 normalises every convolution
    assert any(isinstance(m, nn.BatchNorm2d) for m in meta_encoder("resnet50_os").modules())


def test_godard_stride_sits_on_the_3x3_conv_of_each_blocks_last_unit():
    enc = meta_encoder("godard_resnet50", output_stride=64)
    for stage in (enc.layer1, enc.layer2, enc.layer3, enc.layer4):
        last = stage[-1]
        assert last.conv2.kernel_size == (3, 3) and last.conv2.stride == (2, 2)
        assert last.shortcut.stride == (2, 2)  # the projection follows the stride
        assert last.conv1.stride == (1, 1) and last.conv3.stride == (1, 1)
        strided = [c for c in stage_convs(stage) if c.stride != (1, 1)]
        assert strided == [last.conv2, last.shortcut]
    assert enc.conv1.stride == (2, 2)
    # torchvision strides the 3x3 conv of the *first* unit instead
    tv = meta_encoder("resnet50_os")
    assert tv.layer2[0].conv2.stride == (2, 2) and all(
        c.stride == (1, 1) for c in stage_convs(tv.layer2[1:])
    )
    # at output stride 32 the paper's code removes block 1's stride (strides 1, 2, 2, 2)
    os32 = meta_encoder("godard_resnet50", output_stride=32)
    assert all(c.stride == (1, 1) for c in stage_convs(os32.layer1))
    assert os32.layer2[-1].conv2.stride == (2, 2)


def test_godard_unit_is_monodepths_resconv():
    x = torch.randn(2, 8, 5, 5)
    # monodepth's do_proj (channels != num_layers) holds for every unit: a projection everywhere
    unit = GodardBottleneck(8, 2)
    assert unit.shortcut is not None and unit.shortcut.kernel_size == (1, 1)
    with torch.no_grad():
        for conv in (unit.conv3, unit.shortcut):
            conv.bias.zero_()
        unit.conv3.weight.zero_()
        unit.shortcut.weight.copy_(torch.eye(8).view(8, 8, 1, 1))
    torch.testing.assert_close(unit(x), nn.functional.elu(x))  # ELU(residual 0 + shortcut x)
    # identity shortcuts where shapes allow: zero residual branch gives ELU(x)
    unit = GodardBottleneck(8, 2, always_project=False)  # 8 = 4 * 2 channels, stride 1
    assert unit.shortcut is None
    with torch.no_grad():
        unit.conv3.weight.zero_()
        unit.conv3.bias.zero_()
    torch.testing.assert_close(unit(x), nn.functional.elu(x))
    assert GodardBottleneck(4, 2, always_project=False).shortcut is not None  # channels change
    strided = GodardBottleneck(8, 2, stride=2, always_project=False)
    assert strided.shortcut.stride == (2, 2) and strided(x).shape == (2, 8, 3, 3)


def test_godard_parameters_do_not_depend_on_the_output_stride():
    # Table D.1: 58.4 M parameters at output stride 8, 16, 32 and 64 (every unit projects)
    counts = {
        os_: n_params(meta_encoder("godard_resnet50", output_stride=os_)) for os_ in (8, 16, 32, 64)
    }
    assert len(set(counts.values())) == 1
    enc = meta_encoder("godard_resnet50")
    assert all(
        unit.shortcut is not None
        for stage in (enc.layer1, enc.layer2, enc.layer3, enc.layer4)
        for unit in stage
    )
    # the projections monodepth adds over identity shortcuts: 1, 2, 4 and 1 units of the four blocks
    lean = n_params(meta_encoder("godard_resnet50", always_project=False))
    extra = sum(n * (c * c + c) for n, c in ((1, 256), (2, 512), (4, 1024), (1, 2048)))
    assert counts[64] - lean == extra == 8_985_856


@pytest.mark.parametrize(
    "modules, millions",
    [(1, 44.1), (2, 48.9), (3, 53.6), (4, 58.4), (5, 63.3), (6, 68.0), (7, 72.8)],
)
def test_parameter_counts_reproduce_table_d3(modules, millions):
    # godard_resnet50 (OS 32) + ASPP with `modules` rate-1 modules + the unet decoder with left
    # and right disparity heads; the paper prints the counts to 0.1 M (some rounded, some cut)
    with torch.device("meta"):
        enc = lookup(ENCODERS, "encoder", "godard_resnet50")(output_stride=32)
        aspp = lookup(BOTTLENECKS, "bottleneck", "aspp")(
            in_channels=enc.num_ch_enc, rates=[1] * modules
        )
        dec = lookup(DECODERS, "decoder", "unet")(
            in_channels=aspp.out_channels, num_output_channels=2
        )
    total = (n_params(enc) + n_params(aspp) + n_params(dec)) / 1e6
    assert abs(total - millions) < 0.1


def test_parameter_count_reproduces_table_d4():
    # ASPP after block 1 (any rates: atrous rates add no parameters) on the model of Table D.3 row 4
    with torch.device("meta"):
        enc = lookup(ENCODERS, "encoder", "godard_resnet50")(
            output_stride=32, aspp_after="block1", aspp_args={"rates": [1, 6, 12, 18]}
        )
        aspp = lookup(BOTTLENECKS, "bottleneck", "aspp")(
            in_channels=enc.num_ch_enc, rates=[1, 1, 1, 1]
        )
        dec = lookup(DECODERS, "decoder", "unet")(
            in_channels=aspp.out_channels, num_output_channels=2
        )
    assert abs((n_params(enc) + n_params(aspp) + n_params(dec)) / 1e6 - 60.7) < 0.1


def test_godard_max_pool_zero_pads_like_monodepth():
    pool = meta_encoder("godard_resnet50").maxpool.to_empty(device="cpu")  # parameter-free
    x = -torch.ones(1, 1, 4, 4)  # all negative (ELU range): the padded zeros win at the border
    # windows touching the padding see its zeros; PyTorch's own (-inf) padding gives -1 everywhere
    assert torch.equal(pool(x), torch.tensor([[[[0.0, 0.0], [0.0, -1.0]]]]))
    assert torch.equal(nn.MaxPool2d(3, 2, 1)(x), -torch.ones(1, 1, 2, 2))
    x = torch.arange(16.0).view(1, 1, 4, 4)
    assert torch.equal(pool(x), torch.tensor([[[[5.0, 7.0], [13.0, 15.0]]]]))


def test_block_rates_dilate_the_main_convolution_without_parameters():
    base = meta_encoder("godard_resnet50", output_stride=16)
    rated = meta_encoder("godard_resnet50", output_stride=16, block_rates=[1, 2, 1, 2])
    assert n_params(base) == n_params(rated)
    assert rated.layer2[-1].conv2.dilation == (2, 2) and rated.layer2[-1].conv2.padding == (2, 2)
    assert rated.layer4[-1].conv2.dilation == (2, 2)
    dilated = [c for c in stage_convs(rated) if c.dilation != (1, 1)]
    assert dilated == [rated.layer2[-1].conv2, rated.layer4[-1].conv2]
    feats = rated(torch.empty(1, 3, H, W, device="meta"))
    assert [f.shape for f in feats] == [
        f.shape for f in base(torch.empty(1, 3, H, W, device="meta"))
    ]
    # torchvision: the strided (first) unit's 3x3 conv, on top of the output-stride dilation
    tv = meta_encoder("resnet50_os", output_stride=16, block_rates=[1, 2, 1, 2])
    assert n_params(tv) == n_params(meta_encoder("resnet50_os", output_stride=16))
    assert tv.layer2[0].conv2.dilation == (2, 2) and tv.layer2[1].conv2.dilation == (1, 1)
    assert tv.layer4[0].conv2.dilation == (2, 2)  # 1 (torchvision keeps it) x rate 2
    assert tv.layer4[1].conv2.dilation == (2, 2)  # torchvision's replace_stride_with_dilation


def test_godard_dilate_option_replaces_removed_strides_by_dilation():
    enc = meta_encoder("godard_resnet50", output_stride=32, dilate=True)  # block 1 stride removed
    assert all(c.dilation == (1, 1) for c in stage_convs(enc.layer1))
    for stage in (enc.layer2, enc.layer3, enc.layer4):
        assert {c.dilation for c in stage_convs(stage) if c.kernel_size == (3, 3)} == {(2, 2)}
    plain = meta_encoder("godard_resnet50", output_stride=32)
    assert all(c.dilation == (1, 1) for c in stage_convs(plain))


@pytest.mark.parametrize("name", sorted(BUILDERS))
def test_aspp_after_block1_feeds_block2_and_keeps_the_skip(name):
    enc = meta_encoder(
        name, output_stride=32, aspp_after="block1", aspp_args={"rates": [1, 6, 12, 18]}
    )
    assert isinstance(enc.aspp, ASPP) and enc.aspp.in_channels == enc.aspp.out_channels == 256
    assert n_params(enc) - n_params(meta_encoder(name, output_stride=32)) == n_params(enc.aspp)
    seen = {}
    enc.layer1.register_forward_hook(lambda m, i, o: seen.__setitem__("layer1", o))
    enc.aspp.register_forward_hook(lambda m, i, o: seen.__setitem__("aspp", o))
    enc.layer2.register_forward_pre_hook(lambda m, i: seen.__setitem__("layer2_in", i[0]))
    feats = enc(torch.empty(1, 3, H, W, device="meta"))
    assert seen["layer2_in"] is seen["aspp"]  # blocks 2-4 run on the ASPP output
    assert feats[1] is seen["layer1"]  # the skip is block 1's own output
    assert [f.shape[-2:] for f in feats][-1] == (H // 32, W // 32)


def test_resnet50_os_loads_torchvision_weights_at_every_output_stride():
    with torch.device("meta"):
        reference = {
            k: v.shape
            for k, v in torchvision.models.resnet50().state_dict().items()
            if not k.startswith("fc.")
        }
    for output_stride in (8, 16, 32, 64):
        enc = meta_encoder("resnet50_os", output_stride=output_stride)
        own = {k: v.shape for k, v in enc.state_dict().items()}
        assert own == reference  # same names and shapes: a torchvision state-dict file loads


def test_missing_and_refused_weights_are_clear():
    with pytest.raises(FileNotFoundError, match="no_such_weights.pth"):
        meta_encoder("resnet50_os", pretrained="/tmp/no_such_weights.pth")
    with pytest.raises(ValueError, match="godard_resnet50 has no pretrained weights"):
        godard_resnet50(pretrained="imagenet")


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"output_stride": 4}, "output_stride"),
        ({"block_rates": [1, 2]}, "block_rates"),
        ({"aspp_after": "block2"}, "aspp_after"),
        ({"aspp_args": {"rates": [1]}}, "aspp_after is 'none'"),
        ({"aspp_after": "block1", "aspp_args": {"out_channels": 128}}, "256 channels"),
    ],
)
@pytest.mark.parametrize("name", sorted(BUILDERS))
def test_bad_arguments_are_named(name, kwargs, match):
    with pytest.raises(ValueError, match=match):
        meta_encoder(name, **kwargs)


def test_real_forward_is_finite():
    enc = godard_resnet50(output_stride=64)
    with torch.no_grad():
        feats = enc(torch.rand(1, 3, H, W))
    assert all(torch.isfinite(f).all() for f in feats)
    assert feats[0].min() >= -1.0  # ELU output
