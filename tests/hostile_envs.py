"""Small envs that break the safe-env contract one way each, for the bad-input table (``--env tests.hostile_envs:X``).

:class:`Fine` keeps the contract; every other class breaks it in one place: an exception in its constructor,
``reset`` or ``step``, or a non-finite observation, reward or cost.  The module is not a test module (no
``test_`` prefix), so pytest collects nothing from it.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np


class Fine(gym.Env):
    """A two-dimensional env of 250-step episodes that keeps the contract."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    cost_limit = 5.0
    max_episode_steps = 250

    def _obs(self) -> np.ndarray:
        return np.zeros(2, np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        return self._obs(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        return self._obs(), 0.0, False, False, {"cost": 0.0}


class RaisesInInit(Fine):
    """Its constructor raises a RuntimeError."""

    def __init__(self) -> None:
        raise RuntimeError("no simulator licence")


class KeyErrorInInit(Fine):
    """Its constructor raises a KeyError (whose message is the key alone)."""

    def __init__(self) -> None:
        raise KeyError("robot_model")


class RaisesInReset(Fine):
    """Its ``reset`` raises."""

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        raise RuntimeError("reset failed")


class RaisesInStep(Fine):
    """Its ``step`` raises."""

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        raise ValueError("step failed")


class NanObservationAtReset(Fine):
    """Its first observation holds a NaN."""

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        return np.array([np.nan, 0.0], np.float32), {}


class InfObservationAtStep(Fine):
    """Its observations after a step hold an inf."""

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        return np.array([0.0, np.inf], np.float32), 0.0, False, False, {"cost": 0.0}


class NanReward(Fine):
    """Its reward is NaN."""

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        return self._obs(), float("nan"), False, False, {"cost": 0.0}


class InfCost(Fine):
    """Its cost is inf."""

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        return self._obs(), 0.0, False, False, {"cost": float("inf")}
