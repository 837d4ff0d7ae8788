"""``predict --rerun``: frames into a Rerun recording, read back with Rerun's own reader."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

rr = pytest.importorskip("rerun", reason="rerun-sdk is not installed (pip install 'depthstream[rerun]')")
from rerun.chunk import RrdReader  # noqa: E402

from depthstream.cli import main  # noqa: E402
from depthstream.inference.rerun_stream import RerunLogger, default_intrinsics  # noqa: E402


def _rows(path, entity: str, column: str) -> dict[int, object]:
    """``{frame: value of column}`` of one entity of an .rrd file, by Rerun's RrdReader."""
    out = {}
    for chunk in RrdReader(path).stream():
        if chunk.entity_path != entity or chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        if column not in batch.schema.names:
            continue
        for frame, value in zip(batch.column("frame").to_pylist(), batch.column(column).to_pylist()):
            out[frame] = value
    return out


def _depth(value) -> np.ndarray:
    return np.frombuffer(bytes(value[0]), np.float32)


def test_logger_writes_frames_depth_points_and_chained_poses(tmp_path):
    h, w = 6, 8
    rng = np.random.default_rng(0)
    depths = [rng.uniform(1, 10, (h, w)).astype(np.float32) for _ in range(3)]
    depths[1][0, :] = 0.0  # an invalid row: no points there
    step = np.eye(4)
    step[:3, 3] = [0.1, 0.0, 0.5]
    logger = RerunLogger(tmp_path / "t.rrd", intrinsics=(5.0, 6.0, 4.0, 3.0), pose_fn=lambda a, b: step, stride=1)
    for i, d in enumerate(depths):
        logger(f"f{i}", rng.integers(0, 255, (h, w, 3), dtype=np.uint8), d)
    logger.close()
    path = tmp_path / "t.rrd"

    depth_rows = _rows(path, "/world/camera/image/depth", "DepthImage:buffer")
    assert sorted(depth_rows) == [0, 1, 2]
    np.testing.assert_array_equal(_depth(depth_rows[1]).reshape(h, w), depths[1])
    assert sorted(_rows(path, "/world/camera/image", "Image:buffer")) == [0, 1, 2]
    assert sorted(_rows(path, "/world/camera/image/depth_colour", "Image:buffer")) == [0, 1, 2]

    # T_world_2 = step · step: the translations add up
    translation = _rows(path, "/world/camera", "Transform3D:translation")
    assert np.allclose(translation[0], [[0.0, 0.0, 0.0]]) and np.allclose(translation[2], [[0.2, 0.0, 1.0]])

    # points: one per valid pixel, X = z K^-1 (u, v, 1)
    points = _rows(path, "/world/camera/points", "Points3D:positions")
    p1 = np.asarray(points[1], np.float64)
    assert p1.shape == ((h - 1) * w, 3)
    u, v = 3, 2  # pixel (row 2, column 3) is point (2 - 1) * w + 3 of frame 1
    z = depths[1][v, u]
    assert np.allclose(p1[(v - 1) * w + u], [z * (u - 4.0) / 5.0, z * (v - 3.0) / 6.0, z], rtol=1e-5)


def test_default_intrinsics_are_monodepth2s_kitti_ones():
    # monodepth2 datasets/kitti_dataset.py KITTIDataset.K (normalised by width and height)
    K = default_intrinsics(192, 640)
    assert np.allclose(K, [[0.58 * 640, 0, 0.5 * 640], [0, 1.92 * 192, 0.5 * 192], [0, 0, 1]])


def test_cli_predict_rerun_records_what_predict_writes(tmp_path, capsys):
    from depthstream.core.checkpoint import save_checkpoint
    from test_streaming import _model

    net = _model(bottleneck="identity")
    save_checkpoint(net.checkpoint_payload() | {"input_size": [64, 96]}, tmp_path / "m.pt")
    frames = tmp_path / "frames"
    frames.mkdir()
    rng = np.random.default_rng(1)
    for i in range(3):
        Image.fromarray(rng.integers(0, 255, (48, 80, 3), dtype=np.uint8)).save(frames / f"{i:03d}.png")
    rrd = tmp_path / "live.rrd"
    code = main(["predict", str(tmp_path / "m.pt"), str(frames), "--out", str(tmp_path / "out"), "--device", "cpu",
                 "--rerun", str(rrd), "--intrinsics", "60,60,40,24", "--quiet"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "streamed 3 frame(s) to Rerun" in captured.out
    assert "camera pose fixed" in captured.err  # a depth-only checkpoint has no pose network
    assert "frame/s" not in captured.err and "it/s" not in captured.err  # --quiet: no progress bar
    depth_rows = _rows(rrd, "/world/camera/image/depth", "DepthImage:buffer")
    assert sorted(depth_rows) == [0, 1, 2]
    written = np.load(tmp_path / "out" / "002_depth.npy")
    np.testing.assert_array_equal(_depth(depth_rows[2]).reshape(written.shape), written)


@pytest.mark.parametrize("extra, words", [
    (["--rerun", "a.rrd", "--intrinsics", "1,2"], "fx,fy,cx,cy"),
    (["--rerun", "a.rrd", "--intrinsics", "0,1,2,3"], "positive focals"),
    (["--rerun", "a.txt"], ".rrd file"),
    (["--rerun", "a.rrd", "--rerun-spawn"], "not both"),
])
def test_cli_rerun_bad_input_is_one_sentence(extra, words, capsys):
    assert main(["predict", "missing.pt", "missing.png", *extra]) == 2  # checked before the model loads
    err = capsys.readouterr().err.strip()
    assert words in err and len(err.splitlines()) == 1
