"""Networks of the endoscopic paper: spatial attention, endo DepthNet, pose, flow, appearance."""

from __future__ import annotations

import math

import pytest
import torch
import torchvision

from depthstream.config import ModelConfig
from depthstream.geometry import euler_to_matrix, matrix_to_euler, pose_from_euler
from depthstream.geometry.brightness import calibrate_brightness
from depthstream.geometry.flow import occlusion_mask, register, splat_counts
from depthstream.models.appearance import AppearanceNet
from depthstream.models.bottlenecks.nonlocal_attention import SpatialAttention
from depthstream.models.depth_net import build_depth_net
from depthstream.models.endo_depth import EndoDecoder, EndoResNetEncoder
from depthstream.models.flow import CorrespondenceNet
from depthstream.models.pose import PoseNet, pose_matrix
from depthstream.models.registry import BOTTLENECKS, lookup


def _randomise(module: torch.nn.Module, seed: int = 0) -> None:
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.copy_(torch.randn(p.shape, generator=g) * 0.3)


# --------------------------------------------------------------------------- attention


@pytest.mark.parametrize("pool", [1, 2])
def test_attention_with_zero_output_conv_is_identity(pool):
    torch.manual_seed(0)
    block = SpatialAttention(8, pool=pool, zero_init=False)
    _randomise(block)
    x = torch.randn(2, 8, 6, 10)
    assert not torch.allclose(block(x), x, atol=1e-3)  # the attention branch does contribute
    with torch.no_grad():
        block.out.weight.zero_()
        block.out.bias.zero_()
    assert torch.equal(block(x), x)  # eq. 6: F = S + X with S = 0


def test_attention_starts_as_identity_by_default():
    x = torch.randn(1, 8, 5, 7)
    assert torch.equal(SpatialAttention(8)(x), x)


@pytest.mark.parametrize("pool", [1, 2])
def test_attention_map_rows_are_distributions(pool):
    block = SpatialAttention(8, pool=pool)
    _randomise(block, 1)
    x = torch.randn(2, 8, 6, 10)
    attn = block.attention_map(x)
    n = math.ceil(6 / pool) * math.ceil(10 / pool)
    assert attn.shape == (2, n, n)
    assert (attn >= 0).all()
    assert torch.allclose(attn.sum(-1), torch.ones(2, n), atol=1e-5)


def test_attention_matches_hand_computed_values():
    # C = C' = 1, all 1x1 convs the identity, pool 1, two pixels x = (1, 2):
    # P = relu(x xᵀ) = [[1, 2], [2, 4]], rows softmaxed, z = A x, F = x + z.
    block = SpatialAttention(1, inter_channels=1, pool=1)
    with torch.no_grad():
        for conv in (block.theta, block.phi, block.g, block.out):
            conv.weight.fill_(1.0)
            conv.bias.zero_()
    x = torch.tensor([1.0, 2.0]).view(1, 1, 1, 2)
    a0 = torch.softmax(torch.tensor([1.0, 2.0]), 0)
    a1 = torch.softmax(torch.tensor([2.0, 4.0]), 0)
    expected = torch.tensor([1 + a0[0] + 2 * a0[1], 2 + a1[0] + 2 * a1[1]]).view(1, 1, 1, 2)
    assert torch.allclose(block(x), expected, atol=1e-6)
    assert abs(float(expected[0, 0, 0, 0]) - 2.7311) < 1e-3


def test_attention_without_pooling_is_permutation_equivariant():
    # A non-local block has no notion of position: permuting the pixels permutes the output.
    block = SpatialAttention(6, pool=1)
    _randomise(block, 2)
    x = torch.randn(1, 6, 4, 5)
    perm = torch.randperm(20, generator=torch.Generator().manual_seed(3))
    permute = lambda t: t.flatten(2)[..., perm].reshape(t.shape)  # noqa: E731
    assert torch.allclose(block(permute(x)), permute(block(x)), atol=1e-5)


def test_nonlocal_bottleneck_attends_only_on_chosen_levels():
    builder = lookup(BOTTLENECKS, "bottleneck", "nonlocal")
    channels = [4, 4, 8, 8, 16]
    bottleneck = builder(in_channels=channels, levels=[-1, 0])
    assert bottleneck.out_channels == channels and bottleneck.stateful is False
    feats = [
        torch.randn(1, c, 8 // 2 ** min(i, 3), 8 // 2 ** min(i, 3)) for i, c in enumerate(channels)
    ]
    out, state = bottleneck(feats)
    # the output convs start at zero: the bottleneck is the identity at init
    assert state is None and all(torch.equal(a, b) for a, b in zip(out, feats, strict=True))
    for block in bottleneck.blocks.values():
        _randomise(block, 4)
    out, _ = bottleneck(feats)
    changed = [not torch.allclose(a, b) for a, b in zip(out, feats, strict=True)]
    assert changed == [True, False, False, False, True]
    with pytest.raises(ValueError, match="level 7"):
        builder(in_channels=channels, levels=[7])


# --------------------------------------------------------------------------- endo depth net


def test_endo_depth_net_outputs_every_level_in_unit_interval():
    torch.manual_seed(0)
    net = build_depth_net(ModelConfig(encoder="endo_resnet18", decoder="endo", num_scales=5))
    assert isinstance(net.encoder.attention, SpatialAttention)
    assert isinstance(net.decoder, EndoDecoder)
    net.eval()
    with torch.no_grad():
        out = net(torch.rand(2, 3, 64, 96))
    assert [tuple(d.shape) for d in out["disp"]] == [
        (2, 1, 64 // 2**s, 96 // 2**s) for s in range(5)
    ]
    for d in out["disp"]:
        assert d.min() > 0 and d.max() < 1
    # depth is the monodepth2 mapping of the finest output: σ=0 → max_depth, σ=1 → min_depth
    sigma = out["disp"][0]
    expected = 1.0 / (sigma * (1 / 0.1 - 1 / 100.0) + 1 / 100.0)
    assert torch.allclose(out["depth"], expected)


def test_endo_decoder_skip_connections_link_encoder_level_i_to_decoder_level_n_minus_i():
    # decoder level s reads encoder level s-1 (and everything coarser): changing the
    # finest encoder feature changes only the two finest outputs.
    torch.manual_seed(0)
    dec = EndoDecoder([64, 64, 128, 256, 512], num_scales=5).eval()
    feats = [
        torch.randn(1, c, 32 // 2**i, 32 // 2**i) for i, c in enumerate([64, 64, 128, 256, 512])
    ]
    base = dec(feats)
    bumped = dec([feats[0] + 1.0] + feats[1:])
    changed = [not torch.allclose(a, b) for a, b in zip(base, bumped, strict=True)]
    assert changed == [True, True, False, False, False]


def test_endo_decoder_activations():
    feats = [
        torch.randn(1, c, 32 // 2**i, 32 // 2**i) for i, c in enumerate([64, 64, 128, 256, 512])
    ]
    tanh = EndoDecoder([64, 64, 128, 256, 512], 3, 3, activation="tanh", head_layers=1)
    assert all(o.abs().max() < 1 for o in tanh(feats))
    lin = EndoDecoder(
        [64, 64, 128, 256, 512], 2, 2, activation="none", head_layers=1, head_init_std=1e-5
    )
    assert all(o.abs().max() < 1e-2 for o in lin(feats))  # near-zero initial flow
    with pytest.raises(ValueError, match="activation"):
        EndoDecoder([64, 64, 128, 256, 512], activation="relu")


def test_endo_encoder_loads_resnet18_stages_from_file(tmp_path):
    torch.manual_seed(1)
    reference = torchvision.models.resnet18(weights=None)
    path = tmp_path / "resnet18.pth"
    torch.save(reference.state_dict(), path)
    enc = EndoResNetEncoder(pretrained=str(path))
    for name in ("layer1", "layer4"):
        for key, value in getattr(reference, name).state_dict().items():
            assert torch.equal(getattr(enc, name).state_dict()[key], value)
    assert enc.init_block[0].kernel_size == (3, 3) and enc.init_block[2].negative_slope == 0.01
    bad = tmp_path / "bad.pth"
    torch.save({"layer1.0.conv1.weight": torch.zeros(1)}, bad)
    with pytest.raises(ValueError, match="bad.pth"):
        EndoResNetEncoder(pretrained=str(bad))
    with pytest.raises(FileNotFoundError, match="missing.pth"):
        EndoResNetEncoder(pretrained=str(tmp_path / "missing.pth"))


# --------------------------------------------------------------------------- pose


def test_pose_net_zero_output_is_identity_transform():
    torch.manual_seed(0)
    net = PoseNet("resnet18")
    with torch.no_grad():
        net.decoder.pose2.weight.zero_()
        net.decoder.pose2.bias.zero_()
    a, b = torch.rand(2, 3, 64, 64), torch.rand(2, 3, 64, 64)
    T = net.transform(a, b)
    assert torch.allclose(T, torch.eye(4).expand(2, 4, 4), atol=1e-7)


def test_pose_net_outputs_scaled_euler_angles_and_translation():
    net = PoseNet("resnet18")
    theta = 0.3
    with torch.no_grad():
        net.decoder.pose2.weight.zero_()
        # raw outputs are multiplied by 0.01: angles (0, 0, θ), translation (1, 2, 3) cm
        net.decoder.pose2.bias.copy_(torch.tensor([0.0, 0.0, theta / 0.01, 1.0, 2.0, 3.0]))
    angles, translation = net(torch.rand(1, 3, 64, 64), torch.rand(1, 3, 64, 64))
    assert torch.allclose(angles, torch.tensor([[0.0, 0.0, theta]]), atol=1e-6)
    assert torch.allclose(translation, torch.tensor([[0.01, 0.02, 0.03]]), atol=1e-7)
    T = pose_matrix(angles, translation)
    c, s = math.cos(theta), math.sin(theta)
    Rz = torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    assert torch.allclose(T[0, :3, :3], Rz, atol=1e-6)
    assert torch.allclose(
        pose_matrix(angles, translation, invert=True) @ T, torch.eye(4), atol=1e-6
    )


def test_pose_net_on_paper_motion_encoder():
    net = PoseNet("endo_resnet18", encoder_args={"attention": False})
    assert isinstance(net.encoder.attention, torch.nn.Identity)
    assert net.encoder.init_block[0].in_channels == 6
    angles, translation = net(torch.rand(1, 3, 64, 64), torch.rand(1, 3, 64, 64))
    assert angles.shape == translation.shape == (1, 3)


def test_euler_matrix_euler_round_trip():
    g = torch.Generator().manual_seed(0)
    scale = torch.tensor([6.0, 3.0, 6.0])  # |ry| < 1.5 < π/2, away from gimbal lock
    angles = (torch.rand(64, 3, generator=g) - 0.5) * scale
    R = euler_to_matrix(angles)
    assert torch.allclose(R @ R.transpose(1, 2), torch.eye(3).expand(64, 3, 3), atol=1e-5)
    assert torch.allclose(torch.linalg.det(R), torch.ones(64), atol=1e-5)
    assert torch.allclose(matrix_to_euler(R), angles, atol=1e-4)
    # R = Rx Ry Rz: a quarter turn about z maps x to y; about x maps y to z
    assert torch.allclose(
        euler_to_matrix(torch.tensor([[0, 0, math.pi / 2]])) @ torch.tensor([1.0, 0, 0]),
        torch.tensor([[0.0, 1.0, 0.0]]),
        atol=1e-6,
    )
    assert torch.allclose(
        euler_to_matrix(torch.tensor([[math.pi / 2, 0, 0]])) @ torch.tensor([0, 1.0, 0]),
        torch.tensor([[0.0, 0.0, 1.0]]),
        atol=1e-6,
    )
    T = pose_from_euler(angles[:2], torch.tensor([[1.0, 2.0, 3.0], [0.0, 0.0, 0.0]]))
    assert torch.allclose(T[:, :3, :3], R[:2]) and torch.equal(
        T[0, :3, 3], torch.tensor([1.0, 2.0, 3.0])
    )


# --------------------------------------------------------------------------- flow / appearance


def test_register_reads_source_at_p_plus_flow():
    src = torch.arange(2 * 8 * 12, dtype=torch.float32).view(1, 2, 8, 12)
    flow = torch.zeros(1, 2, 4, 6)
    flow[:, 0] = 2.0  # du = 2 at a coarse level: upsampled, values unchanged
    registered, inside = register(src, flow)
    assert torch.allclose(registered[..., :10], src[..., 2:])
    assert inside[..., :10].all() and not inside[..., 11].any()


def test_splat_counts_and_occlusion_mask():
    zero = torch.zeros(1, 2, 6, 10)
    assert torch.allclose(splat_counts(zero), torch.ones(1, 1, 6, 10))
    assert occlusion_mask(zero).all()
    half = zero.clone()
    half[:, 0] = 0.5  # every source pixel lands half-way to its right neighbour
    counts = splat_counts(half)
    assert torch.allclose(counts[..., 0], torch.full((1, 1, 6), 0.5))
    assert torch.allclose(counts[..., 1:], torch.ones(1, 1, 6, 9))
    shift = zero.clone()
    shift[:, 0] = 3.0  # reverse flow: source pixel u lands on target u + 3
    mask = occlusion_mask(shift)
    assert not mask[..., :3].any() and mask[..., 3:].all()


def test_correspondence_and_appearance_nets_start_neutral():
    torch.manual_seed(0)
    src, tgt = torch.rand(1, 3, 64, 64), torch.rand(1, 3, 64, 64)
    with torch.no_grad():
        flows = CorrespondenceNet(num_scales=5)(src, tgt)
    assert [tuple(f.shape) for f in flows] == [(1, 2, 64 // 2**s, 64 // 2**s) for s in range(5)]
    assert max(float(f.abs().max()) for f in flows) < 1e-2
    registered, _ = register(src, flows[0])
    assert torch.allclose(registered, src, atol=1e-2)
    with torch.no_grad():
        appearance = AppearanceNet(num_scales=5)(registered, tgt)
    assert [tuple(a.shape) for a in appearance] == [
        (1, 3, 64 // 2**s, 64 // 2**s) for s in range(5)
    ]
    assert all(a.abs().max() < 1 for a in appearance)


def test_calibrate_brightness_adds_masked_upsampled_flow_to_target():
    target = torch.full((1, 3, 4, 4), 0.5)
    flow = torch.full((1, 3, 2, 2), 0.2)
    mask = torch.ones(1, 1, 4, 4)
    mask[..., 0] = 0
    out = calibrate_brightness(target, flow, mask)
    assert torch.allclose(out[..., 1:], torch.full((1, 3, 4, 3), 0.7))
    assert torch.allclose(out[..., 0], target[..., 0])
    assert calibrate_brightness(target, torch.full((1, 3, 4, 4), 0.9)).max() == 1.0  # clipped


def test_second_cpu_recipe_departs_from_the_first_in_levels_and_schedule_only():
    # configs/endo_recipe_cpu4.yaml (docs/endoscopy.md, "The full model (ID 4)"): AF-SfMLearner's
    # 4 decoder levels with k_i = 1/4 (the paper's fifth level is 4x6 pixels at 64x96 and its
    # appearance flow saturates) and the paper's schedule (x0.1 after 10 epochs); all else is
    # the first recipe's
    import dataclasses
    from pathlib import Path

    from depthstream.config import load_config

    configs = Path(__file__).resolve().parents[1] / "configs"
    first = load_config(configs / "endo_recipe_cpu.yaml")
    full = load_config(configs / "endo_full.yaml")
    second = load_config(configs / "endo_recipe_cpu4.yaml")
    assert second.objective == dataclasses.replace(first.objective, level_weights=[])
    assert second.model == dataclasses.replace(first.model, num_scales=4)
    assert second.optim == full.optim and (second.optim.step_start, second.optim.lr_decay) == (10, 0.1)
    assert second.data == first.data
    assert (second.train.epochs, second.train.batch_size) == (16, first.train.batch_size)
