"""Functions stay short enough to read: none over 100 lines in the four packages, none over 60 in the report
builders of the command-line application (``certify/app/analysis.py``, ``certify/app/pipeline.py``), which are
meant to read as a pipeline of named stages.  Lines are counted from ``def`` to the function's last line, docstring included."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("envs", "icrl", "attacks", "certify")
#: The longest a function may be, by file; every other file of the packages allows :data:`DEFAULT_LIMIT`.
LIMITS = {"certify/app/analysis.py": 60, "certify/app/pipeline.py": 60}
DEFAULT_LIMIT = 100


def too_long(path: Path, source: str | None = None) -> list[str]:
    """``"file:line: name is N lines (limit L)"`` for every function of one file over its limit."""
    source = path.read_text(encoding="utf-8") if source is None else source
    where = path.relative_to(ROOT).as_posix()
    limit = LIMITS.get(where, DEFAULT_LIMIT)
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            length = int(node.end_lineno or node.lineno) - node.lineno + 1
            if length > limit:
                found.append(f"{where}:{node.lineno}: {node.name} is {length} lines (limit {limit}); split it where "
                             "it has a seam")
    return found


def test_no_function_is_over_its_limit() -> None:
    problems = [p for pkg in PACKAGES for path in sorted((ROOT / pkg).rglob("*.py")) for p in too_long(path)]
    assert not problems, "\n".join(problems)


@pytest.mark.parametrize(("where", "lines", "bad"), [("certify/app/analysis.py", 61, True),
                                                     ("certify/app/analysis.py", 60, False),
                                                     ("icrl/x.py", 101, True), ("icrl/x.py", 100, False)])
def test_the_count_runs_from_def_to_the_last_line(where: str, lines: int, bad: bool) -> None:
    source = "def f():\n" + "    x = 1\n" * (lines - 1)
    assert bool(too_long(ROOT / where, source)) is bad
