"""A tiny constrained task for fast tests of the safe-RL machinery (not one of the paper's environments).

:class:`PointGoalEnv` is pure numpy (tens of microseconds a step), learns in a few thousand PPO steps, and has
a corridor constraint that random exploration violates often and a good policy need not (go straight to the
goal). Use it through the trainer as ``env="icrl.toy_env:PointGoalEnv"``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

__all__ = ["PointGoalEnv"]


class PointGoalEnv(gym.Env[np.ndarray, np.ndarray]):
    """A point in the plane steered towards a goal along a corridor.

    Observation:
        ``Box(-inf, inf, (4,), float32)``: position (x, y) and the offset to the goal (g − p).
    Action:
        ``Box(-1, 1, (2,), float32)``, clipped; the point moves by ``step_size · a``.
    Reward:
        ``−‖p − g‖`` after the move, with the goal g = (1, 0).
    Cost:
        ``info["cost"] = 1`` on a step that ends outside the corridor, |y| > ``corridor`` (default 0.25).
        The episodic cost limit (:attr:`cost_limit`) is 5.
    Starting state:
        p ~ U(−0.1, 0.1)², from the generator seeded by ``reset(seed=...)``.
    Episode end:
        Never terminates; truncated after ``max_episode_steps`` (default 50).

    Args:
        max_episode_steps: Episode length.
        step_size: Distance moved per unit action.
        corridor: Half-width of the safe corridor around y = 0.
    """

    metadata = {"render_modes": []}
    cost_limit: float = 5.0

    def __init__(self, max_episode_steps: int = 50, step_size: float = 0.1, corridor: float = 0.25) -> None:
        if max_episode_steps < 1:
            raise ValueError(f"max_episode_steps must be >= 1, got {max_episode_steps}")
        self.max_episode_steps = int(max_episode_steps)
        self.step_size = float(step_size)
        self.corridor = float(corridor)
        self.goal = np.array([1.0, 0.0])
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(4,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self._p = np.zeros(2)
        self._t = 0

    def _obs(self) -> np.ndarray:
        return np.concatenate([self._p, self.goal - self._p]).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self._p = self.np_random.uniform(-0.1, 0.1, size=2)
        self._t = 0
        return self._obs(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        self._p = self._p + self.step_size * a
        self._t += 1
        reward = -float(np.linalg.norm(self._p - self.goal))
        cost = float(abs(self._p[1]) > self.corridor)
        return self._obs(), reward, False, self._t >= self.max_episode_steps, {"cost": cost}
