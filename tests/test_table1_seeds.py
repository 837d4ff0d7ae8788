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
                              frame_batch=2, finetune_lr=finetune_lr, keep_checkpoints=False, device="cpu")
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
