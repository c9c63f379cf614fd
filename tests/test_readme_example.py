"""The README's Python example runs as printed, and its results mean what its comments say."""

from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def _example() -> str:
    text = README.read_text()
    block = text.split("<!-- ci:example -->", 1)[1]
    return block.split("```python", 1)[1].split("```", 1)[0]


def test_readme_python_example_runs_and_its_certificate_holds() -> None:
    scope: dict[str, object] = {}
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(_example(), str(README), "exec"), scope)  # noqa: S102 - the README's own code
    cert = scope["cert"]
    assert bool((cert.found <= cert.certified + 1e-9).all())  # type: ignore[attr-defined]
    assert bool((cert.certified <= cert.trivial + 1e-12).all())  # type: ignore[attr-defined]
    eps = float(out.getvalue().strip().splitlines()[-1])
    assert 0 < eps < 1 and re.search(r"tensor", out.getvalue())
