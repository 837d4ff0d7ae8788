"""FrameDataset / ClipDataset / splits on a tiny in-memory layout."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import depthstream.data.formats as formats
from depthstream.config import DataConfig
from depthstream.data import sample as S
from depthstream.data.augment import Augmenter
from depthstream.data.formats.base import DataFormatError, SplitEntry, StereoRig
from depthstream.data.sequences import (
    ClipDataset,
    FrameDataset,
    build_dataset,
    entries_for_sequences,
    split_sequences,
)
from depthstream.geometry import project

BASELINE = 0.54


def _pose(frame: int) -> np.ndarray:
    a = 0.05 * frame
    T = np.eye(4)
    T[:3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
    T[:3, 3] = [0.1 * frame, 0.0, 1.0 * frame]
    return T


class FakeLayout:
    """In-memory SequenceLayout: channel 0 encodes the frame (10·f), channel 1 the side."""

    def __init__(self, n_frames=None, h0=64, w0=192, stereo=True, poses=True, depth="sparse", seed=0):
        self.root = "/fake"
        self.n = n_frames or {"seq_a": 12, "seq_b": 7}
        self.h0, self.w0 = h0, w0
        self.has_stereo, self.has_poses, self.depth_kind = stereo, poses, depth
        self.rng = np.random.default_rng(seed)
        self._depth: dict = {}
        self.K = np.array([[100.0, 0, (w0 - 1) / 2], [0, 100.0, (h0 - 1) / 2], [0, 0, 1]])

    def sequences(self):
        return sorted(self.n)

    def num_frames(self, sequence):
        return self.n[sequence]

    def image(self, sequence, frame, side="l"):
        assert 0 <= frame < self.n[sequence], (sequence, frame)
        img = np.zeros((self.h0, self.w0, 3), np.uint8)
        img[..., 0] = 10 * frame
        img[..., 1] = 100 if side == "l" else 200
        img[..., 2] = np.random.default_rng(frame).integers(0, 150, (self.h0, self.w0))
        return img

    def intrinsics(self, sequence, side="l"):
        return self.K.copy()

    def depth(self, sequence, frame, side="l"):
        if self.depth_kind is None:
            return None
        key = (sequence, frame, side)
        if key not in self._depth:
            d = self.rng.uniform(1.0, 80.0, (self.h0, self.w0)).astype(np.float32)
            d[self.rng.random((self.h0, self.w0)) > 0.1] = 0.0  # ~10 % valid, like velodyne GT
            self._depth[key] = d
        return self._depth[key]

    def pose(self, sequence, frame):
        return _pose(frame) if self.has_poses else None

    def stereo(self, sequence):
        if not self.has_stereo:
            return None
        T = np.eye(4)
        T[0, 3] = -BASELINE
        return StereoRig(T_right_left=T, baseline=BASELINE)

    def split(self, name):
        if name == "missing":
            raise DataFormatError("split file '/fake/splits/missing_files.txt' is missing.")
        return [SplitEntry("seq_a", f, "l") for f in (1, 5, 11)] + [SplitEntry("seq_b", 3, "r")]


def _frame_code(image: torch.Tensor) -> float:
    return float(image[0].mean() * 255.0 / 10.0)


def test_resize_depth_nearest_keeps_original_values_and_images_in_range():
    layout = FakeLayout()
    ds = FrameDataset(layout, [SplitEntry("seq_a", 2)], height=32, width=96)
    s = ds[0]
    orig = layout.depth("seq_a", 2)
    d = s[S.DEPTH]
    assert d.shape == (1, 32, 96) and s[S.IMAGE].shape == (3, 32, 96)
    got = d[d > 0].numpy()
    assert got.size > 10
    # nearest: every resized value is an original valid value (bilinear would blend with zeros)
    assert np.isin(got, orig[orig > 0]).all()
    # and exactly the pixel centres (2i+1, 2j+1) for a factor-2 downscale (nearest-exact)
    np.testing.assert_array_equal(d[0].numpy(), orig[1::2, 1::2])
    assert 0.0 <= float(s[S.IMAGE].min()) and float(s[S.IMAGE].max()) <= 1.0


@pytest.mark.parametrize("factor", [2, 3])
def test_scaled_intrinsics_project_onto_the_resized_depth_pixel(factor):
    h, w = 32, 96
    layout = FakeLayout(h0=h * factor, w0=w * factor, depth=None)
    # a 3D point projecting onto the centre of native pixel (u0, v0) that the resize keeps
    i, j = 20, 10
    u0, v0 = factor * i + factor // 2, factor * j + factor // 2
    z = 7.5
    K0 = layout.K
    X = np.array([(u0 - K0[0, 2]) * z / K0[0, 0], (v0 - K0[1, 2]) * z / K0[1, 1], z])
    sparse = np.zeros((layout.h0, layout.w0), np.float32)
    sparse[v0, u0] = z
    layout.depth_kind = "given"
    layout._depth[("seq_a", 3, "l")] = sparse
    s = FrameDataset(layout, [SplitEntry("seq_a", 3)], height=h, width=w)[0]
    uv, zz = project(torch.tensor(X, dtype=torch.float32).view(1, 3, 1), s[S.INTRINSICS][None])
    u, v = uv[0, :, 0].tolist()
    assert abs(u - i) < 0.5 and abs(v - j) < 0.5
    assert float(s[S.DEPTH][0, round(v), round(u)]) == pytest.approx(z)
    assert int((s[S.DEPTH] > 0).sum()) == 1
    # principal point follows the pixel-centre convention exactly
    assert float(s[S.INTRINSICS][0, 2]) == pytest.approx((K0[0, 2] + 0.5) / factor - 0.5)
    assert float(s[S.INTRINSICS][0, 0]) == pytest.approx(K0[0, 0] / factor)


def test_context_frames_and_poses_are_the_offset_frames():
    layout = FakeLayout()
    ds = FrameDataset(layout, [SplitEntry("seq_a", 5)], 32, 96, frame_offsets=(0, -1, 1, 2))
    s = ds[0]
    assert s[S.CONTEXT].shape == (3, 3, 32, 96)
    assert _frame_code(s[S.IMAGE]) == pytest.approx(5, abs=1e-3)
    assert [round(_frame_code(c), 3) for c in s[S.CONTEXT]] == [4, 6, 7]
    np.testing.assert_allclose(s[S.POSE].numpy(), _pose(5), atol=1e-6)
    for c, o in zip(s[S.CONTEXT_POSES], (-1, 1, 2), strict=True):
        np.testing.assert_allclose(c.numpy(), _pose(5 + o), atol=1e-6)
    assert s[S.SEQUENCE] == "seq_a" and s[S.FRAME_INDEX] == 5


def test_entries_whose_context_leaves_the_sequence_are_skipped():
    layout = FakeLayout()
    entries = [SplitEntry("seq_a", f) for f in (0, 1, 10, 11)]
    ds = FrameDataset(layout, entries, 32, 96, frame_offsets=(0, -1, 1))
    assert [e.frame for e in ds.entries] == [1, 10]
    assert [e.frame for e in ds.skipped] == [0, 11]
    with pytest.raises(DataFormatError, match="seq_a 12"):
        FrameDataset(layout, [SplitEntry("seq_a", 12)], 32, 96)


def test_stereo_keys_and_right_side_swaps_views():
    layout = FakeLayout()
    left = FrameDataset(layout, [SplitEntry("seq_a", 4, "l")], 32, 96, stereo=True)[0]
    assert float(left[S.IMAGE][1].mean()) == pytest.approx(100 / 255, abs=1e-5)
    assert float(left[S.IMAGE_RIGHT][1].mean()) == pytest.approx(200 / 255, abs=1e-5)
    assert float(left[S.T_RIGHT_LEFT][0, 3]) == pytest.approx(-BASELINE)
    assert float(left[S.BASELINE]) == pytest.approx(BASELINE)
    right = FrameDataset(layout, [SplitEntry("seq_a", 4, "r")], 32, 96, stereo=True)[0]
    assert float(right[S.IMAGE][1].mean()) == pytest.approx(200 / 255, abs=1e-5)
    assert float(right[S.IMAGE_RIGHT][1].mean()) == pytest.approx(100 / 255, abs=1e-5)
    np.testing.assert_allclose((right[S.T_RIGHT_LEFT] @ left[S.T_RIGHT_LEFT]).numpy(), np.eye(4), atol=1e-6)
    # the right camera's pose: T_world_left @ T_left_right (0.54 m along the camera's x)
    expected = _pose(4) @ np.linalg.inv(layout.stereo("seq_a").T_right_left)
    np.testing.assert_allclose(right[S.POSE].numpy(), expected, atol=1e-5)


def test_stereo_without_rig_is_a_clear_error():
    with pytest.raises(DataFormatError, match="seq_a"):
        FrameDataset(FakeLayout(stereo=False), [SplitEntry("seq_a", 1)], 32, 96, stereo=True)


def test_full_res_depth_and_no_gt_layouts():
    layout = FakeLayout()
    s = FrameDataset(layout, [SplitEntry("seq_a", 1)], 32, 96, full_res_depth=True)[0]
    np.testing.assert_array_equal(s[S.DEPTH_FULL][0].numpy(), layout.depth("seq_a", 1))
    with pytest.raises(ValueError, match="full_res_depth"):
        FrameDataset(layout, [SplitEntry("seq_a", 1)], 32, 96, full_res_depth=True, augment=Augmenter())
    bare = FrameDataset(FakeLayout(depth=None, poses=False), [SplitEntry("seq_a", 1)], 32, 96)[0]
    assert S.DEPTH not in bare and S.POSE not in bare


def test_clip_dataset_yields_consecutive_non_overlapping_clips():
    layout = FakeLayout()
    ds = ClipDataset(layout, ["seq_a", "seq_b"], clip_length=3, height=32, width=96)
    assert ds.clips == [("seq_a", 0), ("seq_a", 3), ("seq_a", 6), ("seq_a", 9), ("seq_b", 0), ("seq_b", 3)]
    clip = ds[1]
    assert clip[S.IMAGE].shape == (3, 3, 32, 96) and clip[S.DEPTH].shape == (3, 1, 32, 96)
    assert clip[S.INTRINSICS].shape == (3, 3, 3) and clip[S.POSE].shape == (3, 4, 4)
    assert clip[S.FRAME_INDEX] == [3, 4, 5] and clip[S.SEQUENCE] == "seq_a"
    assert [round(_frame_code(im), 3) for im in clip[S.IMAGE]] == [3, 4, 5]
    assert len(ClipDataset(layout, ["seq_a"], clip_length=4, height=32, width=96, stride=2)) == 5


def test_clip_gets_identical_jitter_on_every_frame():
    layout = FakeLayout()
    plain = ClipDataset(layout, ["seq_a"], clip_length=4, height=32, width=96)
    aug = Augmenter(flip_prob=0.0, brightness=0.2, contrast=0, saturation=0, hue=0, jitter_prob=1.0, seed=3)
    jittered = ClipDataset(layout, ["seq_a"], clip_length=4, height=32, width=96, augment=aug)
    ratios = []
    for index in range(3):
        a, b = jittered[index], plain[index]
        r = a[S.IMAGE] / b[S.IMAGE].clamp(min=1e-6)
        mask = b[S.IMAGE] > 0.05
        per_frame = [float(r[t][mask[t]].mean()) for t in range(4)]
        assert max(per_frame) - min(per_frame) < 1e-5  # same factor on every frame of the clip
        assert float((r[mask] - per_frame[0]).abs().max()) < 1e-4  # a pure brightness scale
        torch.testing.assert_close(a["image_raw"], b[S.IMAGE])
        ratios.append(per_frame[0])
    assert max(ratios) - min(ratios) > 1e-3  # but different clips draw different factors
    assert all(0.8 <= r <= 1.2 for r in ratios)
    torch.testing.assert_close(jittered[1][S.IMAGE], jittered[1][S.IMAGE])  # reproducible


def test_split_sequences_is_a_deterministic_partition():
    names = [f"2011_09_26/drive_{i:04d}" for i in range(32)]
    train, val = split_sequences(names, val_count=5, seed=7)
    assert len(train) == 27 and len(val) == 5
    assert sorted(train + val) == sorted(names) and not set(train) & set(val)
    assert split_sequences(list(reversed(names)), 5, 7) == (train, val)
    assert split_sequences(names, 5, 8)[1] != val
    with pytest.raises(ValueError):
        split_sequences(names, 33, 0)


def test_entries_for_sequences_keeps_frames_with_all_offsets():
    entries = entries_for_sequences(FakeLayout(), ["seq_b"], frame_offsets=(0, -1, 1))
    assert [e.frame for e in entries] == [1, 2, 3, 4, 5]
    assert all(e.sequence == "seq_b" and e.side == "l" for e in entries)


def test_build_dataset_picks_frames_or_clips_and_augments_only_in_training(monkeypatch):
    layout = FakeLayout()
    calls = []

    def fake_open_layout(fmt, root, **kwargs):
        calls.append((fmt, root, kwargs))
        return layout

    monkeypatch.setattr(formats, "open_layout", fake_open_layout, raising=False)
    cfg = DataConfig(root="/fake", height=32, width=96, frame_offsets=[0])
    train = build_dataset(cfg, "train", train=True)
    assert isinstance(train, FrameDataset) and train.augment is not None
    assert [(e.sequence, e.frame) for e in train.entries][:3] == [("seq_a", 1), ("seq_a", 5), ("seq_a", 11)]
    assert calls[0][0] == "kitti_raw" and calls[0][2]["depth_source"] == "proj_depth"
    val = build_dataset(cfg, "val", train=False)
    assert val.augment is None
    cfg.sequence_length = 3
    clips = build_dataset(cfg, "train", train=True)
    assert isinstance(clips, ClipDataset) and {c[0] for c in clips.clips} == {"seq_a", "seq_b"}
    cfg.sequence_length = 1
    with pytest.warns(UserWarning, match="every frame"):
        everything = build_dataset(cfg, "missing", train=False)
    assert len(everything) == 12 + 7
    cfg.split_dir = "/fake/splits"
    with pytest.raises(DataFormatError, match="missing_files"):
        build_dataset(cfg, "missing", train=False)
