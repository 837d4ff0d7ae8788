"""Inference backends: OpenVINO / ONNX Runtime on the exported graph equal the torch reference.

The reference is the model itself in fp32 (``backend="torch", precision="eager"``). OpenVINO
f32 and ONNX Runtime must equal it to float32 rounding; OpenVINO bf16 (the default on CPUs
with native bf16) within 1e-3 relative per pixel over a stream of frames, and within 1 % of
abs_rel on a rendered test sequence.
"""

from __future__ import annotations

import logging

import numpy as np
import pytest
import torch

from depthstream.core.checkpoint import save_checkpoint
from depthstream.inference import backends
from depthstream.inference.backends import (
    GraphRunner,
    cache_key,
    make_runner,
    model_fingerprint,
    resolve_backend,
)
from depthstream.inference.predictor import DepthPredictor
from depthstream.inference.streaming import Streamer, forward_clip
from depthstream.models.depth_net import cpu_has_fast_bf16
from test_streaming import EAGER, H, W, _model

pytest.importorskip("openvino")
ATTENTION = {"cell": "convgru", "modification": "attention", "activation": "elu", "learnable_h0": True,
             "hidden_channels": [16, 32]}



@pytest.fixture(scope="module")
def attention_model():
    return _model(**ATTENTION)


@pytest.fixture(scope="module")
def clip():
    return torch.rand(1, 5, 3, H, W, generator=torch.Generator().manual_seed(3))


@pytest.mark.parametrize(
    ("backend", "precision", "rtol"),
    [("openvino", "fp32", 1e-5), ("onnxruntime", "fp32", 1e-5), ("openvino", "auto", 1e-3)],
)
def test_recurrent_stream_equals_the_clip_forward(attention_model, clip, backend, precision, rtol):
    with torch.no_grad():
        depths, _, final_state = forward_clip(attention_model, clip)
    streamer = Streamer(attention_model, backend=backend, precision=precision)
    assert isinstance(streamer.runner, GraphRunner) and streamer.runner.backend == backend
    streamed = np.stack([streamer.step(clip[0, t]) for t in range(clip.shape[1])])
    reference = depths[0, :, 0].numpy()
    relative = np.abs(streamed - reference) / reference
    assert relative.max() <= rtol, f"{backend} {precision}: max relative depth change {relative.max():.2e}"
    if precision == "fp32":  # the carried state itself, not only the depth it gives
        # fp32 rounding of a graph runtime's own kernels, relative to the state's size
        # (OpenVINO on an AVX2 EPYC: 1.0e-5 on a state value of 2.11)
        for got, want in zip(streamer.state, final_state, strict=True):
            np.testing.assert_allclose(got.numpy(), want.numpy(), atol=1e-5, rtol=1e-5)
    # the state matters: frame 5 after frames 1-4 is not frame 5 alone
    fresh = Streamer(attention_model, **EAGER).step(clip[0, 4])
    assert np.abs(streamed[4] - fresh).max() > 10 * np.abs(streamed[4] - reference[4]).max()


def test_auto_is_openvino_bf16_on_the_cpu_and_torch_when_openvino_is_missing(monkeypatch, caplog):
    model = _model("identity")
    runner = make_runner(model)
    assert isinstance(runner, GraphRunner) and runner.backend == "openvino"
    assert runner.precision == ("bf16" if cpu_has_fast_bf16() else "f32")
    assert DepthPredictor(model, (H, W), device="cpu").backend == "openvino"
    monkeypatch.setattr(backends, "openvino_available", lambda: False)
    with caplog.at_level(logging.INFO, logger="depthstream.inference"):
        assert resolve_backend("auto", "cpu") == "torch"
        predictor = DepthPredictor(model, (H, W), device="cpu")
    assert predictor.backend == "torch" and not isinstance(predictor.runner, GraphRunner)
    assert sum("OpenVINO is not installed" in r.getMessage() for r in caplog.records) == 2  # one per resolution
    assert resolve_backend("auto", "cuda") == "torch"  # CUDA keeps the torch path
    with pytest.raises(ValueError, match="backend must be one of"):
        resolve_backend("tensorrt", "cpu")
    with pytest.raises(ValueError, match="runs on the CPU"):
        resolve_backend("openvino", "cuda")


def test_the_compiled_graph_is_cached_by_content_and_size(tmp_path, monkeypatch, caplog):
    monkeypatch.setenv("DEPTHSTREAM_CACHE", str(tmp_path))
    model = _model("identity")
    image = torch.rand(1, 3, H, W, generator=torch.Generator().manual_seed(0))
    with caplog.at_level(logging.INFO, logger="depthstream.inference"):
        first = GraphRunner(model, "openvino", "fp32")
        depth = first(image)["depth"]
        second = GraphRunner(model, "openvino", "fp32")
        again = second(image)["depth"]
    messages = [r.getMessage() for r in caplog.records if "graph for" in r.getMessage()]
    assert "(export" in messages[0] and "(cached graph read" in messages[1]
    assert first.first_call_s[(1, H, W)] > 0 and second.first_call_s[(1, H, W)] > 0
    torch.testing.assert_close(depth, again, rtol=0, atol=0)
    folders = list((tmp_path / "compiled").iterdir())
    assert len(folders) == 1 and (folders[0] / "model.onnx").is_file()
    assert (folders[0] / "openvino").is_dir() and any((folders[0] / "openvino").iterdir())  # OpenVINO's blob
    # other weights, another input size or batch: other keys
    changed = _model("identity")
    with torch.no_grad():
        changed.decoder.heads[0][1].bias.add_(0.1)
    fingerprint = model_fingerprint(model)
    assert model_fingerprint(changed) != fingerprint
    bounds = _model("identity")
    bounds.max_depth = 50.0  # a plain attribute forward reads, no tensor changes
    assert model_fingerprint(bounds) != fingerprint and model_fingerprint(_model("identity")) == fingerprint
    assert len({cache_key(fingerprint, (1, H, W)), cache_key(fingerprint, (1, H, 2 * W)),
                cache_key(fingerprint, (2, H, W)), cache_key(model_fingerprint(changed), (1, H, W))}) == 4


def test_predictor_from_checkpoint_keys_the_cache_by_the_file(tmp_path, monkeypatch):
    monkeypatch.setenv("DEPTHSTREAM_CACHE", str(tmp_path / "cache"))
    net = _model(**ATTENTION)
    save_checkpoint(net.checkpoint_payload() | {"input_size": [H, W]}, tmp_path / "rec.pt")
    predictor = DepthPredictor.from_checkpoint(tmp_path / "rec.pt", device="cpu", precision="fp32")
    from depthstream.inference.predictor import file_sha256

    assert predictor.backend == "openvino" and predictor.runner.fingerprint == file_sha256(tmp_path / "rec.pt")
    frame = np.random.default_rng(0).integers(0, 255, (H, W, 3), dtype=np.uint8)
    reference = DepthPredictor(net, (H, W), device="cpu", precision="eager", backend="torch").predict(frame)
    np.testing.assert_allclose(predictor.predict(frame), reference, rtol=1e-5)
    with pytest.raises(ValueError, match="stereo networks run on the torch backend"):
        DepthPredictor(net, (H, W), device="cpu", output="stereo_disparity", backend="openvino")


def test_openvino_bf16_keeps_abs_rel_within_one_percent_on_a_rendered_sequence(tmp_path, attention_model):
    from depthstream.config import EvalConfig
    from depthstream.data.formats import open_layout
    from depthstream.data.synth import synthesize
    from depthstream.evaluation.runner import evaluate_offline, evaluate_online

    root = synthesize("driving", tmp_path / "k", sequences=3, frames=7, height=64, width=192, seed=0,
                      progress=False, velodyne=False)
    layout = open_layout("kitti_raw", str(root))
    entries = layout.split("test")
    cfg = EvalConfig(max_depth=80.0, min_depth=1e-3, crop="garg")
    baseline = _model("identity")
    scores = {}
    for backend, precision in (("torch", "eager"), ("openvino", "auto")):
        predictor = DepthPredictor(baseline, (H, W), device="cpu", precision=precision, backend=backend)
        offline = evaluate_offline(predictor.predict, layout, entries, cfg).accumulator.mean()["abs_rel"]
        streamer = Streamer(attention_model, input_size=(H, W), backend=backend, precision=precision)
        frames = {e.sequence: set() for e in entries}
        for e in entries:
            frames[e.sequence].add(e.frame)
        online = evaluate_online(streamer.step, streamer.reset, layout, sorted(frames), cfg, frames)
        scores[backend] = (offline, online.accumulator.mean()["abs_rel"])
    for reference, fast in zip(scores["torch"], scores["openvino"], strict=True):
        assert reference > 0.05  # a real error to compare, not a vacuous 0
        assert abs(fast - reference) <= 0.01 * reference, scores
