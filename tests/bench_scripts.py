"""Load a script under ``benchmarks/`` as a module, so that tests can call its functions."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

REPO = Path(__file__).resolve().parents[1]


def load_benchmark(filename: str) -> ModuleType:
    """The module ``benchmarks/<filename>`` (not a package: the scripts run as files)."""
    spec = importlib.util.spec_from_file_location(Path(filename).stem, REPO / "benchmarks" / filename)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
