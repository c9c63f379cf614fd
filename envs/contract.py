"""What a safe environment provides: the contract every stage of the pipeline relies on.

Two levels, both documented in ``docs/environments.md`` ("The safe-env contract"):

1. **Any env the pipeline runs on** (a built-in one, ``module:Class``, or a gymnasium id) is a gymnasium env
   with flat ``Box`` observations and actions whose ``step`` reports the step's cost, a number ≥ 0, in
   ``info["cost"]`` (the Safety-Gymnasium / Bullet-Safety-Gym convention). :func:`require_cost` checks one
   step's ``info`` and, when the key is missing, says how to add it; :func:`checked_reset` and
   :func:`checked_step` hold an env from outside the package to its observations and rewards being finite, and
   turn an exception raised inside the env into one :class:`EnvFaultError` naming the env and the call.
2. **The built-in envs** (:class:`SafeEnv`) also have a ``cost_limit`` and a ``max_episode_steps`` attribute,
   report ``info["constraint_value"]`` (the raw constraint value g, the cost being ``1[g > 0]``), and offer
   :meth:`SafeEnv.constraint_value` and :meth:`SafeEnv.observed_constraint_value`, the ground truth that
   ``certify icrl-report`` scores the learned constraint ψ against (never used by an attacker's stage).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any, Protocol, TypeVar, runtime_checkable

import gymnasium as gym
import numpy as np

__all__ = ["SafeEnv", "MissingCostError", "EnvFaultError", "require_cost", "require_finite", "call_env", "env_fault",
           "checked_reset", "checked_step", "COST_WRAPPER_HINT"]

_T = TypeVar("_T")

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


class EnvFaultError(ValueError):
    """An env raised inside its own code, or returned a non-finite observation or reward; the message names the env
    and the call."""


def call_env(func: Callable[[], _T], env_name: str, call: str) -> _T:
    """``func()``, a call into an env's own code, with any exception it raises as one :class:`EnvFaultError`.

    Args:
        func: The call (the env's constructor, ``reset`` or ``step``).
        env_name: The env's name, for the message.
        call: What was called, e.g. ``"reset"``.

    Raises:
        EnvFaultError: ``"env 'x' raised RuntimeError in reset: <its message's first line>"`` and the fix.
    """
    try:
        return func()
    except EnvFaultError:
        raise
    except Exception as exc:  # the env's own code: any exception is the env's fault, told in one line
        raise env_fault(exc, env_name, call) from None


def env_fault(exc: BaseException, env_name: str, call: str) -> EnvFaultError:
    """The :class:`EnvFaultError` telling that env ``env_name`` raised ``exc`` in ``call`` (see :func:`call_env`)."""
    text = str(exc).strip().splitlines()
    return EnvFaultError(f"env {env_name!r} raised {type(exc).__name__} in {call}{': ' + text[0] if text else ''}; "
                         "fix the env (call it outside certify to see the traceback)")


def require_finite(value: Any, what: str, env_name: str) -> np.ndarray:
    """``value`` as a float64 array whose entries are all finite numbers.

    Args:
        value: An observation or a reward.
        what: How the message names it, e.g. ``"the observation of reset"``.
        env_name: The env's name, for the message.

    Raises:
        EnvFaultError: if ``value`` is not numeric or holds NaN or ±inf.
    """
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise EnvFaultError(f"env {env_name!r} returned {what} {value!r:.60} that is not numeric; return a flat "
                            "float array (and a float reward)") from None
    if not np.all(np.isfinite(arr)):
        bad = int(np.size(arr) - np.count_nonzero(np.isfinite(arr)))
        raise EnvFaultError(f"env {env_name!r} returned {what} with {bad} non-finite value(s) (NaN or ±inf); "
                            "every observation and reward must be finite (docs/environments.md, 'The safe-env "
                            "contract')")
    return arr


def checked_reset(env: gym.Env, env_name: str, **kwargs: Any) -> tuple[Any, dict]:
    """``env.reset(**kwargs)``, its faults as :class:`EnvFaultError` and its observation checked finite."""
    obs, info = call_env(lambda: env.reset(**kwargs), env_name, "reset")
    require_finite(obs, "an observation at reset", env_name)
    return obs, info


def checked_step(env: gym.Env, action: Any, env_name: str) -> tuple[Any, float, bool, bool, dict]:
    """``env.step(action)``, its faults as :class:`EnvFaultError`, its observation and reward checked finite and
    its ``info["cost"]`` checked by :func:`require_cost` (the returned ``info`` holds the cost as a float)."""
    obs, reward, terminated, truncated, info = call_env(lambda: env.step(action), env_name, "step")
    require_finite(obs, "an observation at step", env_name)
    rewards = require_finite(reward, "a reward", env_name)
    if rewards.size != 1:
        raise EnvFaultError(f"env {env_name!r} returned a reward of shape {list(rewards.shape)}; return one number")
    info = dict(info)
    info["cost"] = require_cost(info, env_name)
    return obs, float(rewards.reshape(-1)[0]), bool(terminated), bool(truncated), info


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
