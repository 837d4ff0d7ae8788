"""benchmarks/_common.py: the table scripts' result cache is keyed by the code that made a row."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _common():
    spec = importlib.util.spec_from_file_location("bench_common", REPO / "benchmarks" / "_common.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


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
