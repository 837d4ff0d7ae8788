"""The layers of depthstream as a checked contract: import-linter's ``[tool.importlinter]`` in pyproject.toml.

The first test runs ``lint-imports`` on the tree as it is and demands every contract kept.
The others run the same contracts on a copy of ``src/depthstream`` into which one breaking
change was put (an upward import at module level, one inside a function, the predictor
importing the Streamer, a new top-level package the contract does not place) and demand that
``lint-imports`` fails and names exactly that change, so the contract is known to bite.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import importlinter  # noqa: F401  (a dev dependency: the test needs it, it does not skip)
import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "src" / "depthstream"
LINT_IMPORTS = Path(sys.executable).with_name("lint-imports")


def _lint_imports(project: Path) -> subprocess.CompletedProcess:
    """``lint-imports`` on ``project``'s pyproject.toml with ``project/src`` first on the path."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(project / "src"), env.get("PYTHONPATH", "")])
    env["COLUMNS"] = "200"  # one line per import in the report
    return subprocess.run(
        [str(LINT_IMPORTS), "--no-cache", "--no-logo", str(project / "pyproject.toml")],
        cwd=project, env=env, capture_output=True, text=True, timeout=120,
    )


def test_the_tree_keeps_every_contract():
    result = _lint_imports(ROOT)
    assert result.returncode == 0, result.stdout + result.stderr
    assert re.search(r"Contracts: [1-9]\d* kept, 0 broken\.", result.stdout), result.stdout


def _append(relative: str, text: str):
    def change(package: Path) -> None:
        with open(package / relative, "a", encoding="utf-8") as handle:
            handle.write(text)

    return change


def _new_package(package: Path) -> None:
    (package / "plugins").mkdir()
    (package / "plugins" / "__init__.py").write_text('"""A package no layer names."""\n')


BREAKS = {
    "geometry imports training": (
        _append("geometry/camera.py", "\nfrom depthstream.training.trainer import fit  # noqa: E402,F401\n"),
        ["depthstream.geometry is not allowed to import depthstream.training",
         "depthstream.geometry.camera -> depthstream.training.trainer"],
    ),
    "inference imports training inside a function": (
        _append("inference/pose.py", "\n\ndef _late():\n    from depthstream.training import monocular  # noqa: F401\n"),
        ["depthstream.inference is not allowed to import depthstream.training",
         "depthstream.inference.pose -> depthstream.training.monocular"],
    ),
    "the predictor imports the Streamer": (
        _append("inference/predictor.py", "\n\ndef _late():\n    from depthstream.inference.streaming import Streamer  # noqa: F401\n"),
        ["depthstream.inference.predictor is not allowed to import depthstream.inference.streaming"],
    ),
    "a package that no layer names": (
        _new_package,
        ["The following modules are not listed as layers", "- depthstream.plugins"],
    ),
}


@pytest.mark.parametrize("name", list(BREAKS))
def test_the_contracts_fail_on_a_copy_that_breaks_them(tmp_path, name):
    change, expected = BREAKS[name]
    shutil.copytree(PACKAGE, tmp_path / "src" / "depthstream", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    change(tmp_path / "src" / "depthstream")
    result = _lint_imports(tmp_path)
    assert result.returncode == 1, result.stdout + result.stderr
    assert "0 broken" not in result.stdout
    for line in expected:  # names the change made to the copy, so it read the copy
        assert line in result.stdout, result.stdout
