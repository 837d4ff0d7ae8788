"""benchmarks/_common.py: the table scripts' result cache is keyed by the code that made a row."""

from __future__ import annotations

import json
from pathlib import Path

from bench_scripts import load_benchmark


def _common():
    return load_benchmark("_common.py")


def _tree(root: Path) -> Path:
    (root / "src" / "depthstream" / "losses").mkdir(parents=True)
    (root / "src" / "depthstream" / "losses" / "l1.py").write_text("WEIGHT = 1.0\n")
    (root / "configs").mkdir()
    (root / "configs" / "row.yaml").write_text("optim: {lr: 1.0e-4}\n")
    (root / "docs").mkdir()
    (root / "docs" / "table.md").write_text("| row |\n")
    return root


def test_code_version_follows_library_sources_and_configs_only(tmp_path):
    bench = _common()
    root = _tree(tmp_path)
    first = bench.code_version(root)
    assert first == bench.code_version(root)  # a pure function of the files
    (root / "docs" / "table.md").write_text("| row | rmse |\n")  # docs do not train anything
    assert bench.code_version(root) == first
    (root / "src" / "depthstream" / "losses" / "l1.py").write_text("WEIGHT = 2.0\n")
    changed_code = bench.code_version(root)
    assert changed_code != first
    (root / "configs" / "row.yaml").write_text("optim: {lr: 2.0e-4}\n")
    assert bench.code_version(root) not in (first, changed_code)


def test_a_row_cached_by_other_code_is_not_reused(tmp_path):
    bench = _common()
    settings = {"epochs": 8, "code": "aaaa"}
    path = tmp_path / "baseline.json"
    path.write_text(json.dumps({"row": "baseline", "settings": settings, "metrics": {"rmse": 4.3}}))
    assert bench.cached_record(path, False, dict(settings))["metrics"]["rmse"] == 4.3
    assert bench.cached_record(path, False, {**settings, "code": "bbbb"}) is None
    assert bench.cached_record(path, True, dict(settings)) is None  # --fresh
    old = tmp_path / "old.json"  # a record from before the code key: retrained
    old.write_text(json.dumps({"row": "old", "settings": {"epochs": 8}, "metrics": {}}))
    assert bench.cached_record(old, False, settings) is None


def test_seed_spread_counts_a_difference_only_beyond_both_spreads():
    import statistics

    bench = _common()
    values = {
        "baseline": [1.0, 2.0, 3.0],  # mean 2, sample std 1
        "far": [4.0, 5.0, 6.0],  # Δ 3 > 1 + 1
        "edge": [3.0, 4.0, 5.0],  # Δ 2 = 1 + 1: not beyond (strict)
        "noisy": [0.0, 2.0, 4.0],  # mean 2, std 2
        "tight_low": [-0.5, -0.5, -0.5],  # Δ -2.5 > 1 + 0
    }
    stats = bench.seed_spread(values, "baseline")
    for row, v in values.items():  # the statistics module's mean and stdev (n - 1)
        assert stats[row]["mean"] == statistics.mean(v) and stats[row]["std"] == statistics.stdev(v)
        assert stats[row]["n"] == 3 and stats[row]["delta"] == statistics.mean(v) - 2.0
    verdicts = {row: s["verdict"] for row, s in stats.items()}
    assert verdicts == {"baseline": "-", "far": "worse", "edge": "within spread", "noisy": "within spread",
                        "tight_low": "better"}
    flipped = bench.seed_spread(values, "baseline", higher_is_better=True)  # e.g. δ<1.25
    assert flipped["far"]["verdict"] == "better" and flipped["tight_low"]["verdict"] == "worse"


def test_seed_spread_with_one_seed_gives_no_verdict():
    bench = _common()
    stats = bench.seed_spread({"baseline": [0.2], "row": [0.1]}, "baseline")
    assert stats["row"] == {"mean": 0.1, "std": 0.0, "n": 1, "delta": 0.1 - 0.2, "verdict": "one seed"}
