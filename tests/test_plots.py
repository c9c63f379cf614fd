"""The pictures: each plot function on a small result dict writes a valid PNG/SVG (or refuses, writing nothing), and
each command's ``--plot`` is wired (on its cheapest path)."""

from __future__ import annotations

import copy
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

import certify.app.cli
from certify.app.cli import cli
from certify.app.pipeline import roc_curve, score_histogram
from certify.app.plots import plot_budget, plot_certificates, plot_evaluation, plot_icrl_report

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _assert_picture(path: Path) -> None:
    data = path.read_bytes()
    if path.suffix == ".png":
        assert data.startswith(PNG_MAGIC) and len(data) > 2000
    else:
        text = data.decode("utf-8")
        assert text.lstrip().startswith("<?xml") and "<svg" in text and text.rstrip().endswith("</svg>")
    assert [p.name for p in path.parent.iterdir() if p.name.startswith(".")] == []  # no temporary file left


BUDGET: dict[str, Any] = {
    "env": "ball_circle", "target_increase": 0.5, "horizon": 2, "episodes": 2, "trivial_cap": [0.58, 0.61],
    "eps_star": {"lemma3_paper": 7.0e-06, "lemma3_sound": 1.6e-08, "propagation": 0.02, "trivial": 0.0},
    "eps_star_infinite": [], "slopes": {"lemma3_paper": 71066.9, "lemma3_sound": 31050547.4},
    "propagation_search": {"eps_star": 0.02, "bracket": [0.02, 0.0201], "evaluations": [
        {"eps": 0.05, "certified_rise": 0.9, "time_s": 0.1}, {"eps": 0.0125, "certified_rise": 0.3, "time_s": 0.1},
        {"eps": 0.025, "certified_rise": 0.6, "time_s": 0.1}, {"eps": 0.02, "certified_rise": 0.49, "time_s": 0.1}]},
}
BUDGET_VERIFIED: dict[str, Any] = {
    **BUDGET, "eps_found": 0.08,
    "verify": {"propagation": [{"eps": 0.01, "rise_model": 0.05, "rise_env": 0.04},
                               {"eps": 0.02, "rise_model": 0.1, "rise_env": 0.09},
                               {"eps": 0.04, "rise_model": 0.3, "rise_env": 0.2}],
               "trivial": "ε* is 0 or infinite: nothing to attack"},
}
BOUND: dict[str, Any] = {"env": "ball_circle", "horizons": [1, 3], "certificates": [
    {"eps": e, "horizon": T, "method": m, "certified_rise": r, "observed_rise_model": 0.1 * e, "trivial_cap": 0.6 * T}
    for T in (1, 3) for e in (0.001, 0.01)
    for m, r in (("propagation", 0.2 * e * T), ("lemma3_sound", 1e4 * e), ("lemma3_paper", 10 * e), ("trivial", 0.6 * T))
]}


def _icrl_report() -> dict[str, Any]:
    rng = np.random.default_rng(0)
    labels = rng.random(400) < 0.3
    scores = np.clip(0.3 + 0.4 * labels + 0.2 * rng.standard_normal(400), 0, 1)
    return {"env": "ball_run", "psi": {"auc": 0.9, "reference_auc": 1.0, "roc": roc_curve(scores, labels),
                                       "reference_roc": roc_curve(labels.astype(float), labels),
                                       "histogram": score_histogram(scores, labels)}}


EVALUATION: dict[str, Any] = {"env": "ball_run", "policy": "expert", "cost_limit": 10.0, "violation_rate": 0.25,
                              "episode_costs": [0.0, 3.0, 12.0, 9.0], "episode_returns": [1.0, 2.0, 3.0, 4.0]}

PLOTS: list[tuple[str, Callable[[dict[str, Any], Path], Path], Callable[[], dict[str, Any]]]] = [
    ("bound", plot_certificates, lambda: copy.deepcopy(BOUND)),
    ("budget", plot_budget, lambda: copy.deepcopy(BUDGET)),
    ("budget_verified", plot_budget, lambda: copy.deepcopy(BUDGET_VERIFIED)),
    ("icrl_report", plot_icrl_report, _icrl_report),
    ("evaluate", plot_evaluation, lambda: copy.deepcopy(EVALUATION)),
]


@pytest.mark.parametrize("suffix", [".png", ".svg"])
@pytest.mark.parametrize(("name", "plot", "report"), PLOTS, ids=[p[0] for p in PLOTS])
def test_each_plot_writes_a_valid_picture(tmp_path: Path, name: str, plot: Callable[..., Path],
                                          report: Callable[[], dict[str, Any]], suffix: str) -> None:
    path = tmp_path / f"{name}{suffix}"
    assert plot(report(), path) == path
    _assert_picture(path)


@pytest.mark.parametrize(("name", "plot", "report"), PLOTS, ids=[p[0] for p in PLOTS])
def test_each_plot_refuses_an_unknown_extension_and_writes_nothing(tmp_path: Path, name: str, plot: Callable[..., Path],
                                                                   report: Callable[[], dict[str, Any]]) -> None:
    with pytest.raises(ValueError, match=r"use a \.png or \.svg file name \(e\.g\. --plot out\.png\)"):
        plot(report(), tmp_path / "out.pdf")
    with pytest.raises(ValueError, match="does not exist; create it first"):
        plot(report(), tmp_path / "missing" / "out.png")
    assert list(tmp_path.iterdir()) == []


def test_a_failing_plot_leaves_no_file(tmp_path: Path) -> None:
    broken = copy.deepcopy(BUDGET)
    del broken["slopes"]  # fails while drawing
    with pytest.raises(KeyError):
        plot_budget(broken, tmp_path / "budget.png")
    with pytest.raises(ValueError, match="no per-episode costs"):
        plot_evaluation({**EVALUATION, "episode_costs": []}, tmp_path / "evaluate.png")
    assert list(tmp_path.iterdir()) == []
    (tmp_path / "old.png").write_bytes(b"old")  # and an existing picture is kept whole on failure
    with pytest.raises(KeyError):
        plot_budget(broken, tmp_path / "old.png")
    assert (tmp_path / "old.png").read_bytes() == b"old"


def test_the_roc_curve_is_the_rank_auc() -> None:
    rng = np.random.default_rng(1)
    labels = rng.random(300) < 0.4
    scores = np.round(rng.random(300) + 0.5 * labels, 1)  # many ties
    curve = roc_curve(scores, labels)
    fpr, tpr = np.array(curve["fpr"]), np.array(curve["tpr"])
    assert (fpr[0], tpr[0], fpr[-1], tpr[-1]) == (0.0, 0.0, 1.0, 1.0)
    assert np.all(np.diff(fpr) >= 0) and np.all(np.diff(tpr) >= 0)
    pos, neg = scores[labels], scores[~labels]
    auc = ((pos[:, None] > neg[None, :]).mean() + 0.5 * (pos[:, None] == neg[None, :]).mean())
    assert np.trapezoid(tpr, fpr) == pytest.approx(auc, abs=1e-12)
    thin = roc_curve(rng.random(5000), rng.random(5000) < 0.5, max_points=51)
    assert len(thin["fpr"]) <= 51 and thin["fpr"][-1] == 1.0
    assert roc_curve(scores, np.zeros(300, dtype=bool)) == {"fpr": [], "tpr": []}
    hist = score_histogram(scores.clip(0, 1), labels)
    assert sum(hist["violating"]) == labels.sum() and sum(hist["safe"]) == (~labels).sum()


# -- the commands' --plot ------------------------------------------------------------------------------------
def _invoke(args: list[str]) -> Any:
    return CliRunner().invoke(cli, args)


def test_evaluate_plot(tmp_path: Path) -> None:
    path = tmp_path / "costs.svg"
    result = _invoke(["evaluate", "--env", "ball_run", "--episodes", "1", "--plot", str(path)])
    assert result.exit_code == 0, result.stderr
    assert f"wrote {path}" in result.stdout
    _assert_picture(path)
    as_json = _invoke(["evaluate", "--env", "ball_run", "--episodes", "1", "--json"])
    r = json.loads(as_json.stdout)
    assert len(r["episode_costs"]) == 1 and r["episode_costs"][0] == r["cost_mean"]


def test_icrl_report_plot(tmp_path: Path) -> None:
    path = tmp_path / "psi.png"
    result = _invoke(["icrl-report", "--env", "ball_run", "--episodes", "1", "--plot", str(path), "--json"])
    assert result.exit_code == 0, result.stderr
    psi = json.loads(result.stdout)["psi"]
    curve = psi["roc"]
    assert np.trapezoid(curve["tpr"], curve["fpr"]) == pytest.approx(psi["auc"], abs=0.02)  # thinned curve
    _assert_picture(path)


@pytest.mark.parametrize(("command", "function", "report"), [
    (["budget", "--target-cost", "0.5", "--horizon", "2"], "budget_report", BUDGET),
    (["bound", "--eps", "0.001,0.01", "--horizon", "1,3"], "bound_report", BOUND),
])
def test_budget_and_bound_plot(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, command: list[str], function: str,
                               report: dict[str, Any]) -> None:
    """The certificate commands draw what their report function returns (the report itself is tested in
    test_certificates_cli.py; here it is replaced by a fixed one, so the wiring is tested in a second)."""
    seen: list[tuple[Any, ...]] = []

    def fake(*args: Any, **kwargs: Any) -> dict[str, Any]:
        seen.append(args)
        return copy.deepcopy(report)

    monkeypatch.setattr(certify.app.cli, function, fake)
    path = tmp_path / f"{command[0]}.png"
    result = _invoke([command[0], "--env", "ball_circle", *command[1:], "--plot", str(path), "--json"])
    assert result.exit_code == 0, result.stderr
    assert seen and json.loads(result.stdout)["env"] == "ball_circle"
    _assert_picture(path)


@pytest.mark.parametrize("command", [["evaluate"], ["icrl-report"], ["budget", "--target-cost", "1"],
                                     ["bound"]])
def test_a_bad_plot_path_is_refused_before_any_work(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                    command: list[str]) -> None:
    def never(*_args: Any, **_kwargs: Any) -> None:
        raise AssertionError("the command ran its work")

    for name in ("evaluate_policy", "icrl_report", "budget_report", "bound_report", "_preload"):
        monkeypatch.setattr(certify.app.cli, name, never)
    result = _invoke([command[0], "--env", "ball_run", *command[1:], "--plot", str(tmp_path / "out.jpg")])
    assert result.exit_code == 2
    assert "use a .png or .svg file name" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []
