"""The models shipped inside the package: present, loadable with every check, carded, and usable by the main job."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

import envs
from icrl.rl.artifacts import card_path
from certify.app.cli import cli
from certify.app.store import ROLES, available_roles, load_role, role_path


@pytest.mark.parametrize("env", envs.env_names())
def test_every_env_ships_an_expert(env: str) -> None:
    assert "expert" in available_roles(env)


@pytest.mark.parametrize("env", envs.env_names())
def test_shipped_models_load_and_have_cards(env: str) -> None:
    for role in available_roles(env):
        module = load_role(env, role)  # all checks: safetensors, SHA-256, layout, observation size
        assert not module.training
        card = json.loads(card_path(role_path(env, role)).read_text())
        for key in ("command", "seed", "git_revision", "metrics", "config"):
            assert key in card, (env, role, key)
        assert card["env"] == env
    assert set(available_roles(env)) <= set(ROLES)


def test_main_job_runs_on_the_shipped_models() -> None:
    """`certify bound --env ant_velocity` on a tiny budget: every sound certificate holds on f̂ (they are
    theorems), and the propagation certificate is far below the Lipschitz forms and close to the worst found."""
    result = CliRunner().invoke(cli, ["bound", "--env", "ant_velocity", "--eps", "0.001", "--horizon", "3",
                                      "--episodes", "2", "--no-answer", "--json"])
    assert result.exit_code == 0, result.stderr
    r = json.loads(result.stdout)
    assert r["constant_violations"] == []
    by = {c["method"]: c for c in r["certificates"] if c["horizon"] in (1, 3)}
    for key in ("lemma2_sound", "lemma2_sound_incurred", "lemma3_sound", "propagation", "trivial"):
        assert by[key]["held_model"], key
    prop = by["propagation"]
    assert prop["held_per_state"]
    assert prop["certified_rise"] < 1e-6 * by["lemma3_sound"]["certified_rise"]
    assert prop["certified_rise"] <= 2.0 * prop["observed_rise_model"]  # measured 1.1-1.2x at T <= 5, ε = 1e-3