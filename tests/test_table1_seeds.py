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
