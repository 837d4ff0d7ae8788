"""Runs that repeat by seed (issue 11): ``train.seed`` fixes the initial weights of every network
a run builds, the data order and the augmentation draws, whatever ``data.num_workers`` is.

The run is monodepth2's config (a depth net, the objective's own pose net, flips and colour
jitter, auto-masking's tie-break noise from the global generator) for two epochs of one step
on the shared synthetic KITTI tree.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import torch

from depthstream.config import load_config
from depthstream.core.checkpoint import load_checkpoint
from depthstream.data.sequences import build_dataset
from depthstream.training.run import train_experiment


def _train(root, out, seed=0, workers=0):
    overrides = [
        f"data.root={root}", "data.height=64", "data.width=128", f"data.num_workers={workers}",
        "train.batch_size=2", "train.epochs=2", "train.max_steps_per_epoch=1", "train.progress=false",
        "train.device=cpu", f"train.seed={seed}", f"train.out_dir={out}", "eval.batch_size=4",
    ]
    if workers:
        # worker processes are forked from a fresh `depthstream train`, as a user runs it: forked
        # from this test process they would inherit the OpenVINO runtime that earlier tests loaded,
        # whose threads do not survive a fork (the whole process segfaults)
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path), "OMP_NUM_THREADS": str(torch.get_num_threads())}
        subprocess.run([sys.executable, "-m", "depthstream.cli", "train", "--config", "configs/monodepth2_driving.yaml",
                        "--quiet", *overrides], check=True, env=env, capture_output=True)
        return load_checkpoint(Path(out) / "last.pt")
    cfg = load_config("configs/monodepth2_driving.yaml", overrides)
    return load_checkpoint(train_experiment(cfg) / "last.pt")


def _same(a, b):
    return all(torch.equal(a[k], b[k]) for k in a) and a.keys() == b.keys()


def test_seed_fixes_weights_and_workers_do_not_matter(synth_kitti, tmp_path):
    a = _train(synth_kitti, tmp_path / "a")
    again = _train(synth_kitti, tmp_path / "again")
    workers = _train(synth_kitti, tmp_path / "workers", workers=2)
    other = _train(synth_kitti, tmp_path / "other", seed=1)
    for part in ("model", "objective"):  # the depth net and the objective's pose net
        assert _same(a[part], again[part]), f"same seed, different {part} weights"
        assert _same(a[part], workers[part]), f"0 vs 2 workers, different {part} weights"
        assert not _same(a[part], other[part]), f"seeds 0 and 1 gave the same {part} weights"
    assert a["trainer_state"]["history"][-1]["train_loss"] == workers["trainer_state"]["history"][-1]["train_loss"]


def test_reading_samples_leaves_the_global_generators_alone(synth_kitti):
    cfg = load_config("configs/monodepth2_driving.yaml", [f"data.root={synth_kitti}", "data.height=64", "data.width=128"])
    dataset = build_dataset(cfg.data, "train", train=True, seed=5)
    before = torch.get_rng_state()
    first = dataset[0]
    assert torch.equal(torch.get_rng_state(), before)
    torch.manual_seed(123)  # the global state does not change what a sample's augmentation draws
    assert torch.equal(dataset[0]["image"], first["image"])
    dataset.set_epoch(1)  # the epoch does (with flips and jitter drawn from (seed, epoch, index))
    draws = [dataset[i]["image"] for i in range(len(dataset))]
    dataset.set_epoch(0)
    assert any(not torch.equal(d, dataset[i]["image"]) for i, d in enumerate(draws))
