"""Every shipped config (every table row) trains: one step at a tiny resolution on the shared
synthetic trees, validation, checkpoints that rebuild the model; the self-supervised configs
also on the same trees without ground truth, where the photometric error picks best.pt.

Without ground truth: every monocular and endoscopic row, and one stereo row per table
(the stereo rows differ in their encoders, not in how they are validated: the GT-less path is
the stereo objective's photometric score, the same code for each of them).

Underscore-prefixed files (``_base.yaml``, ``_aspp.yaml``, ``_clips.yaml``) are partials that
the rows inherit (``base:``), not rows of their own: every one of them is trained through its rows.

Run directories go to ``/dev/shm`` when it exists (a ResNet-50 stereo checkpoint with Adam's
state is ~0.7 GB; tmpfs writes it in a fraction of the time a disk takes) and are removed
after each config.
"""

from __future__ import annotations

import json
import math
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
import torch

from depthstream.config import load_config
from depthstream.training.run import train_experiment

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
ROWS = sorted(p.relative_to(CONFIGS).as_posix() for p in CONFIGS.rglob("*.yaml") if not p.name.startswith("_"))
STEREO_PER_TABLE = {"stereo/t1_godard_os64.yaml", "stereo/d2_os16_aspp_1-2-3-4.yaml", "stereo/d4_block1_aspp_1-6-12-18.yaml",
                    "stereo/d5_os16_rates_1-2-1-2.yaml", "stereo/t2_ours_b.yaml"}
# rows whose best.pt is also rebuilt by DepthPredictor and run (one per family: each rebuild costs a
# model construction, ~1 s of CPU for the ResNet-50 rows)
REBUILT = {"quickstart.yaml", "monodepth2_driving.yaml", "endo_full.yaml", "recurrent/convgru_weights_mod3.yaml",
           "recurrent/convlstm.yaml", *STEREO_PER_TABLE}
SELF_SUPERVISED = [
    r for r in ROWS
    if load_config(CONFIGS / r).objective.name in ("monocular", "endoscopic") or r in STEREO_PER_TABLE
]


@pytest.fixture
def run_dir():
    """A scratch run directory on tmpfs where available, removed afterwards."""
    base = "/dev/shm" if Path("/dev/shm").is_dir() else None
    path = Path(tempfile.mkdtemp(prefix="ds_cfg_", dir=base))
    yield path
    shutil.rmtree(path, ignore_errors=True)


@pytest.fixture(scope="module")
def baseline_checkpoint(synth_kitti, tmp_path_factory):
    """The recurrent Baseline row trained for one step: the "+ weights" rows preload it."""
    out = tmp_path_factory.mktemp("baseline_ckpt")
    cfg = load_config(CONFIGS / "recurrent" / "baseline.yaml", _tiny("recurrent/baseline.yaml", synth_kitti, out, None))
    return train_experiment(cfg) / "best.pt"


def _tiny(row: str, root: Path, out: Path, init_from: Path | None) -> list[str]:
    """Overrides that shrink a config to one step at a tiny size (its model unchanged)."""
    cfg = load_config(CONFIGS / row)
    scared = cfg.data.format == "scared"
    stride64 = int(cfg.model.encoder_args.get("output_stride", 32)) == 64
    height, width = (96, 96) if stride64 else (64, 64)  # the smallest sizes the output strides take
    clips = cfg.data.sequence_length > 1
    overrides = [
        f"data.root={root}", f"data.height={height}", f"data.width={width}", "data.num_workers=0",
        f"train.batch_size={1 if clips else 2}", "train.epochs=1", "train.max_steps_per_epoch=1",
        "train.progress=false", "train.device=cpu", f"train.out_dir={out}", "eval.batch_size=4",
    ]
    if not scared:
        overrides.append("data.depth_source=proj_depth")  # the fixture has no LiDAR scans
    if clips:
        overrides.append("data.sequence_length=4")  # > attention_k = 3, so mod. 3 attends over full history
    if cfg.model.init_from:
        overrides.append(f"model.init_from={init_from}")
    return overrides


def _check_run(run: Path, score: str, rebuild: bool) -> None:
    records = json.loads((run / "metrics.json").read_text())
    assert len(records) == 1 and math.isfinite(records[0]["train_loss"])
    assert records[0]["score"] == score and math.isfinite(records[0][score]) and records[0]["best"]
    last = torch.load(run / "last.pt", weights_only=True, mmap=True)  # mmap: the Adam state is not read
    best = torch.load(run / "best.pt", weights_only=True, mmap=True)
    assert last["trainer_state"]["global_step"] == 1 == best["trainer_state"]["global_step"]
    assert all(torch.isfinite(v.float()).all() for v in best["model"].values())
    if rebuild:  # the checkpoint alone rebuilds the model, and it predicts depth in its range
        from depthstream.inference.predictor import DepthPredictor

        predictor = DepthPredictor.from_checkpoint(run / "best.pt", device="cpu")
        depth = predictor.predict(np.full((40, 60, 3), 128, dtype=np.uint8))
        assert depth.shape == (40, 60) and np.isfinite(depth).all() and depth.min() > 0


def _root(row: str, request, ground_truth: bool) -> Path:
    scared = load_config(CONFIGS / row).data.format == "scared"
    name = ("synth_scared" if scared else "synth_kitti") + ("" if ground_truth else "_no_gt")
    return request.getfixturevalue(name)


@pytest.mark.parametrize("row", ROWS)
def test_config_trains_one_step_validates_and_checkpoints(row, request, run_dir):
    init = request.getfixturevalue("baseline_checkpoint") if load_config(CONFIGS / row).model.init_from else None
    cfg = load_config(CONFIGS / row, _tiny(row, _root(row, request, True), run_dir, init))
    _check_run(train_experiment(cfg), "val_abs_rel", rebuild=row in REBUILT)


@pytest.mark.parametrize("row", SELF_SUPERVISED)
def test_self_supervised_config_trains_without_ground_truth(row, request, run_dir):
    cfg = load_config(CONFIGS / row, _tiny(row, _root(row, request, False), run_dir, None))
    _check_run(train_experiment(cfg), "val_photometric", rebuild=False)


def test_every_config_is_covered():
    assert len(ROWS) >= 45 and STEREO_PER_TABLE <= set(SELF_SUPERVISED) and REBUILT <= set(ROWS)
    assert {"endo_full.yaml", "monodepth2_driving.yaml"} <= set(SELF_SUPERVISED)
