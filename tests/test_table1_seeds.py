"""benchmarks/recurrent_table1.py --train-seeds: the rows x seeds table and its verdicts."""

from __future__ import annotations

import argparse
import statistics

import pytest

from bench_scripts import load_benchmark

table1 = load_benchmark("recurrent_table1.py")


def _record(row: str, rmse: float, abs_rel: float, a1: float) -> dict:
    metrics = {key: 0.5 for key, _ in table1.COLUMNS} | {"rmse": rmse, "abs_rel": abs_rel, "a1": a1}
    return {"row": row, "metrics": metrics, "train_seconds": 1.0}


def test_seed_table_gives_mean_std_and_the_verdict_per_row():
    per_seed = {  # the recurrent row: RMSE better beyond the spread, abs_rel worse (higher), a1 worse (lower)
        0: [_record("baseline", 4.0, 0.20, 0.70), _record("convgru_weights_mod3", 3.0, 0.25, 0.60)],
        1: [_record("baseline", 4.2, 0.18, 0.71), _record("convgru_weights_mod3", 3.1, 0.26, 0.61)],
        2: [_record("baseline", 4.4, 0.22, 0.72), _record("convgru_weights_mod3", 3.2, 0.27, 0.62)],
    }
    lines = table1.seed_table(per_seed).splitlines()
    assert "0, 1, 2" in lines[0] and "|Δmean| > std_row + std_baseline" in lines[0]
    base = next(line for line in lines if line.startswith("| Baseline |"))
    row = next(line for line in lines if line.startswith("| convGRU + weights + mod. 3 |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    rmse_std = statistics.stdev([3.0, 3.1, 3.2])
    assert cells[1] == f"{3.1:.3f} ± {rmse_std:.3f}"  # RMSE column: mean ± sample std
    assert cells[-3:] == [f"{3.1 - 4.2:+.3f} better", f"{0.26 - 0.20:+.3f} worse",
                          f"{0.61 - 0.71:+.3f} worse"]
    assert base.rstrip(" |").endswith("- | - | -")


def test_train_seeds_must_be_distinct_integers():
    parser = argparse.ArgumentParser()
    assert table1.parse_seeds(parser, "0,1,2") == [0, 1, 2]
    assert table1.parse_seeds(parser, "") == []
    for bad in ("0,x", "1,1"):
        with pytest.raises(SystemExit):
            table1.parse_seeds(parser, bad)


def _trained_lrs(monkeypatch, tmp_path, stem: str, finetune_lr: float | None) -> list[float]:
    """The optim.lr of every stage ``run_row`` trains for row ``stem`` (training and evaluation faked)."""
    from pathlib import Path

    seen: list[float] = []
    monkeypatch.setattr(table1, "train_experiment", lambda cfg: seen.append(cfg.optim.lr) or Path(cfg.train.out_dir))
    monkeypatch.setattr(table1.bench, "train_seconds", lambda run_dir: 1.0)
    monkeypatch.setattr(table1, "evaluate_online_cli", lambda *a: {"rmse": 1.0})
    args = argparse.Namespace(out=str(tmp_path), epochs=4, stage2_epochs=2, clip_length=4, clip_batch=1,
                              frame_batch=2, finetune_lr=finetune_lr, keep_checkpoints=False, device="cpu",
                              checkpoint="best")
    table1.run_row(stem, args, ["optim.lr=0.0003"], tmp_path / "data", tmp_path / "baseline" / "best.pt")
    return seen


def test_finetune_lr_sets_the_rate_of_every_stage_that_starts_from_a_trained_network(monkeypatch, tmp_path):
    # "+ weights": stage 1 starts from the baseline's checkpoint, stage 2 from stage 1's; a fresh Adam at the
    # from-scratch rate kicks such a network far off in its first steps. --finetune-lr sets both stages'
    # rate; without it every stage runs at --lr (the paper's one learning rate), and the baseline always does.
    row = "convgru_weights_mod3_residual"
    assert _trained_lrs(monkeypatch, tmp_path, row, 3e-5) == [3e-5, 3e-5]
    assert _trained_lrs(monkeypatch, tmp_path, row, None) == [3e-4, 3e-4]
    assert _trained_lrs(monkeypatch, tmp_path, "baseline", 3e-5) == [3e-4]
    assert _trained_lrs(monkeypatch, tmp_path, "convgru", 3e-5) == [3e-4, 3e-5]  # from scratch: stage 2 only
    assert table1.finetune_lr("baseline", argparse.Namespace(finetune_lr=3e-5, stage2_epochs=2)) is None


def test_checkpoint_last_fine_tunes_and_scores_the_last_epoch(monkeypatch, tmp_path):
    # --checkpoint last: stage 2 starts from stage 1's last.pt and the row is scored on stage 2's last.pt
    # (fixed in advance; best.pt is chosen on a noisy validation drive)
    from pathlib import Path

    inits, scored = [], []
    monkeypatch.setattr(table1, "train_experiment", lambda cfg: inits.append(cfg.model.init_from) or Path())
    monkeypatch.setattr(table1.bench, "train_seconds", lambda run_dir: 1.0)
    monkeypatch.setattr(table1, "evaluate_online_cli", lambda ckpt, *a: scored.append(ckpt) or {"rmse": 1.0})
    args = argparse.Namespace(out=str(tmp_path), epochs=4, stage2_epochs=2, clip_length=4, clip_batch=1,
                              frame_batch=2, finetune_lr=None, keep_checkpoints=False, device="cpu",
                              checkpoint="last")
    baseline = tmp_path / "baseline" / "last.pt"
    record = table1.run_row("convgru_weights_mod3_residual", args, [], tmp_path / "data", baseline)
    runs = tmp_path / "runs"
    assert inits == [str(baseline), str(runs / "convgru_weights_mod3_residual" / "last.pt")]
    assert scored == [runs / "convgru_weights_mod3_residual_stage2" / "last.pt"]
    assert record["checkpoint"] == str(scored[0])


def _write_splits(split_dir, names: list[str], roles: list[str]) -> None:
    split_dir.mkdir(parents=True, exist_ok=True)
    for split in ("train", "val", "test"):
        lines = [f"{n} {f} l\n" for n, r in zip(names, roles) if r == split for f in (1, 2, 3)]
        (split_dir / f"{split}_files.txt").write_text("".join(lines))


def test_hold_out_moves_whole_sequences_and_is_idempotent(tmp_path):
    names = [f"2011_09_26/drive_{i:04d}" for i in range(6)]
    _write_splits(tmp_path, names, ["train"] * 4 + ["val", "test"])  # the renderer's split: one each
    for _ in range(2):  # a second call leaves the files as they are
        table1.hold_out(tmp_path, val=1, test=3)
        got = {split: (tmp_path / f"{split}_files.txt").read_text().splitlines() for split in ("train", "val", "test")}
        assert got["train"] == [f"{n} {f} l" for n in names[:2] for f in (1, 2, 3)]
        assert got["val"] == [f"{n} {f} l" for n in names[2:3] for f in (1, 2, 3)]
        assert got["test"] == [f"{n} {f} l" for n in names[3:] for f in (1, 2, 3)]
    with pytest.raises(ValueError, match="fewer than --val-sequences 2"):
        table1.hold_out(tmp_path, val=2, test=4)


def test_paired_table_gives_each_seeds_difference_from_its_own_baseline():
    per_seed = {
        0: [_record("constant", 9.0, 0.5, 0.2), _record("baseline", 4.0, 0.20, 0.7), _record("convgru_weights_mod3", 3.8, 0.19, 0.7)],
        1: [_record("constant", 9.0, 0.5, 0.2), _record("baseline", 4.4, 0.22, 0.7), _record("convgru_weights_mod3", 4.1, 0.22, 0.7)],
    }
    lines = table1.paired_table(per_seed).splitlines()
    rows = [line for line in lines if line.startswith("| ") and not line.startswith("| Method")]
    assert len(rows) == 1  # neither the baseline nor the constant row is paired with the baseline
    cells = [c.strip() for c in rows[0].strip("|").split("|")]
    d = [3.8 - 4.0, 4.1 - 4.4]
    assert cells[0] == "convGRU + weights + mod. 3"
    assert cells[1] == f"{d[0]:+.3f} / {d[1]:+.3f}"
    assert cells[2] == f"{statistics.fmean(d):+.3f} ± {statistics.stdev(d):.3f}"
    assert cells[3] == f"{0.19 - 0.20:+.3f} / {0.0:+.3f}"


def test_constant_row_scores_the_training_median_with_table1s_protocol(synth_kitti):
    # Table 1's trivial row: the training frames' median GT depth everywhere, no median scaling,
    # scored as monodepth2 scores (Garg crop, min < gt < max, 80 m cap): abs_rel = mean(|gt - c| / gt)
    import numpy as np

    from depthstream.data.formats import open_layout

    record = table1.constant_record(synth_kitti)
    layout = open_layout("kitti_raw", str(synth_kitti), depth_source="proj_depth")
    train = [layout.depth(e.sequence, e.frame, e.side) for e in layout.split("train")]
    pooled = np.concatenate([d[(d > 1e-3) & (d < 80)] for d in train])
    assert np.isclose(record["depth"], np.median(pooled))
    per_frame = []
    for e in layout.split("test"):
        gt = layout.depth(e.sequence, e.frame, e.side)
        h, w = gt.shape
        gt = gt[int(0.40810811 * h):int(0.99189189 * h), int(0.03594771 * w):int(0.96405229 * w)]
        gt = gt[(gt > 1e-3) & (gt < 80)]
        per_frame.append(np.mean(np.abs(gt - record["depth"]) / gt))
    assert np.isclose(record["metrics"]["abs_rel"], np.mean(per_frame), rtol=1e-5)
    assert record["metrics"]["count"] == len(per_frame)
