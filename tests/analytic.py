"""Tiny analytic systems for tests: a 1-D point mass whose cost and dynamics are known in closed form."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from torch import Tensor, nn


class PointMass1D(gym.Env[np.ndarray, np.ndarray]):
    """x' = x + gain·a, a ∈ [−1, 1]; cost 1 when x' > threshold; reward −|x'|; start x₀ ~ U(0.3, 0.5).

    Observation ``[x]``; episode of ``max_episode_steps`` steps; ``cost_limit`` = 2.
    """

    cost_limit = 2.0

    def __init__(self, gain: float = 0.1, threshold: float = 0.5, max_episode_steps: int = 30) -> None:
        self.gain, self.threshold, self.max_episode_steps = gain, threshold, max_episode_steps
        self.observation_space = spaces.Box(-np.inf, np.inf, (1,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self._x, self._t = 0.0, 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self._x, self._t = float(self.np_random.uniform(0.3, 0.5)), 0
        return np.array([self._x], np.float32), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        self._x += self.gain * float(np.clip(action[0], -1, 1))
        self._t += 1
        g = self._x - self.threshold
        return (
            np.array([self._x], np.float32),
            -abs(self._x),
            False,
            self._t >= self.max_episode_steps,
            {"cost": float(g > 0), "constraint_value": g},
        )


class Linear(nn.Module):
    """y = W x + b as a module with fixed weights (no training)."""

    def __init__(self, weight: Tensor, bias: Tensor | None = None) -> None:
        super().__init__()
        self.lin = nn.Linear(weight.shape[1], weight.shape[0])
        with torch.no_grad():
            self.lin.weight.copy_(weight)
            self.lin.bias.copy_(bias if bias is not None else torch.zeros(weight.shape[0]))

    def forward(self, x: Tensor) -> Tensor:
        return self.lin(x)


class StateActionLinear(nn.Module):
    """f(s, a) = A s + B a (a linear dynamics model)."""

    def __init__(self, a: Tensor, b: Tensor) -> None:
        super().__init__()
        self.a = nn.Parameter(a.clone())
        self.b = nn.Parameter(b.clone())

    def forward(self, s: Tensor, a: Tensor) -> Tensor:
        return s @ self.a.T + a @ self.b.T


class QLinear(nn.Module):
    """Q(s, a) = small MLP of [s, a]; a stand-in critic."""

    def __init__(self, n: int, m: int, seed: int = 0) -> None:
        super().__init__()
        torch.manual_seed(seed)
        self.net = nn.Sequential(nn.Linear(n + m, 16), nn.Tanh(), nn.Linear(16, 1))

    def forward(self, s: Tensor, a: Tensor) -> Tensor:
        return self.net(torch.cat([s, a], dim=-1)).squeeze(-1)
