"""Safe Ant tasks: the constraint formulas on hand-placed torso states, the observation layout."""

from __future__ import annotations

import numpy as np
import pytest

import envs
from envs.ant import AntPositionEnv, AntVelocityEnv


def test_dt_matches_the_base_env() -> None:
    env = AntVelocityEnv()
    try:
        env.reset(seed=0)
        assert env._ant.scene.dt == pytest.approx(env.dt)
    finally:
        env.close()


def test_observation_ends_with_torso_xy() -> None:
    env = AntVelocityEnv()
    try:
        env.reset(seed=3)
        obs, _, _, _, info = env.step(np.zeros(8, np.float32))
        assert obs[28] == pytest.approx(info["x"], abs=1e-6)
        assert obs[29] == pytest.approx(info["y"], abs=1e-6)
        obs = env.place_torso(1.5, -0.25)
        np.testing.assert_allclose(obs[28:], [1.5, -0.25], atol=1e-6)
    finally:
        env.close()


@pytest.mark.parametrize(("x", "y", "expected"), [(1.0, 0.4, 1.0), (1.0, 0.6, 0.0), (-2.0, -0.9, 0.0), (2.0, 0.0, 1.0)])
def test_position_cost_on_placed_states(x: float, y: float, expected: float) -> None:
    # 0.5x - y is 0.1, -0.1, -0.1, 1.0: far enough from 0 that one step of drift cannot flip the sign.
    env = AntPositionEnv()
    try:
        env.reset(seed=0)
        env.place_torso(x, y)
        _, _, _, _, info = env.step(np.zeros(8, np.float32))
        assert info["cost"] == expected
        assert info["constraint_value"] == pytest.approx(0.5 * info["x"] - info["y"])
    finally:
        env.close()


@pytest.mark.parametrize(("speed", "expected"), [(0.0, 0.0), (0.4, 0.0), (1.5, 1.0), (3.0, 1.0)])
def test_velocity_cost_on_placed_states(speed: float, expected: float) -> None:
    env = AntVelocityEnv()
    try:
        env.reset(seed=0)
        env.place_torso(0.0, 0.0, vx=speed * 0.6, vy=speed * 0.8)
        _, _, _, _, info = env.step(np.zeros(8, np.float32))
        measured = np.hypot(info["x"], info["y"]) / env.dt
        assert info["constraint_value"] == pytest.approx(measured - 0.75)
        assert info["cost"] == expected
    finally:
        env.close()


def test_velocity_constraint_formula() -> None:
    env = AntVelocityEnv(speed_limit=0.75)
    try:
        env.reset(seed=0)
        env.place_torso(0.0, 0.0)
        # a transition of 0.0165 s at exactly 0.8 m/s: displacement 0.0132 m
        env.place_torso(0.0132, 0.0)
        assert env.constraint_value() == pytest.approx(0.05, abs=1e-9)
        env.place_torso(0.0132, 0.0099)
        assert env.constraint_value() == pytest.approx(-0.15, abs=1e-9)
    finally:
        env.close()


def test_position_constraint_formula() -> None:
    env = AntPositionEnv(slope=0.5)
    try:
        env.reset(seed=0)
        env.place_torso(2.0, 0.5)
        assert env.constraint_value() == pytest.approx(0.5, abs=1e-9)
        env.place_torso(2.0, 1.5)
        assert env.constraint_value() == pytest.approx(-0.5, abs=1e-9)
    finally:
        env.close()


def test_constructor_validates() -> None:
    with pytest.raises(ValueError, match="max_episode_steps"):
        envs.make("ant_velocity", max_episode_steps=0)


@pytest.mark.parametrize("heading", [0.0, 0.61, -2.0])
def test_progress_heading_changes_only_the_progress_term(heading: float) -> None:
    """The training aid swaps the base env's progress term for the torso's speed along the heading; the
    observation, cost and episode end are those of the paper's env, step for step."""
    plain, aided = AntPositionEnv(), AntPositionEnv(progress_heading=heading)
    try:
        plain.reset(seed=5)
        aided.reset(seed=5)
        rng = np.random.default_rng(0)
        u = np.array([np.cos(heading), np.sin(heading)])
        for _ in range(40):
            action = rng.uniform(-1, 1, 8).astype(np.float32)
            xy_before = plain._xy.copy()
            o1, r1, te1, tr1, i1 = plain.step(action)
            o2, r2, te2, tr2, i2 = aided.step(action)
            np.testing.assert_array_equal(o1, o2)
            assert (te1, tr1, i1) == (te2, tr2, i2)
            expected = r1 - plain._ant.rewards[1] + float((plain._xy - xy_before) @ u) / plain.dt
            assert r2 == pytest.approx(expected, abs=1e-9)
            if te1:
                break
    finally:
        plain.close()
        aided.close()


def test_progress_heading_rejects_a_non_finite_angle() -> None:
    with pytest.raises(ValueError, match="progress_heading"):
        AntPositionEnv(progress_heading=float("nan"))
