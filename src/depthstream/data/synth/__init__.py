"""The built-in scene renderer and its writers to the real dataset layouts.

:func:`synthesize` (behind ``depthstream synth``) renders sequences and writes them:

* ``driving`` -> a KITTI raw tree under ``out`` (date ``2011_09_26``, drives
  ``2011_09_26_drive_0001_sync`` ...; a sequence whose intrinsics differ from that date's
  goes to the next KITTI date), velodyne scans (:func:`~.velodyne.simulate_velodyne`) unless
  ``velodyne=False``, and monodepth2-style split files in ``out/splits``. With
  ``layout="kitti_stereo2015"`` also a KITTI 2015 tree in ``out/kitti_stereo2015`` made from
  the *test* sequences only (consecutive frame pairs ``(0, 1), (2, 3), ...``, one image id
  each), so stereo evaluation never sees training data. ``layout="cityscapes"`` writes the
  sequences as Cityscapes stereo snippets instead (``leftImg8bit`` / ``rightImg8bit`` /
  ``camera`` / ``disparity`` under ``train``, ``val`` and ``test`` folders, city
  ``synthville``; no LiDAR), for stereo pretraining as in the stereo paper's Table 2.
* ``endoscopy`` -> AF-SfMLearner's SCARED tree under ``out`` (``dataset<i>/keyframe1``,
  images numbered from 1) and endovis-style split files (tab separated) in ``out/splits``.

Splits hold out whole sequences (:func:`~.writers.holdout_splits`): the last for test, the
one before for val when there are three or more, every frame but each sequence's first and
last; with fewer, val and test are frame ranges (:func:`~.writers.holdout_note` says which). Sequence ``i`` is rendered with a seed drawn from ``numpy.random.SeedSequence(seed)``'s
``i``-th child, so the data depend only on ``seed`` and the sizes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from tqdm import tqdm

from depthstream.data.synth.velodyne import simulate_velodyne
from depthstream.data.synth.writers import (
    holdout_roles,
    holdout_splits,
    write_cityscapes,
    write_kitti_raw,
    write_kitti_stereo2015,
    write_scared,
    write_split_files,
)

SCENES = ("driving", "endoscopy")
LAYOUTS = {"driving": ("kitti_raw", "kitti_stereo2015", "cityscapes"), "endoscopy": ("scared",)}
CITYSCAPES_CITY = "synthville"  # the city folder of synthetic Cityscapes snippets
KITTI_DATES = ("2011_09_26", "2011_09_28", "2011_09_29", "2011_09_30", "2011_10_03")


def sequence_seeds(seed: int, sequences: int) -> list[int]:
    """One independent 32-bit render seed per sequence, from ``SeedSequence(seed).spawn``."""
    return [
        int(child.generate_state(1)[0]) for child in np.random.SeedSequence(seed).spawn(sequences)
    ]


def synthesize(
    scene: str,
    out: str | Path,
    sequences: int,
    frames: int,
    height: int,
    width: int,
    seed: int,
    layout: str | None = None,
    device: str = "cpu",
    progress: bool = True,
    velodyne: bool = True,
    gray: bool = True,
    speed: float | None = None,
    lowfreq_texture: float | None = None,
    rotation_scale: float | None = None,
) -> Path:
    """Render ``sequences`` sequences of ``frames`` frames at ``(height, width)`` and write
    them in ``layout`` (default: ``kitti_raw`` for driving, ``scared`` for endoscopy) under
    ``out``; see the module for the trees and splits. ``gray=False`` skips KITTI's grayscale
    cameras ``image_00`` / ``image_01`` (12-15 CPU-ms per frame at 192x640). ``speed``,
    ``lowfreq_texture``: driving only, ``rotation_scale``: endoscopy only, see
    :func:`~depthstream.data.synth.scenes.build_scene`.

    Returns:
        ``out``, the root to point the matching reader (or ``--data.root``) at.

    Raises:
        ValueError: for an unknown scene, a layout the scene cannot be written in, or sizes < 1.
    """
    layout = _checked_layout(scene, layout, sequences, frames, height, width)

    from depthstream.data.synth.renderer import render_sequence  # lazy: heavy, optional here

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    names: list[str] = []
    rendered = []
    date_K: list[tuple[str, np.ndarray]] = []
    options = (("speed", speed), ("lowfreq_texture", lowfreq_texture), ("rotation_scale", rotation_scale))
    scene_options = {k: v for k, v in options if v is not None}
    for i, render_seed in enumerate(
        tqdm(sequence_seeds(seed, sequences), desc=f"synth {scene}", disable=not progress)
    ):
        seq = render_sequence(
            scene, frames, height, width, render_seed, device=device, progress=False, **scene_options
        )
        names.append(
            _write_sequence(out, scene, layout, i, sequences, seq, date_K, velodyne, gray, device)
        )
        rendered.append(seq if layout == "kitti_stereo2015" else None)

    splits = holdout_splits(names, [frames] * sequences)
    if scene == "driving":
        write_split_files(out / "splits", splits)
    else:
        write_split_files(out / "splits", splits, frame_offset=1, separator="\t")

    if layout == "kitti_stereo2015":
        _write_stereo2015_tests(out, names, splits, rendered, frames)
    return out


def _checked_layout(
    scene: str, layout: str | None, sequences: int, frames: int, height: int, width: int
) -> str:
    """The layout to write (``layout`` or the scene's default) after checking the request.

    Raises:
        ValueError: an unknown scene, a layout the scene cannot be written in, or sizes < 1.
    """
    if scene not in SCENES:
        raise ValueError(f"Unknown scene {scene!r}; expected one of {', '.join(SCENES)}.")
    layout = layout or LAYOUTS[scene][0]
    if layout not in LAYOUTS[scene]:
        raise ValueError(
            f"A {scene} scene is written as {' or '.join(LAYOUTS[scene])}, not {layout!r}."
        )
    for name, value in (
        ("sequences", sequences),
        ("frames", frames),
        ("height", height),
        ("width", width),
    ):
        if value < 1:
            raise ValueError(f"{name} must be at least 1, got {value}.")
    if layout == "kitti_stereo2015" and frames < 2:
        raise ValueError("kitti_stereo2015 needs at least 2 frames per sequence.")
    return layout


def _kitti_date(date_K: list[tuple[str, np.ndarray]], K: np.ndarray) -> str:
    """The KITTI date of intrinsics ``K``: the one already given to equal intrinsics, else
    the next unused date of :data:`KITTI_DATES` (appended to ``date_K``)."""
    date = next((d for d, K_d in date_K if np.allclose(K_d, K)), None)
    if date is None:
        if len(date_K) == len(KITTI_DATES):
            raise ValueError("The renderer produced more distinct intrinsics than KITTI has dates.")
        date = KITTI_DATES[len(date_K)]
        date_K.append((date, np.asarray(K)))
    return date


def _write_sequence(
    out: Path,
    scene: str,
    layout: str,
    i: int,
    sequences: int,
    seq,
    date_K: list[tuple[str, np.ndarray]],
    velodyne: bool,
    gray: bool,
    device: str,
) -> str:
    """Write rendered sequence ``i`` (0-based) in ``layout`` under ``out``; returns its name
    in the split files (``<folder>/<city>/<city>_%06d``, ``<date>/<drive>`` or
    ``dataset<i>/keyframe1``)."""
    if layout == "cityscapes":
        folder = holdout_roles(sequences)[i]  # Cityscapes' split folders hold the splits out
        write_cityscapes(out, folder, CITYSCAPES_CITY, i + 1, seq)
        return f"{folder}/{CITYSCAPES_CITY}/{CITYSCAPES_CITY}_{i + 1:06d}"
    if scene == "driving":
        date = _kitti_date(date_K, seq.K)
        frames = len(seq.rgb)
        scans = (
            [simulate_velodyne(seq, f, device=device) for f in range(frames)] if velodyne else None
        )
        drive = write_kitti_raw(out, date, i + 1, seq, scans, gray=gray)
        return f"{date}/{drive.name}"
    write_scared(out, i + 1, 1, seq)
    return f"dataset{i + 1}/keyframe1"


def _write_stereo2015_tests(
    out: Path, names: list[str], splits: dict, rendered: list, frames: int
) -> None:
    """The KITTI 2015 tree ``out/kitti_stereo2015`` from the test sequences only: consecutive
    frame pairs ``(0, 1), (2, 3), ...``, one image id each."""
    test_sequences = sorted({names.index(e.sequence) for e in splits["test"]})
    image_id = 0
    for i in test_sequences:
        for f in range(0, frames - 1, 2):
            write_kitti_stereo2015(out / "kitti_stereo2015", image_id, rendered[i], frame=f)
            image_id += 1


__all__ = ["KITTI_DATES", "LAYOUTS", "SCENES", "sequence_seeds", "synthesize"]
