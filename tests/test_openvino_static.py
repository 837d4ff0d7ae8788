"""The OpenVINO backend compiles each input shape as a static graph (issue 14 item 2: per-frame
overhead of the stateful graph), with the numbers of the exported dynamic-batch graph."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from depthstream.inference.backends import GraphRunner, cache_key, cache_root
from test_streaming import H, W, _model

ov = pytest.importorskip("openvino")
ATTENTION = {"cell": "convgru", "modification": "attention", "hidden_channels": [16, 32]}


def _frames(batch: int) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(5)
    return [torch.rand(batch, 3, H, W, generator=g) for _ in range(3)]


def test_openvino_runs_a_static_graph_equal_to_the_exported_dynamic_one(tmp_path, monkeypatch):
    monkeypatch.setenv("DEPTHSTREAM_CACHE", str(tmp_path))
    model = _model(**ATTENTION)
    runner = GraphRunner(model, "openvino", "fp32")
    frames = _frames(batch=2)
    state, static_out = None, []
    for image in frames:  # three frames, the state carried
        out = runner(image, state)
        state = out["state"]
        static_out.append([out["depth"].numpy(), *(s.numpy() for s in state)])
    compiled = runner._sessions[(2, H, W)].compiled
    assert all(p.get_partial_shape().is_static and p.get_shape()[0] == 2 for p in compiled.inputs)

    # the same ONNX file compiled as exported (dynamic batch), fed the same frames and states
    path = cache_root() / "compiled" / cache_key(runner.fingerprint, (2, H, W)) / "model.onnx"
    dynamic = ov.Core().compile_model(str(path), "CPU", {"INFERENCE_PRECISION_HINT": "f32"})
    assert dynamic.input("image").get_partial_shape().is_dynamic
    request = dynamic.create_infer_request()
    states = runner._initial[(2, H, W)]
    for t, image in enumerate(frames):
        feeds = {"image": image.numpy()} | {f"state_in_{i}": s for i, s in enumerate(states)}
        result = request.infer(feeds, share_outputs=False)
        outputs = [result[dynamic.output(i)] for i in range(len(dynamic.outputs))]
        for got, want in zip(static_out[t], outputs, strict=True):
            np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-7)
        states = outputs[1:]


def test_profile_names_the_recurrent_nodes_and_is_refused_without_perf_count(tmp_path, monkeypatch):
    monkeypatch.setenv("DEPTHSTREAM_CACHE", str(tmp_path))
    model = _model(**ATTENTION)
    image = _frames(batch=1)[0]
    plain = GraphRunner(model, "openvino", "fp32")
    plain(image)
    with pytest.raises(ValueError, match="profile=True"):
        plain.profile_ms(image.shape)
    runner = GraphRunner(model, "openvino", "fp32", profile=True)
    torch.testing.assert_close(runner(image)["depth"], plain(image)["depth"], rtol=0, atol=0)
    profile = runner.profile_ms(image.shape)
    kinds = {name: kind for name, (kind, _) in profile.items()}
    convs = [n for n, k in kinds.items() if "bottleneck/cells" in n and k.startswith("Convolution")]
    assert len(convs) >= 2 * 3  # the 3 convolutions of each of the 2 ConvGRU layers (possibly split by OpenVINO)
    assert all(ms >= 0 for _, ms in profile.values()) and sum(ms for _, ms in profile.values()) > 0


def test_recurrent_speed_profile_groups_follow_the_onnx_scopes(monkeypatch):
    import importlib.util
    import sys

    from bench_scripts import REPO

    spec = importlib.util.spec_from_file_location("recurrent_speed", REPO / "benchmarks" / "recurrent_speed.py")
    bench = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "recurrent_speed", bench)  # its dataclasses look their module up
    spec.loader.exec_module(bench)
    group = bench.profile_group
    assert group("/model/encoder/layer4/layer4.1/conv2/Conv/WithoutBiases", "Convolution/brgconv") == "encoder"
    assert group("/model/bottleneck/cells.0/conv_x/Conv/WithoutBiases", "Convolution/brgconv") == "recurrent convolutions"
    assert group("/model/bottleneck/MatMul_1", "MatMul/brgemm") == "recurrent gates, attention, history"
    # a convert in front of the bottleneck is charged to the state I/O, not to the block's maths
    assert group("state_in_2_f32_bf16_/model/bottleneck/Reshape", "Reorder/jit") == "state inputs/outputs"
    assert group("/model/decoder/Concat_11", "Concat/ref") == "decoder"
    assert group("Multiply_63882", "MulAdd/jit") == "image input, depth output"
    assert {group(n, "x") for n in ("/model/encoder/a", "/model/decoder/b", "state_out_0")} <= set(bench.PROFILE_GROUPS)
