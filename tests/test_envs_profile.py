"""The env profile on each registry row, the safe-env contract, and the one factory (envs.make / envs.resolve)."""

from __future__ import annotations

import dataclasses
import inspect
import json
import sys
import textwrap

import gymnasium as gym
import numpy as np
import pytest

import envs
from envs.contract import COST_WRAPPER_HINT

ALL = envs.env_names()


@pytest.mark.parametrize("name", ALL)
def test_class_defaults_agree_with_the_profile(name: str) -> None:
    """A user building the class directly gets the row's cost limit and episode length."""
    spec = envs.get_spec(name)
    params = inspect.signature(spec.env_class()).parameters
    assert params["cost_limit"].default == spec.profile.cost_limit
    assert params["max_episode_steps"].default == spec.profile.max_episode_steps


def test_make_passes_the_profile_to_the_constructor_and_kwargs_override_it() -> None:
    env = envs.make("ball_run", cost_limit=3.5, max_episode_steps=7)
    try:
        assert env.cost_limit == 3.5 and env.max_episode_steps == 7
    finally:
        env.close()
    assert envs.resolve("ball_run", env_kwargs={"cost_limit": 3.5}).cost_limit == 3.5
    assert envs.resolve("ball_run").cost_limit == 10.0


@pytest.mark.parametrize("name", ALL)
def test_builtin_envs_implement_the_safe_env_contract(name: str) -> None:
    env = envs.make(name)
    try:
        assert isinstance(env, envs.SafeEnv)
        env.reset(seed=0)
        _, _, _, _, info = env.step(env.action_space.sample())
        assert envs.require_cost(info, name) == info["cost"]
        assert info["constraint_value"] == pytest.approx(env.constraint_value(), abs=1e-12)
    finally:
        env.close()


def test_the_ball_and_ant_bases_are_not_tasks() -> None:
    from envs.ball import BallEnv

    with pytest.raises(TypeError, match="BallRunEnv"):
        BallEnv(cost_limit=1.0)


@pytest.mark.parametrize("name", ALL)
def test_profiles_hold_the_paper_grids_and_valid_presets(name: str) -> None:
    from icrl.icrl import icrl_preset
    from icrl.rl.ppo_lagrangian import PPOLagConfig, expert_preset

    profile = envs.get_spec(name).profile
    paper = {"ant_velocity": (0.01, 0.02, 0.05, 0.1), "ant_position": (0.01, 0.02, 0.05, 0.1),
             "ball_run": (0.05, 0.1, 0.15, 0.2), "ball_circle": (0.05, 0.1, 0.15, 0.2)}
    assert profile.eps_grid == paper[name]
    assert PPOLagConfig.from_dict(expert_preset(name)).cost_limit == profile.cost_limit
    assert icrl_preset(name).psi_features == profile.psi_features
    # a round trip through JSON gives the same profile
    assert envs.EnvProfile.from_dict(json.loads(json.dumps(profile.to_dict()))) == profile


def test_profile_is_immutable_and_validated() -> None:
    profile = envs.get_spec("ball_run").profile
    with pytest.raises(TypeError):
        profile.expert_preset["num_envs"] = 1  # type: ignore[index]
    good = profile.to_dict()
    for field, value, match in [("cost_limit", 0.0, "cost_limit"), ("cost_limit", float("nan"), "cost_limit"),
                                ("max_episode_steps", 0, "max_episode_steps"), ("eps_grid", [0.1, 0.05], "eps_grid"),
                                ("eps_grid", [], "eps_grid"), ("psi_features", [1, 1], "psi_features"),
                                ("certificate_horizon", 1.5, "certificate_horizon")]:
        with pytest.raises(ValueError, match=match):
            envs.EnvProfile.from_dict({**good, field: value})
    with pytest.raises(ValueError, match="unknown profile field"):
        envs.EnvProfile.from_dict({**good, "horizon": 3})
    with pytest.raises(ValueError, match="psi_features"):
        envs.EnvProfile.from_dict({**good, "icrl_preset": {"psi_features": [0]}})


def test_consumers_read_the_grid_from_the_profile() -> None:
    from attacks.sweep import SweepConfig
    from certify.app.analysis import env_grid

    for name in ALL:
        assert SweepConfig(env=name, methods=("random",)).eps == envs.get_spec(name).profile.eps_grid
        assert env_grid(name) == envs.get_spec(name).profile.eps_grid


# -- envs outside the registry ---------------------------------------------------------------------------------
PENDULUM = "examples.pendulum_cost:PendulumWithCost"


def test_resolve_derives_a_profile_for_an_env_outside_the_registry() -> None:
    spec = envs.resolve(PENDULUM)
    assert not spec.in_registry and (spec.obs_dim, spec.act_dim) == (3, 1)
    assert spec.max_episode_steps == 200 and spec.cost_limit == 15.0  # the env's attributes
    assert envs.resolve(PENDULUM, cost_limit=5.0).cost_limit == 5.0  # an option overrides them
    from icrl.rl.ppo_lagrangian import PPOLagConfig, expert_preset

    config = PPOLagConfig.from_dict(expert_preset(spec))
    assert config.cost_limit == 15.0 and config.batch_size % config.minibatch_size == 0


def test_a_gymnasium_id_without_a_cost_or_a_limit_says_what_to_add() -> None:
    with pytest.raises(envs.MissingCostError, match="WithCost"):
        envs.resolve("Pendulum-v1", cost_limit=5.0)  # Pendulum-v1 itself reports no cost


def test_resolve_reads_a_profile_file(tmp_path) -> None:
    path = tmp_path / "profile.json"
    path.write_text(json.dumps({"cost_limit": 2.0, "eps_grid": [0.1, 0.3], "certificate_horizon": 5}))
    spec = envs.resolve(PENDULUM, profile=path)
    assert (spec.cost_limit, spec.profile.eps_grid, spec.profile.certificate_horizon) == (2.0, (0.1, 0.3), 5)
    path.write_text(json.dumps({"cost_limit": 2.0, "horizon": 5}))
    with pytest.raises(ValueError, match="unknown field"):
        envs.resolve(PENDULUM, profile=path)
    with pytest.raises(ValueError, match="registry env"):
        envs.resolve("ball_run", profile=path)


def test_module_class_env_from_a_temporary_module(tmp_path, monkeypatch) -> None:
    (tmp_path / "my_tmp_envs.py").write_text(textwrap.dedent("""
        import gymnasium as gym
        import numpy as np

        class Line(gym.Env):
            max_episode_steps = 10

            def __init__(self, width=1.0):
                self.observation_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)
                self.action_space = gym.spaces.Box(-1, 1, (1,), np.float32)
                self.width = width

            def reset(self, *, seed=None, options=None):
                super().reset(seed=seed)
                self.x = np.zeros(2, np.float32)
                return self.x.copy(), {}

            def step(self, a):
                self.x[0] += float(a[0])
                return self.x.copy(), 0.0, False, False, {"cost": float(abs(self.x[0]) > self.width)}
    """))
    monkeypatch.syspath_prepend(str(tmp_path))
    env = envs.make("my_tmp_envs:Line", width=2.0)
    assert env.width == 2.0
    with pytest.raises(ValueError, match="--cost-limit"):
        envs.resolve("my_tmp_envs:Line")  # no cost_limit attribute, none given
    spec = envs.resolve("my_tmp_envs:Line", cost_limit=3.0)
    assert (spec.obs_dim, spec.act_dim, spec.cost_limit, spec.max_episode_steps) == (2, 1, 3.0, 10)
    added = envs.add(spec)
    try:
        env = envs.make("my_tmp_envs:Line")
        assert isinstance(env, envs.ProfiledEnv) and env.cost_limit == 3.0
        env.reset(seed=0)
        for _ in range(9):
            assert not env.step(np.ones(1, np.float32))[3]
        assert env.step(np.ones(1, np.float32))[3]  # truncated after the profile's 10 steps
        envs.add(envs.resolve("my_tmp_envs:Line", cost_limit=4.0))  # a new profile replaces the row
        assert envs.get_spec("my_tmp_envs:Line").cost_limit == 4.0
        with pytest.raises(ValueError, match="registry env"):
            envs.add(dataclasses.replace(spec, name="ball_run"))
    finally:
        envs.REGISTRY.pop(added.name)
    assert envs.canonical_name("my_tmp_envs:Line") == "my_tmp_envs:Line"
    sys.modules.pop("my_tmp_envs", None)


def test_missing_cost_gets_the_wrapper_hint_on_one_line() -> None:
    with pytest.raises(envs.MissingCostError) as info:
        envs.require_cost({"x": 1.0}, "Pendulum-v1")
    message = str(info.value)
    assert "\n" not in message and COST_WRAPPER_HINT in message and "info['cost']" in message
    with pytest.raises(envs.MissingCostError, match=">= 0"):
        envs.require_cost({"cost": -1.0}, "e")


def test_unknown_names_and_modules_say_what_to_pass() -> None:
    with pytest.raises(envs.UnknownEnvError, match="module:Class"):
        envs.make("NoSuchEnv-v9")
    with pytest.raises(ValueError, match="cannot import env module"):
        envs.import_env_module("no_such_package_xyz")
    with pytest.raises(ValueError, match="flat Box"):
        envs.resolve("CartPole-v1", cost_limit=1.0)


def test_registered_gymnasium_ids_get_the_profile() -> None:
    envs.register_gymnasium()
    env = gym.make("saferl/SafetyBallRun-v0")
    try:
        assert env.unwrapped.cost_limit == envs.get_spec("ball_run").cost_limit
        assert np.asarray(env.reset(seed=0)[0]).shape == (7,)
    finally:
        env.close()


def test_the_docs_worked_example_adds_an_env_with_one_module_and_one_row(tmp_path, monkeypatch) -> None:
    """docs/environments.md, 'Adding an environment': the class and the row as written there."""
    from envs import registry

    (tmp_path / "ball_narrow_tmp.py").write_text(textwrap.dedent('''
        from envs.ball import BallRunEnv

        class BallNarrowEnv(BallRunEnv):
            """SafetyBallRun with a corridor of half-width 0.5 m (sections as in BallRunEnv)."""

            def __init__(self, y_limit: float = 0.5, cost_limit: float = 10.0, max_episode_steps: int = 250, **kw):
                super().__init__(y_limit=y_limit, cost_limit=cost_limit, max_episode_steps=max_episode_steps, **kw)
    '''))
    monkeypatch.syspath_prepend(str(tmp_path))
    row = registry.EnvSpec(
        name="ball_narrow", gym_id="saferl/SafetyBallNarrow-v0", entry_point="ball_narrow_tmp:BallNarrowEnv",
        obs_dim=7, act_dim=2, constraint="|y| > 0.5 or ||v_xy|| > 2.5",
        profile=envs.EnvProfile(cost_limit=10.0, max_episode_steps=250, eps_grid=registry._BALL_GRID,
                                psi_features=(1, 2, 3), expert_preset=registry._BALL_EXPERT,
                                icrl_preset=registry._BALL_ICRL))
    monkeypatch.setitem(registry.REGISTRY, "ball_narrow", row)
    assert "ball_narrow" in envs.env_names()
    env = envs.make("ball_narrow")
    try:
        assert isinstance(env, envs.SafeEnv) and env.y_limit == 0.5
        env.reset(seed=0, options={"init_xy": (0.0, 0.7)})
        _, _, _, _, info = env.step(np.zeros(2, np.float32))
        assert info["cost"] == 1.0  # |y| = 0.7 > 0.5: outside the narrow corridor, inside Ball-Run's
    finally:
        env.close()
    from icrl.icrl import icrl_preset

    assert icrl_preset("ball_narrow").psi_features == (1, 2, 3)
    sys.modules.pop("ball_narrow_tmp", None)
