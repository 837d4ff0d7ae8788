"""Encoders, decoder and DepthNet: pyramid geometry, weight loading, depth mapping, checkpoints."""

from __future__ import annotations

import dataclasses
import urllib.request

import pytest
import torch
import torch.nn.functional as F
import torchvision

from depthstream.config import ConfigError, ModelConfig
from depthstream.geometry.depth import disp_to_depth
from depthstream.models import (
    DepthDecoder,
    DepthNet,
    ResnetEncoder,
    build_depth_net,
    cast_weights_for_autocast,
    imagenet_weights_path,
    optimize_for_inference,
)

H, W = 64, 96


@pytest.fixture(autouse=True)
def _seed_and_one_thread():
    """Seeded, one intra-op thread (the 2 shared cores are oversubscribed; spinning threads crawl)."""
    torch.manual_seed(0)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture
def resnet18_file(tmp_path):
    """A randomly initialised torchvision resnet18 state dict saved with torch.save."""
    torch.manual_seed(123)
    state = torchvision.models.resnet18(weights=None).state_dict()
    path = tmp_path / "resnet18_random.pth"
    torch.save(state, path)
    return path, state


# --------------------------------------------------------------------------- disp_to_depth


def test_disp_to_depth_bounds_and_monotone():
    sigma = torch.linspace(0, 1, 101, dtype=torch.float64)
    scaled, depth = disp_to_depth(sigma, 0.1, 100.0)
    assert depth[0].item() == pytest.approx(100.0)
    assert depth[-1].item() == pytest.approx(0.1)
    assert torch.all(depth[1:] < depth[:-1])  # strictly decreasing in sigma
    assert torch.allclose(scaled * depth, torch.ones_like(depth))
    # a = 1/min - 1/max, b = 1/max
    assert scaled[50].item() == pytest.approx((1 / 0.1 - 1 / 100) * 0.5 + 1 / 100)
    with pytest.raises(ValueError, match="min_depth"):
        disp_to_depth(sigma, 1.0, 0.5)


# --------------------------------------------------------------------------- encoders


@pytest.mark.parametrize(
    "layers, channels",
    [(18, [64, 64, 128, 256, 512]), (50, [64, 256, 512, 1024, 2048])],
)
def test_encoder_pyramid_strides_and_channels(layers, channels):
    enc = ResnetEncoder(layers).eval()
    assert enc.num_ch_enc == channels
    with torch.no_grad():
        feats = enc(torch.rand(1, 3, H, W))
    assert len(feats) == 5
    for f, c, s in zip(feats, channels, (2, 4, 8, 16, 32), strict=True):
        assert f.shape == (1, c, H // s, W // s)
    assert not any(name.startswith("fc") for name, _ in enc.named_parameters())


@pytest.mark.parametrize("os_, strides", [(16, (2, 4, 8, 16, 16)), (8, (2, 4, 8, 8, 8))])
def test_resnet50_output_stride(os_, strides):
    enc = ResnetEncoder(50, output_stride=os_).eval()
    assert enc.strides == list(strides)
    with torch.no_grad():
        feats = enc(torch.rand(1, 3, H, W))
    assert [f.shape[-2:] for f in feats] == [torch.Size((H // s, W // s)) for s in strides]
    # the decoder follows the dilated pyramid and still gives H / 2^s at every scale
    dec = DepthDecoder(enc.num_ch_enc, num_scales=4).eval()
    with torch.no_grad():
        outs = dec(feats)
    assert outs[0].shape[-2:] == (H, W)
    assert outs[1].shape[-2:] == (H // 2, W // 2)


def test_output_stride_needs_resnet50():
    with pytest.raises(ValueError, match="resnet18.*output_stride 32"):
        ResnetEncoder(18, output_stride=16)


def test_encoder_normalises_with_imagenet_statistics():
    enc = ResnetEncoder(18).eval()
    ref = torchvision.models.resnet18(weights=None).eval()
    ref.load_state_dict(
        {**enc.state_dict(), **{k: v for k, v in ref.state_dict().items() if k.startswith("fc")}}
    )
    x = torch.rand(1, 3, H, W)
    normed = torchvision.transforms.functional.normalize(
        x, [0.485, 0.456, 0.406], [0.229, 0.224, 0.225]
    )
    with torch.no_grad():
        expected = ref.layer4(
            ref.layer3(ref.layer2(ref.layer1(ref.maxpool(ref.relu(ref.bn1(ref.conv1(normed)))))))
        )
        assert torch.allclose(enc(x)[-1], expected, atol=1e-5)


def test_local_weights_file_loads_exactly(resnet18_file):
    path, state = resnet18_file
    enc = ResnetEncoder(18, pretrained=str(path))
    own = enc.state_dict()
    for key, value in state.items():
        if key.startswith("fc."):
            continue
        assert torch.equal(own[key], value), key


def test_multi_image_first_conv_is_repeated_and_divided(resnet18_file):
    path, state = resnet18_file
    single = ResnetEncoder(18, pretrained=str(path)).eval()
    double = ResnetEncoder(18, pretrained=str(path), num_input_images=2).eval()
    w = state["conv1.weight"]
    assert double.conv1.weight.shape == (64, 6, 7, 7)
    assert torch.allclose(double.conv1.weight, torch.cat([w, w], 1) / 2)
    assert torch.equal(double.layer3[0].conv1.weight, state["layer3.0.conv1.weight"])
    # two copies of one frame give the single-frame features
    x = torch.rand(1, 3, H, W)
    with torch.no_grad():
        # fp32 summation over 6 channels of w/2 instead of 3 of w: ~1e-6 of the activations' scale
        # (up to ~25 here; 1.9e-5 measured on an AVX2 EPYC)
        double_out, single_out = double(torch.cat([x, x], 1))[-1], single(x)[-1]
        atol = 1e-5 * single_out.abs().max().item()
        torch.testing.assert_close(double_out, single_out, rtol=1e-5, atol=atol)


def test_weights_file_errors_name_the_file(tmp_path):
    missing = tmp_path / "nope.pth"
    with pytest.raises(FileNotFoundError, match="nope.pth"):
        ResnetEncoder(18, pretrained=str(missing))
    wrong = tmp_path / "resnet50.pth"
    torch.save(torchvision.models.resnet50(weights=None).state_dict(), wrong)
    with pytest.raises(ValueError, match=r"resnet50\.pth.*does not match resnet18"):
        ResnetEncoder(18, pretrained=str(wrong))
    garbage = tmp_path / "garbage.pth"
    garbage.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="garbage.pth"):
        ResnetEncoder(18, pretrained=str(garbage))


def test_imagenet_without_cache_raises_and_never_downloads(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch_home"))

    def no_download(*args, **kwargs):
        raise AssertionError("tried to download")

    monkeypatch.setattr(torch.hub, "load_state_dict_from_url", no_download)
    monkeypatch.setattr(torch.hub, "download_url_to_file", no_download)
    monkeypatch.setattr(urllib.request, "urlopen", no_download)
    expected = tmp_path / "torch_home" / "hub" / "checkpoints" / "resnet18-f37072fd.pth"
    assert imagenet_weights_path(18) == expected
    with pytest.raises(FileNotFoundError) as info:
        ResnetEncoder(18, pretrained="imagenet")
    assert str(expected) in str(info.value) and "nothing is downloaded" in str(info.value)
    with pytest.raises(FileNotFoundError):
        build_depth_net(ModelConfig(pretrained="imagenet"))


def test_imagenet_from_cache_loads_the_cached_file(tmp_path, monkeypatch, resnet18_file):
    _, state = resnet18_file
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "th"))
    cached = imagenet_weights_path(18)
    cached.parent.mkdir(parents=True)
    torch.save(state, cached)
    enc = ResnetEncoder(18, pretrained="imagenet")
    assert torch.equal(enc.layer2[1].bn2.running_var, state["layer2.1.bn2.running_var"])


# --------------------------------------------------------------------------- decoder


def _monodepth2_forward(dec: DepthDecoder, feats: list[torch.Tensor]) -> list[torch.Tensor]:
    """monodepth2's DepthDecoder.forward with fixed ×2 upsampling, on ``dec``'s weights."""
    outs = {}
    x = feats[-1]
    for i in range(4, -1, -1):
        x = dec.upconv0[i](x)
        x = [F.interpolate(x, scale_factor=2, mode="nearest")]
        if i > 0:
            x += [feats[i - 1]]
        x = dec.upconv1[i](torch.cat(x, 1))
        if i < dec.num_scales:
            outs[i] = torch.sigmoid(dec.heads[i](x))
    return [outs[s] for s in range(dec.num_scales)]


@pytest.mark.parametrize("num_scales, out_ch, mode", [(4, 1, "nearest"), (5, 2, "bilinear")])
def test_decoder_scales_and_range(num_scales, out_ch, mode):
    enc = ResnetEncoder(18).eval()
    dec = DepthDecoder(
        enc.num_ch_enc, num_scales=num_scales, num_output_channels=out_ch, upsample_mode=mode
    )
    with torch.no_grad():
        outs = dec(enc(torch.rand(2, 3, H, W)))
    assert len(outs) == num_scales
    for s, o in enumerate(outs):
        assert o.shape == (2, out_ch, H // 2**s, W // 2**s)
        assert torch.all(o > 0) and torch.all(o < 1)


def test_decoder_matches_monodepth2_and_parameter_count():
    enc = ResnetEncoder(18).eval()
    dec = DepthDecoder(enc.num_ch_enc).eval()
    # monodepth2's ResNet-18 depth decoder has 3,152,724 parameters; encoder without fc 11,176,512
    assert sum(p.numel() for p in dec.parameters()) == 3_152_724
    assert sum(p.numel() for p in enc.parameters()) == 11_176_512
    with torch.no_grad():
        feats = enc(torch.rand(1, 3, H, W))
        for a, b in zip(dec(feats), _monodepth2_forward(dec, feats), strict=True):
            assert torch.equal(a, b)


def test_decoder_head_is_a_sigmoid_of_its_bias():
    dec = DepthDecoder([64, 64, 128, 256, 512], num_scales=2)
    with torch.no_grad():
        for p in dec.parameters():
            p.zero_()
        dec.heads[0][1].bias.fill_(-2.0)
    feats = [
        torch.rand(1, c, H // s, W // s)
        for c, s in zip([64, 64, 128, 256, 512], (2, 4, 8, 16, 32), strict=True)
    ]
    out = dec(feats)[0]
    assert torch.allclose(out, torch.sigmoid(torch.tensor(-2.0)).expand_as(out))


def test_six_level_decoder_is_monodepths_output_stride_64_decoder():
    """A six-level pyramid (monodepth's ResNet-50 at output stride 64) gets a sixth level;
    five widths extend by half the finest, and the outputs stay at H / 2^s."""
    pyramid = [64, 64, 256, 512, 1024, 2048]
    dec = DepthDecoder(pyramid, num_scales=4, channels=[32, 64, 128, 256, 512]).eval()
    assert dec.channels == [16, 32, 64, 128, 256, 512]
    assert len(dec.upconv0) == len(dec.upconv1) == 6
    # monodepth's six levels: upconv_l (3x3, in -> c_l) and iconv_l (3x3, c_l + skip -> c_l)
    widths, skips = [16, 32, 64, 128, 256, 512], [0, *pyramid[:-1]]
    inputs = [*widths[1:], pyramid[-1]]
    expected = sum(
        (9 * c_in * c + c) + (9 * (c + skip) * c + c)
        for c_in, c, skip in zip(inputs, widths, skips, strict=True)
    ) + sum(9 * c * 1 + 1 for c in widths[:4])
    assert sum(p.numel() for p in dec.parameters()) == expected
    h, w = 128, 256  # the stride-64 level is 2x4 (reflection padding needs 2 pixels)
    feats = [
        torch.rand(1, c, h // s, w // s)
        for c, s in zip(pyramid, (2, 4, 8, 16, 32, 64), strict=True)
    ]
    with torch.no_grad():
        outs = dec(feats)
    assert [tuple(o.shape) for o in outs] == [(1, 1, h // 2**s, w // 2**s) for s in range(4)]
    with pytest.raises(ValueError, match="one width per encoder level"):
        DepthDecoder(pyramid, channels=[64, 128, 256, 512])
    with pytest.raises(ValueError, match="6 feature levels"):
        dec(feats[1:])


# --------------------------------------------------------------------------- DepthNet


def test_depth_net_forward_and_depth_mapping():
    net = build_depth_net(ModelConfig(min_depth=0.5, max_depth=50.0)).eval()
    with torch.no_grad():
        out = net(torch.rand(2, 3, H, W))
    assert out["state"] is None and not net.stateful
    assert len(out["disp"]) == 4
    assert out["depth"].shape == (2, 1, H, W)
    assert torch.allclose(out["depth"], disp_to_depth(out["disp"][0], 0.5, 50.0)[1])
    assert torch.all(out["depth"] >= 0.5) and torch.all(out["depth"] <= 50.0)


def test_depth_net_passes_state_through_bottleneck():
    class Counter(torch.nn.Module):
        stateful = True

        def __init__(self, in_channels):
            super().__init__()
            self.out_channels = in_channels

        def forward(self, features, state=None):
            return features, (0 if state is None else state) + 1

    enc = ResnetEncoder(18)
    net = DepthNet(enc, Counter(enc.num_ch_enc), DepthDecoder(enc.num_ch_enc)).eval()
    with torch.no_grad():
        s1 = net(torch.rand(1, 3, H, W))["state"]
        s2 = net(torch.rand(1, 3, H, W), state=s1)["state"]
    assert (s1, s2) == (1, 2) and net.stateful


def test_build_depth_net_config_errors():
    with pytest.raises(ConfigError, match="model.encoder.*resnet99"):
        build_depth_net(ModelConfig(encoder="resnet99"))
    with pytest.raises(ConfigError, match="model.decoder_args"):
        build_depth_net(ModelConfig(decoder_args={"bogus": 1}))
    with pytest.raises(ConfigError, match="model.decoder_args.*upsample_mode"):
        build_depth_net(ModelConfig(decoder_args={"upsample_mode": "cubic"}))


def test_checkpoint_round_trip_is_bit_identical(tmp_path, resnet18_file):
    weights, _ = resnet18_file
    cfg = ModelConfig(
        pretrained=str(weights), decoder_args={"num_output_channels": 2}, num_scales=3
    )
    net = build_depth_net(cfg)
    # move BN statistics away from their defaults so the round trip has something to carry
    net.train()
    with torch.no_grad():
        net(torch.rand(2, 3, H, W))
    net.eval()
    payload = net.checkpoint_payload()
    assert payload["model_config"] == dataclasses.asdict(cfg)
    path = tmp_path / "ckpt.pt"
    torch.save({**payload, "epoch": 3}, path)
    weights.unlink()  # the checkpoint holds every weight; the pretrained file is not needed
    loaded = DepthNet.from_checkpoint(path).eval()
    assert loaded.model_config == cfg
    x = torch.rand(1, 3, H, W)
    with torch.no_grad():
        a, b = net(x), loaded(x)
    assert torch.equal(a["depth"], b["depth"])
    assert all(torch.equal(p, q) for p, q in zip(a["disp"], b["disp"], strict=True))
    assert a["disp"][0].shape[1] == 2 and len(a["disp"]) == 3
    # an already loaded payload (what the predictor and the trainer's resume read) rebuilds too
    from_memory = DepthNet.from_payload(torch.load(path, weights_only=True)).eval()
    with torch.no_grad():
        assert torch.equal(from_memory(x)["depth"], a["depth"])


def test_from_checkpoint_errors_name_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing.pt"):
        DepthNet.from_checkpoint(tmp_path / "missing.pt")
    bad = tmp_path / "bad.pt"
    torch.save({"model": {}}, bad)
    with pytest.raises(ValueError, match="bad.pt"):
        DepthNet.from_checkpoint(bad)
    mismatched = tmp_path / "mismatched.pt"
    payload = build_depth_net(ModelConfig()).checkpoint_payload()
    payload["model_config"]["encoder"] = "resnet34"
    torch.save(payload, mismatched)
    with pytest.raises(ValueError, match="mismatched.pt"):
        DepthNet.from_checkpoint(mismatched)


def test_heads_stay_fp32_under_bf16_autocast():
    net = build_depth_net(ModelConfig()).eval()
    with torch.no_grad():
        net.decoder.heads[0][1].bias.add_(-5.0)  # logits near -5: road depths (~12 m), not 0.2 m
        x = torch.rand(1, 3, H, W)
        ref = net(x)["depth"]
        with torch.autocast("cpu", dtype=torch.bfloat16):
            out = net(x)
    assert (
        all(d.dtype == torch.float32 for d in out["disp"]) and out["depth"].dtype == torch.float32
    )
    # bf16-rounded logits would move depth by ~1 % on average here; fp32 heads keep it ~0.015 %
    assert ((out["depth"] - ref).abs() / ref).mean().item() < 2e-3


def test_optimize_for_inference_keeps_depth():
    net = build_depth_net(ModelConfig()).eval()
    with torch.no_grad():
        net.decoder.heads[0][1].bias.add_(-5.0)
    x = torch.rand(1, 3, H, W)
    with torch.no_grad():
        ref = net(x)["depth"]
    fast = optimize_for_inference(net, mode="auto")
    assert fast.mode in ("bf16", "fp32")  # CPU: bf16 only where the CPU has native bf16
    got = fast(x)
    assert got["depth"].dtype == torch.float32 and got["state"] is None
    # the accuracy bound every variant must keep: abs_rel changes by well under 1 %
    assert ((got["depth"] - ref).abs() / ref).mean().item() < 0.01
    fp32 = optimize_for_inference(net, mode="fp32")(x)["depth"]
    assert torch.allclose(fp32, ref, rtol=1e-4, atol=0)
    with pytest.raises(ValueError, match="mode"):
        optimize_for_inference(net, mode="warp-speed")
    with pytest.raises(ValueError, match="fp16.*CUDA"):
        optimize_for_inference(net, mode="fp16")


def test_weights_cast_once_compute_what_autocast_computes():
    """bf16 weights stored once give autocast's own result; the original stays fp32, the heads fp32."""
    args = {"cell": "convgru", "num_layers": 2, "hidden_channels": 32, "modification": "attention",
            "learnable_h0": True}
    net = build_depth_net(ModelConfig(bottleneck="recurrent", bottleneck_args=args)).eval()
    fast = cast_weights_for_autocast(net, torch.bfloat16)
    assert all(p.dtype == torch.float32 for p in net.parameters())  # the original is untouched
    assert fast.encoder.conv1.weight.dtype == torch.bfloat16
    assert all(p.dtype == torch.float32 for p in fast.decoder.heads.parameters())
    assert all(p.dtype == torch.float32 for p in fast.bottleneck.initial_states.parameters())
    frames = torch.rand(3, 1, 3, H, W)
    state_ref = state_fast = None
    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
        for x in frames:  # three frames: the attention's past states are carried too
            ref = net(x, state_ref)
            got = fast(x, state_fast)
            state_ref, state_fast = ref["state"], got["state"]
            # the same rounded weights: equal up to the order of float additions
            assert torch.allclose(got["depth"], ref["depth"], rtol=1e-3, atol=0)
    runner = optimize_for_inference(net, mode="bf16")
    assert runner.model is not net and next(runner.model.parameters()).requires_grad is False


@pytest.mark.parametrize("case", ["all valid", "first frames", "negative scores", "no past"])
def test_one_pass_attention_equals_the_equation_by_equation_reference(case):
    """attend (one batched product for the k scores, one for the context) equals eqs. 9-11
    written out (attention_weights, attention_context, the no-past rule) on random inputs."""
    from depthstream.models.bottlenecks.temporal import attend, attend_reference

    g = torch.Generator().manual_seed(7)
    b, k, c1, c2, h, w = 3, 3, 16, 24, 6, 20
    h1, h2 = torch.randn(b, c1, h, w, generator=g), torch.randn(b, c2, h, w, generator=g)
    past_h1, past_h2 = torch.randn(b, k, c1, h, w, generator=g), torch.randn(b, k, c2, h, w, generator=g)
    valid = torch.ones(b, k)
    if case == "first frames":
        valid = torch.tensor([[1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 0.0]])
    elif case == "negative scores":  # every past state anti-aligned: uniform weights
        past_h1 = -h1.unsqueeze(1).abs().expand(b, k, c1, h, w) * h1.sign().unsqueeze(1)
    elif case == "no past":
        valid = torch.zeros(b, k)
    got = attend(h1, h2, past_h1, past_h2, valid)
    want = attend_reference(h1, h2, past_h1, past_h2, valid)
    torch.testing.assert_close(got, want, atol=1e-5, rtol=1e-5)
    if case == "no past":
        torch.testing.assert_close(got, h2)
    with pytest.raises(ValueError, match="past_h1 must have shape"):
        attend(h1, h2, past_h1[:, :, :-1], past_h2, valid)


def test_attention_model_streams_the_same_with_the_reference_formulation(monkeypatch):
    """A whole attention network over 5 frames: the one-pass attend gives the depths and states of the reference."""
    from depthstream.models.bottlenecks import recurrent, temporal
    from depthstream.models.sequence import forward_clip

    net = build_depth_net(ModelConfig(bottleneck="recurrent", bottleneck_args={
        "cell": "convlstm", "modification": "attention", "hidden_channels": [16, 32]})).eval()
    clip = torch.rand(2, 5, 3, H, W, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        depths, _, state = forward_clip(net, clip)
        monkeypatch.setattr(recurrent, "attend", temporal.attend_reference)
        ref_depths, _, ref_state = forward_clip(net, clip)
    torch.testing.assert_close(depths, ref_depths, atol=1e-5, rtol=1e-5)
    for s, r in zip(state, ref_state, strict=True):
        torch.testing.assert_close(s, r, atol=1e-5, rtol=1e-5)
