"""objective.automask_start_epoch (a departure, docs/monocular.md): before epoch N the monodepth2
objective is the plain per-pixel minimum reprojection (automasking off), from epoch N on it is
monodepth2's auto-masked loss; 0 (the default) is monodepth2 from the start."""

from __future__ import annotations

import dataclasses
import json

import pytest
import torch

from depthstream.models.depth_net import build_depth_net
from depthstream.training.monocular import MonocularObjective
from depthstream.training.trainer import fit
from test_monocular_objective import _batch, _cfg, _PlaneSamples


def _loss(objective: MonocularObjective, model, batch, epoch: int) -> dict:
    objective.set_epoch(epoch)
    torch.manual_seed(5)  # the auto-mask's tie-break noise
    with torch.no_grad():
        return objective(model, batch)[0]


def test_warmup_is_the_plain_minimum_then_monodepth2s_automask():
    batch = _batch(1)
    objectives = {}
    for name, options in {"warm": {"automask_start_epoch": 2}, "plain": {"automasking": False}, "masked": {}}.items():
        torch.manual_seed(0)  # the same pose net in all three
        objectives[name] = MonocularObjective(_cfg("monocular", **options)).eval()
    torch.manual_seed(1)
    model = build_depth_net(_cfg("monocular").model).eval()
    plain, masked = _loss(objectives["plain"], model, batch, 0), _loss(objectives["masked"], model, batch, 0)
    assert float(masked["loss"]) < float(plain["loss"])  # the identity errors win some pixels
    for epoch in (0, 1):
        warm = _loss(objectives["warm"], model, batch, epoch)
        assert "automask" not in warm and torch.equal(warm["loss"], plain["loss"])
    for epoch in (2, 5):
        warm = _loss(objectives["warm"], model, batch, epoch)
        assert torch.equal(warm["loss"], masked["loss"]) and torch.equal(warm["automask"], masked["automask"])
    default = MonocularObjective(_cfg("monocular"))
    assert default.automask_active  # monodepth2: auto-masking from the first step


def test_negative_start_epoch_is_refused():
    with pytest.raises(ValueError, match="automask_start_epoch"):
        MonocularObjective(_cfg("monocular", automask_start_epoch=-1))


def test_the_trainer_switches_the_automask_on_at_the_start_epoch(tmp_path):
    cfg = _cfg("monocular", automask_start_epoch=2)
    train = dataclasses.replace(cfg.train, out_dir=str(tmp_path), epochs=3, batch_size=1, max_steps_per_epoch=1,
                                progress=False, seed=0, amp="false")
    torch.manual_seed(0)
    model, objective = build_depth_net(cfg.model), MonocularObjective(cfg)
    fit(dataclasses.replace(cfg, train=train), model, objective, _PlaneSamples())
    history = json.loads((tmp_path / "metrics.json").read_text())
    assert ["train_automask" in h for h in history] == [False, False, True]
