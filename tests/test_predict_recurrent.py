"""``predict`` on a frame folder with a recurrent checkpoint streams, carrying the state."""

import numpy as np
from PIL import Image

from depthstream.core.checkpoint import save_checkpoint
from depthstream.inference.files import predict_path
from depthstream.inference.predictor import DepthPredictor
from depthstream.inference.streaming import Streamer
from test_streaming import _model


def test_predict_streams_a_recurrent_model_through_the_frames(tmp_path):
    net = _model(cell="convgru")  # depth that visibly depends on the carried state
    payload = net.checkpoint_payload() | {"input_size": [64, 96]}
    save_checkpoint(payload, tmp_path / "rec.pt")
    frames = tmp_path / "frames"
    frames.mkdir()
    rng = np.random.default_rng(0)
    images = [rng.integers(0, 255, (64, 96, 3), dtype=np.uint8) for _ in range(3)]
    for i, image in enumerate(images):
        Image.fromarray(image).save(frames / f"{i:03d}.png")

    predictor = DepthPredictor.from_checkpoint(tmp_path / "rec.pt", device="cpu", precision="fp32")
    outputs = predict_path(predictor, frames, tmp_path / "out", progress=False)
    written = [np.load(p) for p in outputs.raw]

    streamer = Streamer(predictor.model, input_size=(64, 96), device="cpu", runner=predictor.runner)
    streamed = [streamer.step(image) for image in images]
    fresh = [predictor.predict(image) for image in images]  # every frame from the initial state
    for got, want in zip(written, streamed):
        np.testing.assert_allclose(got, want, rtol=1e-6)
    assert np.allclose(written[0], fresh[0], rtol=1e-6)  # the first frame starts from h0 either way
    assert not np.allclose(written[2], fresh[2], rtol=1e-4)  # later frames carry the state
