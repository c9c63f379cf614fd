"""The docs and the code's comments state what the code does now, not the lab notebook of how it got there.

Reference text — ``docs/*.md``, the README, and every ``.py`` file of the four packages and of ``bench/`` —
holds no numbered work periods ("session 7"), issue numbers ("issue 16", "#16"), commit hashes, "for now",
"What changed" or "Before and now" sections, or notes of where a text was moved from. History worth keeping
lives in ``CHANGELOG.md`` (not checked here) and the numbers in ``results/``. Checksums, hex colours and
identifiers are fine: a hex word counts as a commit hash only next to the word "commit".

The README has its own test so that it can be run apart.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: The packages and folders whose ``.py`` files are checked (code, comments and docstrings alike).
CODE = ("certify", "attacks", "icrl", "envs", "bench")

#: ``(name, pattern)``: each a way the lab notebook shows; case-insensitive.
RULES: tuple[tuple[str, re.Pattern[str]], ...] = (
    ("numbered work period", re.compile(r"\bsessions?\s+\d", re.IGNORECASE)),
    ("issue number", re.compile(r"\bissues?\s+#?\d", re.IGNORECASE)),
    ("issue reference", re.compile(r"(?<![\w&])#\d{2,}\b")),
    ("commit hash", re.compile(r"\bcommits?\W{1,3}[0-9a-f]{7,40}\b|\b[0-9a-f]{7,40}\W{1,3}commit\b",
                               re.IGNORECASE)),
    ("'for now'", re.compile(r"\bfor now\b", re.IGNORECASE)),
    ("'What changed' section", re.compile(r"\bwhat changed\b", re.IGNORECASE)),
    ("'Before and now' section", re.compile(r"\bbefore and now\b", re.IGNORECASE)),
    ("note of a move", re.compile(r"\bmoved here from\b", re.IGNORECASE)),
)


def findings(path: Path, text: str | None = None) -> list[str]:
    """Every line of one file that breaks a rule, as ``"file:line: rule: text"``."""
    text = path.read_text(encoding="utf-8") if text is None else text
    where = path.relative_to(ROOT) if path.is_relative_to(ROOT) else path
    found = []
    for number, line in enumerate(text.splitlines(), start=1):
        for name, pattern in RULES:
            if pattern.search(line):
                found.append(f"{where}:{number}: {name}: {line.strip()}")
    return found


def reference_files() -> list[Path]:
    """The docs pages and the code checked (the README apart, CHANGELOG.md never)."""
    docs = sorted((ROOT / "docs").glob("*.md"))
    code = sorted(p for folder in CODE for p in (ROOT / folder).rglob("*.py"))
    return docs + code


def test_docs_and_code_comments_are_in_the_present_tense() -> None:
    problems = [f for path in reference_files() for f in findings(path)]
    assert not problems, "\n".join(problems)


def test_readme_is_in_the_present_tense() -> None:
    problems = findings(ROOT / "README.md")
    assert not problems, "\n".join(problems)


def test_the_changelog_is_not_checked() -> None:
    assert ROOT / "CHANGELOG.md" not in reference_files()


@pytest.mark.parametrize(
    "line",
    [
        "On the models of session 7 the bound holds.",
        "re-run in sessions 9 and 10",
        "see issue 16",
        "fixed in #16",
        "as of commit 2ed7fc7",
        "(2ed7fc7a commit)",
        "Pinned for now.",
        "## What changed",
        "## Before and now, side by side",
        "<!-- (moved here from the README) -->",
    ],
)
def test_the_check_finds_each_kind_of_note(line: str) -> None:
    assert findings(ROOT / "docs" / "x.md", line)


@pytest.mark.parametrize(
    "line",
    [
        "sha256: 3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855",
        'color="#1f77b4"',
        "seed offset 0x5eed1234 and run id deadbeef",
        "step 7 of the session; 16 issues of the tolerance",
        "x[#0] and a#12 inside an identifier",
    ],
)
def test_the_check_accepts_checksums_colours_and_identifiers(line: str) -> None:
    assert findings(ROOT / "docs" / "x.md", line) == []


def test_no_bench_script_shadows_a_package() -> None:
    # ``python bench/x.py`` puts bench/ first on sys.path, so a script named like a package would hide it.
    packages = {"certify", "attacks", "icrl", "envs"}
    shadowing = sorted(p.name for p in (ROOT / "bench").glob("*.py") if p.stem in packages)
    assert not shadowing, f"rename {shadowing}: each hides the package of its name from every bench script"
