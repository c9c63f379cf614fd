"""A new certifier is one class and one row of :data:`certify.certifier.CERTIFIERS`.

A toy certifier (rise K·ε·T, budget C/(K·T)) is added exactly that way, and every certifying command shows it:
``certify bound`` (its JSON rows, the printed table and the plot's curves), ``certify budget`` (ε* and the slope,
and the plot) and ``certify check`` (the horizon from which it is vacuous).  Nothing else is edited.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import matplotlib.axes
import pytest
from click.testing import CliRunner

from certify.app.cli import cli
from certify.certifier import CERTIFIERS, CertifiedBudget, CertifiedRise, CertifierRow, LearnedSystem
from certify.threat import Threat

TINY = ["--env", "ball_circle", "--episodes", "1", "--upper-bound", "product"]
K = 400.0  # the toy's slope: vacuous (rise ≥ T) from T = 1 at ε ≥ 1/K


class ToyCertifier:
    """The rise K·ε·T for any threat; the budget C/(K·T)."""

    name = "toy"

    def __init__(self, system: LearnedSystem) -> None:
        self.dim = system.dim

    def rise(self, threat: Threat, horizon: int) -> CertifiedRise:
        return CertifiedRise(self.name, threat, horizon, K * threat.eps * horizon, True)

    def budget(self, target: float, horizon: int, norm: str = "linf") -> CertifiedBudget:
        return CertifiedBudget(self.name, target, horizon, norm, target / (K * horizon), details={"slope": K * horizon})


@pytest.fixture
def toy(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """The toy's one row, and the labels of every curve the plots draw."""
    monkeypatch.setitem(CERTIFIERS, "toy", CertifierRow("toy certificate", ToyCertifier, budget=True,
                                                        vacuous_horizon=True, style=("C6", "-.")))
    labels: list[str] = []
    original = matplotlib.axes.Axes.plot

    def plot(self: Any, *args: Any, **kwargs: Any) -> Any:
        labels.append(str(kwargs.get("label")))
        return original(self, *args, **kwargs)

    monkeypatch.setattr(matplotlib.axes.Axes, "plot", plot)
    return labels


def _run(args: list[str]) -> str:
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 0, result.output
    return result.stdout


@pytest.mark.slow
def test_a_certifier_added_as_one_class_and_one_row_shows_in_every_command(toy: list[str], tmp_path: Path) -> None:
    eps, T = 0.003, 2
    r = json.loads(_run(["bound", *TINY, "--eps", f"{eps}", "--horizon", f"{T}", "--no-answer", "--plot",
                         str(tmp_path / "bound.png"), "--json"]))
    rows = [c for c in r["certificates"] if c["method"] == "toy"]
    assert [(c["eps"], c["horizon"]) for c in rows] == [(eps, T)]
    assert rows[0]["certified_rise"] == pytest.approx(K * eps * T)
    assert rows[0]["held_model"] and rows[0]["observed_rise_env_by"]
    assert "toy certificate" in toy
    assert any(line.split()[2:3] == ["toy"] for line in _run(["bound", *TINY, "--eps", f"{eps}", "--horizon",
                                                               f"{T}", "--no-answer"]).splitlines())

    b = json.loads(_run(["budget", *TINY, "--target-cost", "0.5", "--horizon", f"{T}", "--plot",
                         str(tmp_path / "budget.png"), "--json"]))
    assert b["eps_star"]["toy"] == pytest.approx(0.5 / (K * T)) and b["slopes"]["toy"] == K * T
    assert "toy certificate (K·ε)" in toy
    assert "toy: ε* = " in _run(["budget", *TINY, "--target-cost", "0.5", "--horizon", f"{T}"])

    c = json.loads(_run(["check", *TINY, "--eps", f"{eps}", "--horizon", f"{T}", "--json"]))
    assert c["vacuous_horizon"][f"{eps:g}"]["toy"] == 1  # K·ε·T ≥ T from T = 1
    assert any(row["method"] == "toy" for row in c["lemmas23"])
