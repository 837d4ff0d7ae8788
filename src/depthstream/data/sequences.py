"""Datasets that cut samples from any :class:`~depthstream.data.formats.base.SequenceLayout`.

* :class:`FrameDataset` — one sample per split entry: the target frame, optional context
  frames (``frame_offsets``, e.g. ``(0, -1, 1)`` for monocular training), the stereo pair,
  GT depth and poses (the sample dict of :mod:`depthstream.data.sample`).
* :class:`ClipDataset` — non-overlapping clips of ``T`` consecutive frames (the recurrent
  paper: "We divide sequences into small sub-sequences of 10 frames long"), every tensor
  stacked with a leading ``T`` dimension, one augmentation draw for the whole clip.

Resizing: images bilinear with antialiasing (``torch.nn.functional.interpolate``), GT depth
with ``nearest-exact`` so sparse LiDAR depth is never blurred (every resized value is one of
the original values) and pixel centres stay consistent with
:func:`depthstream.geometry.scale_intrinsics` (``u' = (u + 0.5) s - 0.5``).

Entries whose context frames fall outside their sequence are **skipped** at construction
(not clamped: a clamped context frame would be the target itself and teach a zero motion);
they are listed in ``dataset.skipped``. A frame outside its sequence is a broken split file
and raises :class:`~depthstream.data.formats.base.DataFormatError`.

Side ``"r"`` entries (monodepth2 split files) use the right image as the target; with
``stereo=True`` ``image_right`` then holds the *other* (left) view and ``T_right_left`` is the
inverted rig transform, i.e. always "target camera → other camera"; poses become the right
camera's, ``T_world_left · T_left_right``.

Extra keys beyond :mod:`depthstream.data.sample`: ``depth_right`` ``(1, H, W)`` (GT of the
other view; loaded for stereo samples that an augmenter may swap, see
:mod:`depthstream.data.augment`) and the augmenter's ``*_raw`` copies.
"""

from __future__ import annotations

import random
import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor
from torch.utils.data import Dataset

from depthstream.core.images import image_to_tensor, resize_antialiased
from depthstream.data import sample as S
from depthstream.data.augment import DEPTH_RIGHT, Augmenter
from depthstream.data.formats.base import DataFormatError, SequenceLayout, SplitEntry
from depthstream.geometry import invert_transform, scale_intrinsics


def resize_image(image: np.ndarray, height: int, width: int) -> Tensor:
    """``(H0, W0, 3)`` uint8 RGB → ``(3, H, W)`` float32 in [0, 1], bilinear with antialiasing."""
    return resize_antialiased(image_to_tensor(image)[None], (height, width), clamp=True)[0]


def resize_depth(depth: np.ndarray, height: int, width: int) -> Tensor:
    """``(H0, W0)`` depth → ``(1, H, W)`` float32 by ``nearest-exact`` (never blurs sparse GT)."""
    if depth.ndim != 2:
        raise ValueError(f"expected an (H, W) depth map, got shape {depth.shape}.")
    t = torch.from_numpy(np.ascontiguousarray(depth, dtype=np.float32))[None]
    if t.shape[1:] == (height, width):
        return t
    return F.interpolate(t[None], size=(height, width), mode="nearest-exact")[0]


def _as_tensor(array: np.ndarray) -> Tensor:
    return torch.tensor(np.asarray(array, dtype=np.float32))


class _FrameLoader:
    """Reads one (unaugmented) single-frame sample; shared by both datasets."""

    def __init__(
        self,
        layout: SequenceLayout,
        height: int,
        width: int,
        frame_offsets: Sequence[int],
        stereo: bool,
        full_res_depth: bool,
        other_depth: bool,
    ) -> None:
        if height <= 0 or width <= 0:
            raise ValueError(f"height and width must be positive, got {height}x{width}.")
        self.layout = layout
        self.height, self.width = int(height), int(width)
        self.frame_offsets = tuple(int(o) for o in frame_offsets)
        self.context_offsets = tuple(o for o in self.frame_offsets if o != 0)
        self.stereo = bool(stereo)
        self.full_res_depth = bool(full_res_depth)
        self.other_depth = bool(other_depth) and self.stereo
        self.has_depth = False
        self.no_depth_reason = ""
        self.has_pose = False
        self._num_frames: dict[str, int] = {}

    def num_frames(self, sequence: str) -> int:
        if sequence not in self._num_frames:
            self._num_frames[sequence] = int(self.layout.num_frames(sequence))
        return self._num_frames[sequence]

    def offsets_inside(self, sequence: str, frame: int) -> bool:
        n = self.num_frames(sequence)
        return all(0 <= frame + o < n for o in (0, *self.frame_offsets))

    def check_sequence(self, sequence: str, side: str) -> None:
        if side not in ("l", "r"):
            raise DataFormatError(f"split side must be 'l' or 'r', got {side!r} for sequence '{sequence}'.")
        if (self.stereo or side == "r") and self.layout.stereo(sequence) is None:
            why = "stereo=True" if self.stereo else "a right-camera ('r') split entry"
            raise DataFormatError(
                f"{why} needs a stereo rig, but sequence '{sequence}' in '{self.layout.root}' has none."
            )

    def probe(self, sequence: str, frame: int) -> None:
        """Decide from the first frame whether the layout has GT depth and poses.

        A layout whose depth folder is missing altogether (a KITTI raw download without the
        annotated depth, SCARED keyframes without ``groundtruth/``) has no GT: ``has_depth`` is
        False and ``no_depth_reason`` keeps the reader's sentence, so an objective that needs GT
        can say why it has none; self-supervised objectives train without it.
        """
        try:
            self.has_depth = self.layout.depth(sequence, frame, "l") is not None
        except DataFormatError as err:
            self.has_depth, self.no_depth_reason = False, str(err)
        self.has_pose = self.layout.pose(sequence, frame) is not None

    def _depth(self, sequence: str, frame: int, side: str, shape: tuple[int, int]) -> np.ndarray:
        d = self.layout.depth(sequence, frame, side)
        return np.zeros(shape, dtype=np.float32) if d is None else d

    def _pose(self, sequence: str, frame: int, T_left_target: Tensor | None) -> Tensor:
        pose = self.layout.pose(sequence, frame)
        if pose is None:
            raise DataFormatError(
                f"sequence '{sequence}' in '{self.layout.root}' has no pose for frame {frame} "
                "although it has poses for other frames."
            )
        T = _as_tensor(pose)
        return T if T_left_target is None else T @ T_left_target

    def load(self, sequence: str, frame: int, side: str = "l") -> dict[str, Any]:
        h, w = self.height, self.width
        raw = self.layout.image(sequence, frame, side)
        h0, w0 = raw.shape[:2]
        out: dict[str, Any] = {S.IMAGE: resize_image(raw, h, w)}
        K = _as_tensor(self.layout.intrinsics(sequence, side))
        out[S.INTRINSICS] = scale_intrinsics(K, w / w0, h / h0)
        if self.has_depth:
            d = self._depth(sequence, frame, side, (h0, w0))
            out[S.DEPTH] = resize_depth(d, h, w)
            if self.full_res_depth:
                out[S.DEPTH_FULL] = torch.from_numpy(np.asarray(d, dtype=np.float32))[None]
        T_left_target = None
        if self.stereo or side == "r":
            rig = self.layout.stereo(sequence)
            T_rl = _as_tensor(rig.T_right_left)
            T_lr = invert_transform(T_rl[None])[0]
            T_left_target = None if side == "l" else T_lr
        if self.stereo:
            other = "r" if side == "l" else "l"
            out[S.IMAGE_RIGHT] = resize_image(self.layout.image(sequence, frame, other), h, w)
            out[S.T_RIGHT_LEFT] = T_rl if side == "l" else T_lr
            out[S.BASELINE] = torch.tensor(float(rig.baseline), dtype=torch.float32)
            if self.other_depth and self.has_depth:
                out[DEPTH_RIGHT] = resize_depth(self._depth(sequence, frame, other, (h0, w0)), h, w)
        if self.context_offsets:
            out[S.CONTEXT] = torch.stack(
                [resize_image(self.layout.image(sequence, frame + o, side), h, w) for o in self.context_offsets]
            )
        if self.has_pose:
            out[S.POSE] = self._pose(sequence, frame, T_left_target)
            if self.context_offsets:
                out[S.CONTEXT_POSES] = torch.stack(
                    [self._pose(sequence, frame + o, T_left_target) for o in self.context_offsets]
                )
        out[S.SEQUENCE] = sequence
        out[S.FRAME_INDEX] = int(frame)
        return out


def _check_augment(augment: Augmenter | None, full_res_depth: bool) -> None:
    if augment is not None and full_res_depth:
        raise ValueError(
            "full_res_depth is evaluation ground truth and is never augmented; "
            "use augment=None for evaluation datasets."
        )


class FrameDataset(Dataset):
    """One sample per split entry, resized to ``(height, width)`` (keys: :mod:`depthstream.data.sample`).

    Args:
        layout: any :class:`SequenceLayout`.
        entries: split entries (``layout.split(name)`` or :func:`entries_for_sequences`).
        height, width: training resolution ``(H, W)``.
        frame_offsets: target offset 0 plus context offsets, e.g. ``(0, -1, 1)``; entries whose
            context falls outside the sequence are skipped (listed in ``self.skipped``).
        stereo: add ``image_right``, ``T_right_left``, ``baseline`` (the layout must have a rig).
        augment: training augmentation applied after resizing, or None.
        full_res_depth: also return native-resolution GT as ``depth_full`` (evaluation only).
    """

    def __init__(
        self,
        layout: SequenceLayout,
        entries: list[SplitEntry],
        height: int,
        width: int,
        frame_offsets: Sequence[int] = (0,),
        stereo: bool = False,
        augment: Augmenter | None = None,
        full_res_depth: bool = False,
    ) -> None:
        _check_augment(augment, full_res_depth)
        other_depth = augment is not None and augment.flip_prob > 0 and augment.swap_stereo
        self.loader = _FrameLoader(layout, height, width, frame_offsets, stereo, full_res_depth, other_depth)
        self.augment = augment
        self.epoch = 0
        self.entries: list[SplitEntry] = []
        self.skipped: list[SplitEntry] = []
        checked: set[tuple[str, str]] = set()
        for e in entries:
            if (e.sequence, e.side) not in checked:
                self.loader.check_sequence(e.sequence, e.side)
                checked.add((e.sequence, e.side))
            n = self.loader.num_frames(e.sequence)
            if not 0 <= e.frame < n:
                raise DataFormatError(
                    f"split entry '{e.sequence} {e.frame} {e.side}' lies outside its sequence "
                    f"({n} frames) in '{layout.root}'."
                )
            (self.entries if self.loader.offsets_inside(e.sequence, e.frame) else self.skipped).append(e)
        if self.entries:
            self.loader.probe(self.entries[0].sequence, self.entries[0].frame)

    def set_epoch(self, epoch: int) -> None:
        """Change the augmentation draw per epoch (call before each epoch's DataLoader loop)."""
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.entries)

    def __getitem__(self, index: int) -> dict[str, Any]:
        e = self.entries[index]
        sample = self.loader.load(e.sequence, e.frame, e.side)
        if self.augment is not None:
            sample = self.augment(sample, self.augment.generator_for(index, self.epoch))
        return sample


class ClipDataset(Dataset):
    """Clips of ``clip_length`` consecutive frames, stacked with a leading ``T`` dimension.

    Clips start every ``stride`` frames (default ``clip_length``: non-overlapping, the recurrent
    paper's 10-frame sub-sequences); a trailing remainder shorter than a clip is dropped.
    ``frame_index`` is the list of the ``T`` frame indices; ``sequence`` a string. One
    augmentation draw is applied to every frame of a clip.

    Args:
        layout: any :class:`SequenceLayout`.
        sequences: sequence names to cut.
        clip_length: ``T``.
        height, width: training resolution.
        stride: frames between clip starts.
        augment: training augmentation, or None.
        frame_offsets, stereo, full_res_depth: per-frame options as in :class:`FrameDataset`.
    """

    def __init__(
        self,
        layout: SequenceLayout,
        sequences: list[str],
        clip_length: int = 10,
        height: int = 192,
        width: int = 640,
        stride: int | None = None,
        augment: Augmenter | None = None,
        frame_offsets: Sequence[int] = (0,),
        stereo: bool = False,
        full_res_depth: bool = False,
    ) -> None:
        if clip_length < 1:
            raise ValueError(f"clip_length must be at least 1, got {clip_length}.")
        stride = clip_length if stride is None else int(stride)
        if stride < 1:
            raise ValueError(f"stride must be at least 1, got {stride}.")
        _check_augment(augment, full_res_depth)
        other_depth = augment is not None and augment.flip_prob > 0 and augment.swap_stereo
        self.loader = _FrameLoader(layout, height, width, frame_offsets, stereo, full_res_depth, other_depth)
        self.clip_length = int(clip_length)
        self.stride = stride
        self.augment = augment
        self.epoch = 0
        self.clips: list[tuple[str, int]] = []
        lo = min((0, *self.loader.frame_offsets))
        hi = max((0, *self.loader.frame_offsets))
        for seq in sequences:
            self.loader.check_sequence(seq, "l")
            n = self.loader.num_frames(seq)
            for start in range(-lo, n - hi - self.clip_length + 1, stride):
                self.clips.append((seq, start))
        if self.clips:
            self.loader.probe(*self.clips[0])

    def set_epoch(self, epoch: int) -> None:
        """Change the augmentation draw per epoch."""
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.clips)

    def __getitem__(self, index: int) -> dict[str, Any]:
        seq, start = self.clips[index]
        frames = [self.loader.load(seq, start + t, "l") for t in range(self.clip_length)]
        if self.augment is not None:
            params = self.augment.sample_params(self.augment.generator_for(index, self.epoch))
            frames = [self.augment.apply(f, params) for f in frames]
        out: dict[str, Any] = {}
        for key, value in frames[0].items():
            if isinstance(value, Tensor):
                out[key] = torch.stack([f[key] for f in frames])
        out[S.SEQUENCE] = seq
        out[S.FRAME_INDEX] = [f[S.FRAME_INDEX] for f in frames]
        return out


def split_sequences(sequences: list[str], val_count: int, seed: int) -> tuple[list[str], list[str]]:
    """Split whole sequences into train / val (the recurrent paper: 32 → 27 train + 5 val).

    Deterministic for a given ``seed`` (``random.Random(seed).shuffle`` of the sorted names);
    both lists are returned sorted.

    Raises:
        ValueError: duplicate names or ``val_count`` outside ``[0, len(sequences)]``.
    """
    names = sorted(sequences)
    if len(set(names)) != len(names):
        raise ValueError("split_sequences got duplicate sequence names.")
    if not 0 <= val_count <= len(names):
        raise ValueError(f"val_count must be between 0 and {len(names)}, got {val_count}.")
    shuffled = list(names)
    random.Random(seed).shuffle(shuffled)
    val = sorted(shuffled[:val_count])
    train = sorted(shuffled[val_count:])
    return train, val


def entries_for_sequences(
    layout: SequenceLayout, sequences: list[str], frame_offsets: Sequence[int] = (0,), side: str = "l"
) -> list[SplitEntry]:
    """Every frame of ``sequences`` whose offset frames all exist, as split entries (no split file)."""
    offsets = (0, *frame_offsets)
    out = []
    for seq in sequences:
        n = int(layout.num_frames(seq))
        out += [SplitEntry(seq, f, side) for f in range(n) if all(0 <= f + o < n for o in offsets)]
    return out


def build_dataset(
    data_cfg: Any, split: str, train: bool, seed: int = 0, full_res_depth: bool = False
) -> FrameDataset | ClipDataset:
    """The dataset a :class:`depthstream.config.DataConfig` describes, for split ``split``.

    Opens the layout with ``depthstream.data.formats.open_layout``, reads ``layout.split(split)``
    and builds a :class:`FrameDataset` (``sequence_length == 1``) or a :class:`ClipDataset` of
    the split's sequences (``sequence_length > 1``, non-overlapping clips). Augmentation only
    when ``train`` and ``data_cfg.augment.enabled``. With no ``split_dir`` configured and no
    split file in the layout, every frame of every sequence is used (with a warning).
    A ``data_cfg.layout_args`` mapping, when the config has one, is passed on to ``open_layout``
    (reader-specific options such as the video reader's ``intrinsics``).
    """
    from depthstream.data.formats import open_layout

    extra = dict(getattr(data_cfg, "layout_args", None) or {})  # e.g. video intrinsics, when configured
    layout = open_layout(
        data_cfg.format, data_cfg.root, depth_source=data_cfg.depth_source,
        split_dir=data_cfg.split_dir or None, **extra,
    )
    offsets = tuple(data_cfg.frame_offsets)
    try:
        entries = layout.split(split)
    except DataFormatError:
        if data_cfg.split_dir:
            raise
        warnings.warn(
            f"no '{split}' split file for '{data_cfg.root}'; using every frame of every sequence.",
            stacklevel=2,
        )
        entries = entries_for_sequences(layout, layout.sequences(), offsets)
    augment = (
        Augmenter.from_config(data_cfg.augment, seed=seed) if train and data_cfg.augment.enabled else None
    )
    h, w = data_cfg.height, data_cfg.width
    if data_cfg.sequence_length <= 1:
        return FrameDataset(layout, entries, h, w, offsets, data_cfg.stereo, augment, full_res_depth)
    sequences = list(dict.fromkeys(e.sequence for e in entries))
    return ClipDataset(
        layout, sequences, data_cfg.sequence_length, h, w, augment=augment,
        frame_offsets=offsets, stereo=data_cfg.stereo, full_res_depth=full_res_depth,
    )
