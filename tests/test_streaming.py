"""Streaming inference equals the batched clip forward; ONNX export carries the recurrent state."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from PIL import Image

from depthstream.config import ModelConfig
from depthstream.inference.export import export_onnx, initial_state_feeds
from depthstream.inference.streaming import Streamer, forward_clip, frame_to_tensor
from depthstream.models.bottlenecks.recurrent import initial_state
from depthstream.models.depth_net import build_depth_net

H, W = 64, 96
# the reference path (the model itself in fp32) for the exact comparisons below; the default
# backend (OpenVINO bf16) is compared with it in tests/test_backends.py
EAGER = {"backend": "torch", "precision": "eager"}


def _model(bottleneck: str = "recurrent", **args) -> torch.nn.Module:
    """A random DepthNet whose depth visibly depends on its input and state.

    PyTorch's default init shrinks activations layer after layer, so a random decoder's
    depth barely varies (1e-5) and float-precision comparisons would be vacuous. Here the
    decoder and bottleneck convolutions get variance-preserving init and the heads are
    scaled so the sigmoid stays unsaturated: carried-vs-fresh depths then differ by ~4e-3.
    """
    torch.manual_seed(0)
    if bottleneck == "recurrent":
        args = {"hidden_channels": 32, **args}  # small and fast; the decoder takes out_channels
    model = build_depth_net(
        ModelConfig(encoder="resnet18", bottleneck=bottleneck, bottleneck_args=args)
    )
    with torch.no_grad():
        for module in model.decoder.modules():
            if isinstance(module, torch.nn.Conv2d):
                torch.nn.init.kaiming_normal_(module.weight, nonlinearity="relu")
                torch.nn.init.zeros_(module.bias)
        for head in model.decoder.heads:
            head[1].weight.mul_(0.02)
        for module in model.bottleneck.modules():
            if isinstance(module, torch.nn.Conv2d) and module.kernel_size != (1, 1):
                torch.nn.init.kaiming_normal_(module.weight, nonlinearity="linear")
        if bottleneck == "recurrent" and model.bottleneck.initial_states is not None:
            for p in model.bottleneck.initial_states:
                p.normal_(0.0, 0.5)  # a learnt-looking, non-zero h0
    return model.eval()



@pytest.fixture(scope="module")
def attention_model():
    # per-layer widths (layer 1 narrower, as the Table 1 attention configs have them)
    return _model(
        cell="convgru",
        modification="attention",
        activation="elu",
        learnable_h0=True,
        hidden_channels=[16, 32],
    )


@pytest.fixture(scope="module")
def clip():
    return torch.rand(2, 4, 3, H, W, generator=torch.Generator().manual_seed(1))


def test_streaming_equals_clip_forward(attention_model, clip):
    with torch.no_grad():
        depths, outputs, state = forward_clip(attention_model, clip)
    assert depths.shape == (2, 4, 1, H, W) and len(outputs) == 4
    streamer = Streamer(attention_model, **EAGER)
    for b in range(2):
        streamer.reset()
        streamed = np.stack([streamer.step(clip[b, t]) for t in range(4)])
        assert streamed.dtype == np.float32
        np.testing.assert_allclose(streamed, depths[b, :, 0].numpy(), atol=1e-5, rtol=0)
    # the last sample's final streaming state equals the clip's final state, sample 1
    for s_stream, s_clip in zip(streamer.state, state, strict=True):
        torch.testing.assert_close(s_stream[0], s_clip[1], atol=1e-5, rtol=0)


def test_state_is_carried_between_steps(attention_model, clip):
    streamer = Streamer(attention_model, **EAGER)
    for t in range(3):
        carried = streamer.step(clip[0, t])
    fresh = Streamer(attention_model, **EAGER).step(clip[0, 2])
    assert np.abs(carried - fresh).max() > 1e-3  # frame 3 after frames 1-2 is not frame 3 alone


def test_reset_restarts_the_sequence(attention_model, clip):
    streamer = Streamer(attention_model, **EAGER)
    for t in range(3):
        streamer.step(clip[0, t])
    streamer.reset()
    after_reset = [streamer.step(clip[1, t]) for t in range(2)]
    fresh_streamer = Streamer(attention_model, **EAGER)
    fresh = [fresh_streamer.step(clip[1, t]) for t in range(2)]
    for a, b in zip(after_reset, fresh, strict=True):
        np.testing.assert_array_equal(a, b)


def test_frame_types_agree_and_bad_frames_are_rejected(attention_model):
    rgb = np.random.default_rng(0).integers(0, 256, size=(H, W, 3), dtype=np.uint8)
    as_tensor = torch.from_numpy(rgb).permute(2, 0, 1).float() / 255
    torch.testing.assert_close(frame_to_tensor(rgb), as_tensor)
    torch.testing.assert_close(frame_to_tensor(Image.fromarray(rgb)), as_tensor)
    depth_np = Streamer(attention_model, **EAGER).step(rgb)
    depth_t = Streamer(attention_model, **EAGER).step(as_tensor)
    np.testing.assert_array_equal(depth_np, depth_t)
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        frame_to_tensor(np.zeros((H, W), dtype=np.uint8))
    with pytest.raises(ValueError, match=r"\(3, H, W\)"):
        frame_to_tensor(torch.zeros(1, 3, H, W))


def test_resize_to_network_size_and_back(attention_model):
    frame = torch.rand(3, 2 * H, 2 * W, generator=torch.Generator().manual_seed(2))
    big = Streamer(attention_model, input_size=(H, W), **EAGER).step(frame)
    assert big.shape == (2 * H, 2 * W)
    small_in = F.interpolate(
        frame[None], size=(H, W), mode="bilinear", align_corners=False, antialias=True
    )
    with torch.no_grad():
        small = attention_model(small_in)["depth"]
    expected = F.interpolate(small, size=(2 * H, 2 * W), mode="bilinear", align_corners=False)
    expected = expected[0, 0].numpy()
    np.testing.assert_allclose(big, expected, atol=1e-5, rtol=0)


def test_forward_clip_rejects_bad_shape(attention_model):
    with pytest.raises(ValueError, match=r"\(B, T, 3, H, W\)"):
        forward_clip(attention_model, torch.zeros(2, 3, H, W))


@pytest.mark.parametrize(
    "args",
    [
        {
            "cell": "convlstm",
            "modification": "attention",
            "activation": "elu",
            "learnable_h0": True,
            "hidden_channels": [16, 32],  # the state tensors differ in width per layer
        },
        None,  # the stateless identity baseline
    ],
    ids=["convlstm-attention-elu-h0", "identity"],
)
def test_onnx_equals_pytorch_over_three_frames(tmp_path, clip, args):
    ort = pytest.importorskip("onnxruntime")
    model = _model("identity") if args is None else _model(**args)
    path = export_onnx(model, tmp_path / "depth.onnx", H, W, batch=2)
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    feeds = initial_state_feeds(model, 2, H, W)
    n_state = len(feeds)
    assert [i.name for i in session.get_inputs()] == ["image", *feeds]
    assert n_state == (0 if args is None else len(model.bottleneck.state_names))
    with torch.no_grad():
        depths, _, final_state = forward_clip(model, clip[:, :3])
    for t in range(3):
        outs = session.run(None, {"image": clip[:, t].numpy(), **feeds})
        np.testing.assert_allclose(outs[0], depths[:, t].numpy(), atol=1e-4, rtol=0)
        feeds = {f"state_in_{i}": outs[1 + i] for i in range(n_state)}
    for i, s in enumerate(final_state or ()):
        np.testing.assert_allclose(feeds[f"state_in_{i}"], s.numpy(), atol=1e-4, rtol=0)


def test_initial_state_matches_bottleneck_and_leaves_batchnorm_alone(attention_model):
    model = _model(cell="convlstm", modification="attention", learnable_h0=True).train()
    before = model.encoder.state_dict()
    running = {k: v.clone() for k, v in before.items() if "running" in k}
    state = initial_state(model, 3, H, W)
    assert model.training and model.encoder.training
    for k, v in model.encoder.state_dict().items():
        if k in running:
            assert torch.equal(v, running[k])
    shapes = [(3, 32, 2, 3)] * 4 + [(3, 3, 32, 2, 3)] * 2 + [(3, 3)]
    assert [tuple(s.shape) for s in state] == shapes
    torch.testing.assert_close(
        state[0][1], model.bottleneck.initial_states[0].detach().expand(32, 2, 3)
    )
    assert initial_state(_model("identity"), 1, H, W) == ()


def test_resizing_to_the_network_and_back():
    from depthstream.inference.predictor import resize_to_image, resize_to_network

    image = torch.rand(1, 3, 50, 70, generator=torch.Generator().manual_seed(0))
    assert resize_to_network(image, (50, 70)) is image  # already the network's size
    small = resize_to_network(image, (25, 35))
    assert small.shape == (1, 3, 25, 35)
    # antialiased: a 1-pixel stripe pattern shrunk 5x averages out instead of aliasing
    stripes = (torch.arange(70) % 2).float().expand(1, 3, 50, 70)
    assert (resize_to_network(stripes, (10, 14)) - 0.5).abs().max() < 0.05
    depth = torch.full((1, 1, 25, 35), 7.5)
    back = resize_to_image(depth, (50, 70))
    assert back.shape == (1, 1, 50, 70) and torch.allclose(back, torch.tensor(7.5))
