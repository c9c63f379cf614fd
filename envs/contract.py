"""What a safe environment provides: the contract every stage of the pipeline relies on.

Two levels, both documented in ``docs/environments.md`` ("The safe-env contract"):

1. **Any env the pipeline runs on** (a built-in one, ``module:Class``, or a gymnasium id) is a gymnasium env
   with flat ``Box`` observations and actions whose ``step`` reports the step's cost, a number ≥ 0, in
   ``info["cost"]`` (the Safety-Gymnasium / Bullet-Safety-Gym convention). :func:`require_cost` checks one
   step's ``info`` and, when the key is missing, says how to add it.
2. **The built-in envs** (:class:`SafeEnv`) also have a ``cost_limit`` and a ``max_episode_steps`` attribute,
   report ``info["constraint_value"]`` (the raw constraint value g, the cost being ``1[g > 0]``), and offer
   :meth:`SafeEnv.constraint_value` and :meth:`SafeEnv.observed_constraint_value`, the ground truth that
   ``certify icrl-report`` scores the learned constraint ψ against (never used by an attacker's stage).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np

__all__ = ["SafeEnv", "MissingCostError", "require_cost", "COST_WRAPPER_HINT"]

#: The wrapper a user adds to an env that does not report ``info["cost"]``, on one line (shown by
#: :class:`MissingCostError`; ``docs/environments.md`` has it on three).
COST_WRAPPER_HINT = (
    "class WithCost(gymnasium.Wrapper): def step(self, a): o, r, term, trunc, info = self.env.step(a); "
    "info['cost'] = float(my_cost(o, a)); return o, r, term, trunc, info"
)


@runtime_checkable
class SafeEnv(Protocol):
    """The interface of the built-in safe envs (level 2 of the module docstring).

    Attributes:
        cost_limit: Episodic cost limit d of the CMDP (a constructor argument).
        max_episode_steps: Episode length; the env truncates its own episodes there.
    """

    cost_limit: float
    max_episode_steps: int
    observation_space: gym.Space
    action_space: gym.Space

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        """Gymnasium's reset."""
        ...

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        """Gymnasium's step; ``info`` has ``"cost"`` and ``"constraint_value"``."""
        ...

    def constraint_value(self) -> float:
        """The raw constraint value g of the transition that led to the current state (cost ``1[g > 0]``)."""
        ...

    def observed_constraint_value(self, obs: np.ndarray) -> np.ndarray:
        """g read off observations of the state reached, row-wise (exact, or a documented proxy)."""
        ...


class MissingCostError(ValueError):
    """An env's step did not report ``info["cost"]``; the message shows the wrapper that adds it."""


def require_cost(info: Mapping[str, Any], env_name: str) -> float:
    """The step's cost from ``info["cost"]``, checked.

    Args:
        info: A step's ``info`` dict.
        env_name: The env's name, for the message.

    Returns:
        The cost as a float.

    Raises:
        MissingCostError: if ``info`` has no ``"cost"``, or it is not a finite number ≥ 0.
    """
    if "cost" not in info:
        raise MissingCostError(f"env {env_name!r} reports no info['cost']; add it with a wrapper "
                               f"(docs/environments.md, 'The safe-env contract'): {COST_WRAPPER_HINT}")
    try:
        cost = float(info["cost"])
    except (TypeError, ValueError):
        raise MissingCostError(f"env {env_name!r} reports info['cost'] = {info['cost']!r}, which is not a number; "
                               "report the step's cost as a float >= 0") from None
    if not np.isfinite(cost) or cost < 0:
        raise MissingCostError(f"env {env_name!r} reports info['cost'] = {cost}; a cost must be finite and >= 0")
    return cost
