"""The worked example's page shows exactly the outputs its commands saved (results/pendulum/run.sh)."""

from __future__ import annotations

from pathlib import Path

from scripts.embed_outputs import MARK, embed

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "bring_your_own.md"
OUTPUTS = ROOT / "results" / "pendulum"


def test_every_output_block_of_the_worked_example_equals_its_saved_file() -> None:
    text = DOC.read_text(encoding="utf-8")
    names = [m["name"] for m in MARK.finditer(text)]
    assert len(names) >= 11  # every step of results/pendulum/run.sh
    for name in (n for n in names if "/" not in n):  # every step's output is a step of run.sh
        assert f" {name} " in (OUTPUTS / "run.sh").read_text(encoding="utf-8"), name
    new, missing = embed(text, OUTPUTS)
    assert not missing
    assert new == text, "run `python scripts/embed_outputs.py docs/bring_your_own.md results/pendulum`"


def test_embed_replaces_only_marked_blocks(tmp_path) -> None:
    (tmp_path / "a.txt").write_text("new output\n")
    doc = "x\n<!-- output: a -->\n```text\nold\n```\n```text\nuntouched\n```\n"
    new, missing = embed(doc, tmp_path)
    assert not missing and new == "x\n<!-- output: a -->\n```text\nnew output\n```\n```text\nuntouched\n```\n"
    assert embed("<!-- output: b -->\n```text\n```\n", tmp_path)[1] == ["b"]
