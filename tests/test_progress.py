"""Progress bars: drawn on a terminal's stderr only, never into piped --json output."""

from __future__ import annotations

import io
import json

import pytest
from click.testing import CliRunner

from certify.app.cli import cli
from icrl.rl import progress


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


@pytest.fixture(autouse=True)
def _reset_quiet():
    progress.quiet(False)
    yield
    progress.quiet(False)


def test_a_bar_is_drawn_on_a_terminal_and_not_elsewhere(monkeypatch) -> None:
    term = _Terminal()
    monkeypatch.setattr("sys.stderr", term)
    assert list(progress.bar(range(3), unit="episode")) == [0, 1, 2]
    assert "episode" in term.getvalue()
    pipe = io.StringIO()
    monkeypatch.setattr("sys.stderr", pipe)
    assert list(progress.bar(3)) == [0, 1, 2]
    assert pipe.getvalue() == ""


def test_quiet_and_the_callers_switch_turn_it_off(monkeypatch) -> None:
    term = _Terminal()
    monkeypatch.setattr("sys.stderr", term)
    list(progress.bar(3, show=False))
    progress.quiet()
    list(progress.bar(3))
    assert term.getvalue() == ""


def test_json_to_a_pipe_switches_bars_off_and_stays_parseable(monkeypatch, tmp_path) -> None:
    result = CliRunner().invoke(cli, ["collect", "--env", "ball_run", "--episodes", "2", "--json", "--out",
                                      str(tmp_path)])
    assert result.exit_code == 0, result.output
    json.loads(result.stdout)
    assert "episode/s" not in result.stderr and "it/s" not in result.stderr
    monkeypatch.setattr("sys.stderr", _Terminal())
    assert not progress.enabled()  # --json into CliRunner's (non-terminal) stdout switched bars off
    progress.quiet(False)
    assert progress.enabled()
