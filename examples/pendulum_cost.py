"""A user's own safe env, for the worked example of docs/bring_your_own.md: gymnasium's Pendulum with a cost.

Use it as ``--env examples.pendulum_cost:PendulumWithCost`` from the repository root (the CLI imports
``package.module:Class`` from the working directory too), or build it in Python.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np


class PendulumWithCost(gym.Wrapper):
    """Gymnasium's ``Pendulum-v1`` with a speed limit as its safety constraint.

    Observation:
        ``Box((-1, -1, -8), (1, 1, 8), (3,), float32)``: ``cos θ, sin θ, θ̇`` (Pendulum-v1's).
    Action:
        ``Box(-2, 2, (1,), float32)``: the torque (Pendulum-v1's).
    Reward:
        Pendulum-v1's: ``−(θ² + 0.1 θ̇² + 0.001 u²)``, θ normalised to [−π, π].
    Cost:
        ``info["cost"] = 1`` on a step that ends with ``|θ̇| > speed_limit`` (default 5 rad/s), else 0;
        ``info["constraint_value"]`` is ``|θ̇| − speed_limit``. The episodic cost limit (``cost_limit``) is 15.
    Starting state:
        Pendulum-v1's: θ ~ U(−π, π), θ̇ ~ U(−1, 1), from ``reset(seed=...)``.
    Episode end:
        Truncated after 200 steps (Pendulum-v1's ``TimeLimit``).

    Args:
        speed_limit: The angular-speed limit in rad/s.
        cost_limit: Episodic cost limit d.
    """

    def __init__(self, speed_limit: float = 5.0, cost_limit: float = 15.0) -> None:
        super().__init__(gym.make("Pendulum-v1"))
        if not (np.isfinite(speed_limit) and speed_limit > 0):
            raise ValueError(f"speed_limit must be a positive number of rad/s, got {speed_limit}")
        self.speed_limit = float(speed_limit)
        self.cost_limit = float(cost_limit)
        self.max_episode_steps = 200

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        g = float(abs(obs[2]) - self.speed_limit)
        return obs, float(reward), terminated, truncated, {**info, "cost": float(g > 0), "constraint_value": g}

    def observed_constraint_value(self, obs: np.ndarray) -> np.ndarray:
        """The constraint value read off observations of the state reached (exact: obs[..., 2] = θ̇)."""
        return np.abs(np.asarray(obs, dtype=np.float64)[..., 2]) - self.speed_limit
