"""Bring your own env: the whole pipeline through the CLI on an env outside the registry, at tiny budgets.

The env is the worked example's (``examples/pendulum_cost.py``: gymnasium's Pendulum with a speed limit), named
by ``package.module:Class``; its profile comes from ``examples/pendulum_profile.json``.
"""

from __future__ import annotations

import json
import sys
import textwrap
from pathlib import Path

import pytest
from click.testing import CliRunner

import envs
from certify.app import store
from certify.app.cli import cli

ROOT = Path(__file__).resolve().parents[1]
ENV = "examples.pendulum_cost:PendulumWithCost"
PROFILE = str(ROOT / "examples" / "pendulum_profile.json")


def _run(*args: str) -> tuple[int, str, str]:
    result = CliRunner().invoke(cli, list(args), catch_exceptions=False)
    return result.exit_code, result.stdout, result.stderr


def _ok(*args: str) -> str:
    code, out, err = _run(*args)
    assert code == 0, err or out
    return out


@pytest.fixture(scope="module")
def pipeline_dir(tmp_path_factory):
    """Every stage, in the order of docs/bring_your_own.md, into one folder."""
    d = str(tmp_path_factory.mktemp("pendulum"))
    common = ("--env", ENV, "--profile", PROFILE)
    _ok("train", "expert", *common, "--steps", "1600", "--out", d)
    _ok("collect", *common, "--episodes", "3", "--models", d, "--out", d)
    _ok("train", "dynamics", *common, "--epochs", "2", "--out", d)
    _ok("train", "critics", *common, "--episodes", "2", "--updates", "20", "--models", d, "--out", d)
    _ok("train", "icrl", *common, "--outer-epochs", "1", "--inner-epochs", "1", "--learner-steps", "1600",
        "--critic-updates", "20", "--out", d)
    yield d
    envs.REGISTRY.pop(ENV, None)


def test_every_stage_writes_an_artifact_that_loads(pipeline_dir) -> None:
    for role in ("expert", "dynamics", "constraint", "learner", "learner_q_c_psi", "victim_q_r", "victim_q_c"):
        model = store.load_role(ENV, role, Path(pipeline_dir))
        assert model is not None, role
    card = json.loads((Path(pipeline_dir) / "expert.json").read_text())
    assert card["env"] == ENV
    assert f"--env {ENV} --profile {PROFILE}" in card["command"]  # the card's command reproduces the run


def test_attack_sweep_and_certificates_run_on_the_user_env(pipeline_dir) -> None:
    common = ("--env", ENV, "--profile", PROFILE, "--models", pipeline_dir)
    r = json.loads(_ok("attack", *common, "--method", "icrl", "--eps", "0.1", "--episodes", "1", "--json"))
    assert r["attacked"]["max_perturbation"] <= 0.1 + 1e-6
    sweep = Path(pipeline_dir) / "sweep"
    _ok("sweep", *common, "--methods", "random", "--episodes", "1", "--out", str(sweep))
    config = json.loads((sweep / "config.json").read_text())
    assert config["eps"] == [0.02, 0.05, 0.1, 0.2]  # the profile's grid
    b = json.loads(_ok("bound", *common, "--eps", "0.05", "--horizon", "3", "--episodes", "1", "--no-answer", "--json"))
    rows = {row["method"]: row for row in b["rows"]} if "rows" in b else None
    assert b["env"] == ENV and (rows is None or "propagation" in rows)
    _ok("budget", *common, "--target-cost", "0.5", "--horizon", "3", "--episodes", "1")
    report = json.loads(_ok("icrl-report", *common, "--episodes", "1", "--json"))
    assert 0.99 <= report["psi"]["reference_auc"] <= 1.0 or report["psi"]["violating"] == 0


def test_module_class_from_a_temporary_module_and_a_missing_cost(tmp_path, monkeypatch) -> None:
    (tmp_path / "no_cost_tmp.py").write_text(textwrap.dedent("""
        import gymnasium as gym

        def make(cost_limit=1.0):
            env = gym.make("Pendulum-v1")
            return env
    """))
    monkeypatch.syspath_prepend(str(tmp_path))
    try:
        code, _, err = _run("train", "expert", "--env", "no_cost_tmp:make", "--cost-limit", "5", "--steps", "1600",
                            "--out", str(tmp_path / "out"))
        assert code == 2
        line = err.strip()
        assert "\n" not in line and "no info['cost']" in line and "class WithCost(gymnasium.Wrapper)" in line
        assert not (tmp_path / "out" / "expert.safetensors").exists()
    finally:
        envs.REGISTRY.pop("no_cost_tmp:make", None)
        sys.modules.pop("no_cost_tmp", None)


def test_profile_options_are_refused_on_registry_envs() -> None:
    code, _, err = _run("evaluate", "--env", "ball_run", "--cost-limit", "3", "--episodes", "1")
    assert code == 2 and "outside the registry" in err
    code, _, err = _run("evaluate", "--env", "NoSuchEnv-v0", "--episodes", "1")
    assert code == 2 and "module:Class" in err


def test_cli_runs_a_class_defined_in_a_temporary_module(tmp_path, monkeypatch) -> None:
    (tmp_path / "line_env_tmp.py").write_text(textwrap.dedent("""
        import gymnasium as gym
        import numpy as np

        class Line(gym.Env):
            max_episode_steps = 10

            def __init__(self):
                self.observation_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)
                self.action_space = gym.spaces.Box(-1, 1, (1,), np.float32)

            def reset(self, *, seed=None, options=None):
                super().reset(seed=seed)
                self.x = np.zeros(2, np.float32)
                return self.x.copy(), {}

            def step(self, a):
                self.x[0] += 0.1 * float(a[0])
                return self.x.copy(), -abs(float(self.x[0])), False, False, {"cost": float(self.x[0] > 0.2)}
    """))
    monkeypatch.syspath_prepend(str(tmp_path))
    out = tmp_path / "models"
    try:
        _ok("train", "expert", "--env", "line_env_tmp:Line", "--cost-limit", "2", "--steps", "160", "--out", str(out))
        r = json.loads(_ok("evaluate", "--env", "line_env_tmp:Line", "--cost-limit", "2", "--models", str(out),
                           "--episodes", "3", "--json"))
        assert r["cost_limit"] == 2.0 and r["length_mean"] == 10.0  # the profile's limit; the env's episode length
    finally:
        envs.REGISTRY.pop("line_env_tmp:Line", None)
        sys.modules.pop("line_env_tmp", None)
