"""envs.jsonfile.read_json_object: the one reader of hand-written JSON-object files, and its four failures."""

from __future__ import annotations

from pathlib import Path

import pytest

from envs.jsonfile import read_json_object


class MyError(Exception):
    pass


def test_reads_an_object(tmp_path: Path) -> None:
    p = tmp_path / "a.json"
    p.write_text('{"x": 1, "y": [2, 3]}', encoding="utf-8")
    assert read_json_object(p, what="the file") == {"x": 1, "y": [2, 3]}


@pytest.mark.parametrize("content, needle", [
    (b"[1, 2]", "must hold a JSON object, got list"),
    (b"{not json", "is not valid JSON"),
    (b"\xff\xfe{}", "is not UTF-8 text"),
    (None, "cannot be read"),
])
def test_each_failure_raises_the_callers_error_with_its_fix(tmp_path: Path, content: bytes | None,
                                                            needle: str) -> None:
    p = tmp_path / "b.json"
    if content is not None:
        p.write_bytes(content)
    with pytest.raises(MyError) as info:
        read_json_object(p, what=f"card {p}", fix="re-save it", error=MyError)
    message = str(info.value)
    assert message.startswith(f"card {p} ") and needle in message and message.endswith("; re-save it")


def test_no_fix_appends_nothing(tmp_path: Path) -> None:
    p = tmp_path / "c.json"
    p.write_text("3", encoding="utf-8")
    with pytest.raises(ValueError, match=r"got int$"):
        read_json_object(p, what="x")
