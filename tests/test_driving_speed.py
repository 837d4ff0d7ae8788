"""The driving renderer's options of issue 17 (``depthstream synth --speed`` and
``--lowfreq-texture``): the defaults render the standard street bit for bit, another speed
is the same drive sampled at another frame rate (moving cars included), and the
low-frequency texture changes the colours only."""

from __future__ import annotations

import numpy as np
import pytest

from depthstream.cli import main
from depthstream.data.synth.driving import DrivingScene
from depthstream.data.synth.driving_layout import LANE_X, trajectory
from depthstream.data.synth.renderer import render_sequence


def _standard_drive(rng: np.random.Generator, num_frames: int) -> np.ndarray:
    """The drive's z before the option existed: 1.0 + 0.3 sin(2 pi f / period + phase) m per
    frame, period and phase drawn from ``rng`` in that order."""
    f = np.arange(num_frames + 1)
    period = rng.uniform(30.0, 80.0)
    speed = 1.0 + 0.3 * np.sin(2 * np.pi * f / period + rng.uniform(0, 2 * np.pi))
    return np.concatenate([[0.0], np.cumsum(speed[:-1])])[:num_frames]


def test_default_trajectory_is_the_standard_drive():
    for seed in (0, 5):
        z, _, _ = trajectory(np.random.default_rng(seed), 40)
        z_one, _, _ = trajectory(np.random.default_rng(seed), 40, speed=1.0)
        expected = _standard_drive(np.random.default_rng(seed), 40)
        assert np.array_equal(z, expected) and np.array_equal(z_one, expected)


def test_default_speed_renders_bit_identical_frames():
    a = render_sequence("driving", 3, 16, 40, seed=4)
    b = render_sequence("driving", 3, 16, 40, seed=4, speed=1.0, lowfreq_texture=0.0)
    for name in ("rgb", "depth", "rgb_right", "depth_right", "poses"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


def test_lowfreq_texture_changes_the_colours_only():
    a = render_sequence("driving", 2, 32, 80, seed=4)
    b = render_sequence("driving", 2, 32, 80, seed=4, lowfreq_texture=0.3)
    assert np.array_equal(a.depth, b.depth) and np.array_equal(a.poses, b.poses)
    diff = np.abs(a.rgb.astype(np.int16) - b.rgb.astype(np.int16))
    assert diff.mean() > 3.0  # a visible pattern, not rounding
    # the pattern is low-frequency: neighbouring pixels change alike
    change = b.rgb.astype(np.float64).mean(-1) - a.rgb.astype(np.float64).mean(-1)
    assert np.corrcoef(change[:, :, 1:].ravel(), change[:, :, :-1].ravel())[0, 1] > 0.5


def test_half_speed_is_the_drive_at_twice_the_frame_rate():
    n = 20
    z1, x1, _ = trajectory(np.random.default_rng(3), n)
    zh, xh, _ = trajectory(np.random.default_rng(3), 2 * n, speed=0.5)
    # the step from frame 2k at half speed is half the standard step from frame k
    assert np.allclose(np.diff(zh)[::2][: n - 1], 0.5 * np.diff(z1), rtol=1e-12, atol=0)
    # the lane weave is the same function of the distance driven
    assert np.allclose(np.interp(z1[5:15], zh, xh), x1[5:15], atol=5e-4)
    assert np.all(np.abs(xh - LANE_X) < 0.6)
    # moving cars: same cars, speeds in m per frame halved
    full, half = DrivingScene(seed=3, num_frames=n), DrivingScene(seed=3, num_frames=n, speed=0.5)
    for sign in (-1, 1):  # oncoming, then ahead: each list is generated front to back
        v_full = [c[2] for c in full._cars if np.sign(c[2]) == sign]
        v_half = [c[2] for c in half._cars if np.sign(c[2]) == sign]
        k = min(len(v_full), len(v_half))
        assert k >= 2 and np.allclose(v_half[:k], 0.5 * np.array(v_full[:k]), rtol=1e-12)


@pytest.mark.parametrize(
    "argv",
    [
        ["synth", "--out", "/tmp/x", "--speed", "0"],
        ["synth", "--out", "/tmp/x", "--scene", "endoscopy", "--speed", "0.5"],
        ["synth", "--out", "/tmp/x", "--lowfreq-texture", "1.5"],
        ["synth", "--out", "/tmp/x", "--scene", "endoscopy", "--lowfreq-texture", "0.3"],
    ],
)
def test_bad_driving_option_is_one_sentence(argv, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert argv[-2] in err and len(err.splitlines()) == 1 and "Traceback" not in err, err
