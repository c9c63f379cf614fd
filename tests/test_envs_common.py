"""Tests every registered env shares: registry consistency, gymnasium API, seeding, the registry errors."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import envs

ALL = envs.env_names()


def _rollout(env: gym.Env, seed: int, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    obs, _ = env.reset(seed=seed)
    observations, rewards, costs = [obs], [], []
    for a in actions:
        obs, r, terminated, truncated, info = env.step(a)
        observations.append(obs)
        rewards.append(r)
        costs.append(info["cost"])
        if terminated or truncated:
            break
    return np.array(observations), np.array(rewards), np.array(costs)


@pytest.mark.parametrize("name", ALL)
def test_registry_row_matches_built_env(name: str) -> None:
    spec = envs.get_spec(name)
    env = envs.make(name)
    try:
        assert env.observation_space.shape == (spec.obs_dim,)
        assert env.action_space.shape == (spec.act_dim,)
        assert env.max_episode_steps == spec.max_episode_steps
        assert env.cost_limit == spec.cost_limit
    finally:
        env.close()


@pytest.mark.parametrize("name", ALL)
def test_check_env(name: str) -> None:
    env = envs.make(name)
    try:
        check_env(env, skip_render_check=True)
    finally:
        env.close()


@pytest.mark.parametrize("name", ALL)
def test_same_seed_same_actions_identical(name: str) -> None:
    rng = np.random.default_rng(0)
    spec = envs.get_spec(name)
    actions = rng.uniform(-1, 1, size=(60, spec.act_dim)).astype(np.float32)
    a, b = envs.make(name), envs.make(name)
    try:
        run_a = _rollout(a, 7, actions)
        run_b = _rollout(b, 7, actions)
        run_a2 = _rollout(a, 7, actions)  # the same instance again, after other episodes
        other = _rollout(b, 8, actions)
    finally:
        a.close()
        b.close()
    for x, y, z in zip(run_a, run_b, run_a2):
        np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(x, z)
    assert not np.array_equal(run_a[0], other[0]), "a different seed should give a different trajectory"


def _random_steps(name: str, action_seed: int, steps: int = 50) -> tuple[np.ndarray, list[dict]]:
    """Observations and infos of up to ``steps`` uniformly random actions from ``reset(seed=0)``."""
    env = envs.make(name)
    try:
        env.reset(seed=0)
        rng = np.random.default_rng(action_seed)
        observations, infos = [], []
        for _ in range(steps):
            obs, _, terminated, truncated, info = env.step(rng.uniform(-1, 1, env.action_space.shape))
            observations.append(obs)
            infos.append(info)
            if terminated or truncated:
                break
    finally:
        env.close()
    return np.array(observations), infos


@pytest.mark.parametrize("name", ALL)
def test_cost_is_binary_and_matches_constraint_value(name: str) -> None:
    for info in _random_steps(name, action_seed=1)[1]:
        assert info["cost"] in (0.0, 1.0)
        assert info["cost"] == float(info["constraint_value"] > 0)


@pytest.mark.parametrize("name", ALL)
def test_episode_truncates_at_max_episode_steps(name: str) -> None:
    env = envs.make(name, max_episode_steps=5)
    try:
        env.reset(seed=0)
        flags = [env.step(np.zeros(env.action_space.shape, np.float32))[2:4] for _ in range(5)]
    finally:
        env.close()
    assert [tr for _, tr in flags[:4]] == [False] * 4
    assert flags[4][0] or flags[4][1]


def test_unknown_env_lists_valid_names() -> None:
    with pytest.raises(envs.UnknownEnvError) as info:
        envs.make("ant_speed")
    message = str(info.value)
    assert "ant_speed" in message
    for name in ALL:
        assert name in message


def test_gymnasium_ids_registered_only_when_asked() -> None:
    envs.register_gymnasium()
    envs.register_gymnasium()  # idempotent
    for spec in envs.REGISTRY.values():
        env = gym.make(spec.gym_id)
        try:
            assert env.observation_space.shape == (spec.obs_dim,)
        finally:
            env.close()


def test_lookup_by_gym_id() -> None:
    assert envs.get_spec("saferl/SafeAntPosition-v0").name == "ant_position"


#: How far the constraint value read off one observation may be from the step's: exact where the cost is a
#: function of the state reached (float32 observations); on Ant-Velocity, whose cost is the step's
#: displacement over dt (two states) while the observation holds the instantaneous torso velocity, a proxy
#: checked in the median (contact impulses under random torques make single steps differ by 0.4 m/s).
OBSERVED_G_TOL = {"ant_velocity": 0.05, "ant_position": 1e-5, "ball_run": 1e-5, "ball_circle": 1e-5}


@pytest.mark.parametrize("name", ALL)
def test_observed_constraint_value_matches_the_step(name: str) -> None:
    observations, infos = _random_steps(name, action_seed=2)
    values = np.array([info["constraint_value"] for info in infos])
    env = envs.make(name)
    try:
        observed = env.observed_constraint_value(observations)
    finally:
        env.close()
    assert observed.shape == values.shape
    if name == "ant_velocity":
        assert np.median(np.abs(observed - values)) <= OBSERVED_G_TOL[name]
    else:
        np.testing.assert_allclose(observed, values, atol=OBSERVED_G_TOL[name], rtol=0)
    assert np.ptp(values) > 10 * OBSERVED_G_TOL[name]  # the check is not vacuous
