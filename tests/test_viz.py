"""Colour maps, panels, videos and 16-bit depth PNGs."""

from __future__ import annotations

import imageio.v2 as imageio
import numpy as np
import pytest
import torch
from PIL import Image

from depthstream.data.formats.base import DataFormatError
from depthstream.viz import (
    colorize_depth,
    error_map,
    read_depth_png16,
    side_by_side,
    tensorboard_panel,
    write_depth_png16,
    write_video,
)


def _ramp(h=16, w=24) -> np.ndarray:
    """Depth from 2 m (left) to 60 m (right), with an invalid hole."""
    d = np.tile(np.linspace(2.0, 60.0, w), (h, 1))
    d[:4, :4] = 0.0
    d[5, 5] = np.nan
    return d


def _luma(rgb: np.ndarray) -> float:
    return float(rgb.astype(np.float64) @ np.array([0.299, 0.587, 0.114]))


def test_colorize_depth_invalid_black_and_near_bright():
    d = _ramp()
    rgb = colorize_depth(d)
    assert rgb.shape == (16, 24, 3) and rgb.dtype == np.uint8
    assert (rgb[:4, :4] == 0).all() and (rgb[5, 5] == 0).all()
    lum = [_luma(rgb[10, x]) for x in range(24)]
    assert lum[0] > lum[12] > lum[-1]  # nearer is brighter
    assert all(a >= b for a, b in zip(lum, lum[1:], strict=False))
    # explicit limits: everything nearer than vmin saturates to the brightest colour
    sat = colorize_depth(d, vmin=10.0, vmax=50.0)
    np.testing.assert_array_equal(sat[10, 0], sat[10, 1])
    assert (colorize_depth(d, invalid_color=(255, 0, 0))[0, 0] == [255, 0, 0]).all()
    # tensor input gives the same picture
    np.testing.assert_array_equal(colorize_depth(torch.tensor(d)[None]), rgb)


def test_error_map_is_black_without_gt_and_brighter_for_larger_error():
    gt = np.full((8, 8), 10.0)
    gt[0] = 0.0
    pred = gt.copy()
    pred[4] = 15.0  # 50 % error on row 4, 0 elsewhere
    err = error_map(pred, gt, vmax=0.5)
    assert (err[0] == 0).all()
    assert _luma(err[4, 3]) > _luma(err[6, 3])


def test_side_by_side_concatenates_and_matches_heights():
    a = np.zeros((10, 6, 3), np.uint8)
    b = np.full((5, 4), 1.0)  # float gray, half height: resized to height 10 (width 8)
    panel = side_by_side([a, b])
    assert panel.shape == (10, 6 + 8, 3)
    assert (panel[:, :6] == 0).all() and (panel[:, 6:] == 255).all()
    assert side_by_side([a, a], vertical=True).shape == (20, 6, 3)


def test_png16_round_trip_within_quantisation(tmp_path):
    rng = np.random.default_rng(0)
    d = rng.uniform(0.5, 80.0, (12, 20)).astype(np.float32)
    d[rng.random(d.shape) < 0.3] = 0.0
    path = write_depth_png16(tmp_path / "d.png", d)
    with Image.open(path) as im:
        assert im.mode.startswith("I")
        raw = np.array(im)
    assert raw.max() > 255  # really 16-bit
    back = read_depth_png16(path)
    assert back.dtype == np.float32
    np.testing.assert_array_equal(back == 0, d == 0)  # 0 stays invalid
    assert np.abs(back - d).max() <= 1 / 256
    Image.fromarray(np.zeros((4, 4, 3), np.uint8)).save(tmp_path / "rgb.png")
    with pytest.raises(DataFormatError, match="rgb.png"):
        read_depth_png16(tmp_path / "rgb.png")
    with pytest.raises(DataFormatError, match="nope.png"):
        read_depth_png16(tmp_path / "nope.png")


def test_write_video_reads_back_with_the_frame_count(tmp_path):
    frames = [np.full((33, 47, 3), 20 * i, np.uint8) for i in range(7)]  # odd size: padded to even
    n = write_video(iter(frames), tmp_path / "v.mp4", fps=5)
    assert n == 7
    reader = imageio.get_reader(str(tmp_path / "v.mp4"), format="FFMPEG")
    back = [frame for frame in reader]  # (list(reader) asks len(), which is inf for ffmpeg)
    reader.close()
    assert len(back) == 7
    assert back[0].shape == (34, 48, 3)
    assert abs(float(back[5].mean()) - 100) < 6  # content survives the lossy codec
    with pytest.raises(ValueError, match="shape"):
        write_video([frames[0], np.zeros((10, 10, 3), np.uint8)], tmp_path / "bad.mp4")


def test_tensorboard_panel_stacks_input_prediction_gt_error():
    image = torch.rand(3, 16, 24)
    pred = torch.tensor(_ramp()).float().nan_to_num(5.0).clamp(min=1.0)[None]
    gt = pred.clone()
    gt[:, :, :12] = 0.0
    panel = tensorboard_panel(image, pred, gt)
    assert panel.shape == (3, 64, 24) and panel.dtype == torch.float32
    assert 0.0 <= float(panel.min()) and float(panel.max()) <= 1.0
    torch.testing.assert_close(panel[:, :16], (image * 255).round() / 255, atol=1 / 255, rtol=0)
    # GT equals the prediction where valid: same colours (shared normalisation), zero error
    torch.testing.assert_close(panel[:, 32:48, 12:], panel[:, 16:32, 12:])
    assert float(panel[:, 32:48, :12].abs().max()) == 0.0  # no GT: black
    assert tensorboard_panel(image, pred, None).shape == (3, 32, 24)
