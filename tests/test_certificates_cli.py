"""``certify bound`` and ``certify budget`` end to end on tiny budgets, and their refusals of bad input."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from click.testing import CliRunner

from certify.app.cli import cli

TINY = ["--env", "ball_circle", "--episodes", "2", "--upper-bound", "product", "--alpha-steps", "2"]


def _run(args: list[str]) -> tuple[int, str, str]:
    result = CliRunner().invoke(cli, args)
    return result.exit_code, result.stdout, result.stderr


@pytest.mark.parametrize("args", [
    ["bound", "--env", "ball_circle", "--horizon", "0"],
    ["bound", "--env", "ball_circle", "--horizon", "5,x"],
    ["bound", "--env", "ball_circle", "--horizon", ","],
    ["bound", "--env", "ball_circle", "--eps", "-0.1"],
    ["bound", "--env", "ball_circle", "--eps", ","],
    ["bound", "--env", "ball_circle", "--eps", "nan"],
    ["bound", "--env", "ball_circle", "--plot", "out.pdf"],
    ["bound", "--env", "ball_circle", "--alpha-steps", "-1"],
    ["bound", "--env", "ball_circle", "--bridge-alpha", "0"],
    ["bound", "--env", "ball_circle", "--bridge-alpha", "1.5"],
    ["budget", "--env", "ball_circle", "--target-cost", "-1"],
    ["budget", "--env", "ball_circle", "--target-cost", "inf"],
    ["budget", "--env", "ball_circle", "--target-cost", "1", "--horizon", "0"],
])
def test_bad_input_is_one_line_exit_2_and_nothing_written(args: list[str], tmp_path: Path,
                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    code, out, err = _run(args)
    assert code == 2, (code, out, err)
    assert out == ""
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_bound_reports_every_certificate_and_each_holds_on_the_model(tmp_path: Path) -> None:
    plot = tmp_path / "bound.png"
    code, out, err = _run(["bound", *TINY, "--eps", "0.001,0.01", "--horizon", "1,3", "--plot", str(plot),
                           "--bridge-alpha", "0.2", "--no-answer", "--json"])
    assert code == 0, err
    r = json.loads(out)
    assert plot.stat().st_size > 1000
    methods = {c["method"] for c in r["certificates"]}
    assert methods == {"lemma2_paper", "lemma2_sound", "lemma2_sound_incurred", "propagation_one_step",
                       "lemma3_paper", "lemma3_sound", "propagation", "trivial", "propagation_bridged"}
    for c in r["certificates"]:
        for key in ("method", "eps", "horizon", "certified_rise", "observed_rise_model", "held_model"):
            assert key in c
        if c["method"] == "propagation":
            trivial = next(t for t in r["certificates"] if t["method"] == "trivial" and t["eps"] == c["eps"]
                           and t["horizon"] == c["horizon"])
            assert c["held_model"] and c["held_per_state"]
            assert c["observed_rise_model"] <= c["certified_rise"] <= trivial["certified_rise"] + 1e-12
            assert "observed_rise_env" in c and "held_env" in c
            assert c["observed_rise_env_by"] in ("algorithm1", "sequence", "greedy", "adversary_gt")
            per = c["per_state"]
            assert all(f <= p + 1e-9 for f, p in zip(per["found"], per["propagation"]))
        if c["method"] == "propagation_bridged" and c["certified_rise"] is not None:
            own = next(t for t in r["certificates"] if t["method"] == "propagation" and t["eps"] == c["eps"]
                       and t["horizon"] == c["horizon"])
            assert c["certified_rise"] >= own["propagation_only"] - 1e-9  # a disturbance can only add
            # the model's two sequences, and the shipped learned GT adversary run online in the env
            assert set(c["within_certificate"]) == {"sequence", "greedy", "adversary_gt"}
            assert 0 <= c["clean_one_step_coverage"] <= 1
    assert r["bridge"]["alpha"] == 0.2
    # the propagation is far tighter than the Lipschitz product at a small budget
    small = [c for c in r["certificates"] if c["eps"] == 0.001 and c["horizon"] == 3]
    by = {c["method"]: c["certified_rise"] for c in small}
    assert by["propagation"] < by["lemma3_sound"]


@pytest.mark.slow
def test_budget_eps_star_is_below_the_eps_the_attack_needs() -> None:
    code, out, err = _run(["budget", *TINY, "--target-cost", "0.02", "--horizon", "3", "--verify", "--json"])
    assert code == 0, err
    r = json.loads(out)
    star, found = r["eps_star"]["propagation"], r["eps_found"]
    assert star is not None and found is not None and 0 < star <= found
    assert r["eps_star"]["trivial"] == 0.0  # the cap is above C and does not depend on ε
    for row in r["verify"]["propagation"]:  # at or below ε* the attack stays under C
        if row["eps"] <= star:
            assert row["under_target_model"]
    assert math.isclose(r["target_increase"], 0.02)
