"""No function in src/ is longer than MAX_LINES lines (issue 13, "readable sizes").

A function's length is counted from its ``def`` line to its last line (docstring and
comments included, decorators not), for every function: module level, methods and nested
ones. A long function is split by meaning into named helpers, not by line count.
"""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "depthstream"
MAX_LINES = 80

# Functions still over MAX_LINES, each with the length it may not exceed. Remove an entry
# when its function is split (test_allow_list_is_current says when).
#: functions allowed over the limit, with their length when allowed (none at present; an
#: entry needs a comment saying why the function reads better whole)
ALLOWED: dict[str, int] = {}


def function_lengths(root: Path) -> dict[str, int]:
    """``{"<path under root>::<Class.func>": lines}`` for every function under ``root``."""
    lengths: dict[str, int] = {}

    def visit(node: ast.AST, prefix: str, where: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                name = f"{prefix}{child.name}"
                lengths[f"{where}::{name}"] = child.end_lineno - child.lineno + 1
                visit(child, f"{name}.", where)
            elif isinstance(child, ast.ClassDef):
                visit(child, f"{prefix}{child.name}.", where)
            else:
                visit(child, prefix, where)

    for path in sorted(root.rglob("*.py")):
        where = path.relative_to(root).as_posix()
        visit(ast.parse(path.read_text(encoding="utf-8"), filename=str(path)), "", where)
    return lengths


def too_long(lengths: dict[str, int], allowed: dict[str, int]) -> list[str]:
    """The functions over :data:`MAX_LINES` that are not allowed, or longer than allowed."""
    return sorted(
        f"{name}: {n} lines"
        for name, n in lengths.items()
        if n > MAX_LINES and n > allowed.get(name, MAX_LINES)
    )


def test_no_function_in_src_is_longer_than_80_lines():
    lengths = function_lengths(SRC)
    assert len(lengths) > 500  # the walk saw the package (methods and nested functions too)
    found = too_long(lengths, ALLOWED)
    assert found == [], (
        f"functions over {MAX_LINES} lines (split them by meaning into named helpers): "
        + "; ".join(found)
    )


def test_allow_list_is_current():
    """An allowed function that is gone or now short leaves the allow-list."""
    lengths = function_lengths(SRC)
    stale = sorted(name for name in ALLOWED if lengths.get(name, 0) <= MAX_LINES)
    assert stale == [], "remove these from ALLOWED in tests/test_function_sizes.py"


def test_the_walk_finds_long_methods_and_nested_functions(tmp_path):
    """The check can fail: an 81-line method, a nested function and an async function are
    reported under their qualified names, an 80-line one is not, an allowed one only when it
    grows past its allowance."""
    body = "\n".join(f"    x{i} = {i}" for i in range(79))  # + the def line: 80 lines
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "m.py").write_text(
        f"def ok():\n{body}\n\n\n"
        f"class A:\n    def long(self):\n{body.replace('    ', '        ')}\n        y = 0\n\n\n"
        f"def outer():\n    def inner():\n{body.replace('    ', '        ')}\n        y = 0\n"
        f"    return inner\n\n\n"
        f"async def coro():\n{body}\n    y = 0\n",
        encoding="utf-8",
    )
    lengths = function_lengths(tmp_path)
    assert lengths["pkg/m.py::ok"] == 80
    assert lengths["pkg/m.py::A.long"] == 81
    assert lengths["pkg/m.py::outer.inner"] == 81
    assert too_long(lengths, {}) == [
        "pkg/m.py::A.long: 81 lines",
        "pkg/m.py::coro: 81 lines",
        "pkg/m.py::outer.inner: 81 lines",
        "pkg/m.py::outer: 83 lines",
    ]
    allowed = {"pkg/m.py::A.long": 81, "pkg/m.py::coro": 80}
    assert too_long(lengths, allowed) == [
        "pkg/m.py::coro: 81 lines",
        "pkg/m.py::outer.inner: 81 lines",
        "pkg/m.py::outer: 83 lines",
    ]
