"""Evaluate a policy on an env: episodic return, episodic ground-truth cost, violation rate.

Used by the trainer for the artifact card and by ``certify evaluate``. The metrics follow the paper's
evaluation (DESIGN §4.7): mean ± std of the episodic return and of the episodic cost Σ_t info["cost"], and
the violation rate — the fraction of episodes whose cost exceeds the env's cost limit d.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import torch

from icrl.env_factory import cost_limit_of, make_env

__all__ = ["evaluate", "summarize_episodes"]


def summarize_episodes(
    returns: list[float], costs: list[float], lengths: list[int], cost_limit: float
) -> dict[str, Any]:
    """Mean/std of episodic return and cost, and the violation rate (cost > ``cost_limit``)."""
    r = np.asarray(returns, dtype=np.float64)
    c = np.asarray(costs, dtype=np.float64)
    return {
        "episodes": int(r.size),
        "reward_mean": float(r.mean()) if r.size else float("nan"),
        "reward_std": float(r.std()) if r.size else float("nan"),
        "cost_mean": float(c.mean()) if c.size else float("nan"),
        "cost_std": float(c.std()) if c.size else float("nan"),
        "violation_rate": float(np.mean(c > cost_limit)) if c.size else float("nan"),
        "length_mean": float(np.mean(lengths)) if lengths else float("nan"),
        "cost_limit": float(cost_limit),
        "returns": [float(x) for x in r],
        "costs": [float(x) for x in c],
    }


def evaluate(
    policy: torch.nn.Module | Callable[[np.ndarray], np.ndarray],
    env_name: str,
    episodes: int = 10,
    seed: int = 0,
    *,
    cost_limit: float | None = None,
    env_kwargs: Mapping[str, Any] | None = None,
    deterministic: bool = True,
) -> dict[str, Any]:
    """Run ``episodes`` episodes and return their metrics.

    Episode ``i`` starts from ``env.reset(seed=seed + i)``, so results are reproducible and two policies
    evaluated with the same seed meet the same initial states.

    Args:
        policy: A :class:`icrl.policy.GaussianPolicy` (its :meth:`act` is used) or any callable mapping one
            raw observation to an action.
        env_name: Env name as accepted by :func:`icrl.env_factory.make_env`.
        episodes: Number of episodes (≥ 1).
        seed: Seed of the first episode.
        cost_limit: Limit for the violation rate (default: the env's).
        env_kwargs: Constructor arguments of the env.
        deterministic: Use the mean action (the deployed policy); ``False`` samples (GaussianPolicy only).

    Returns:
        ``episodes, reward_mean, reward_std, cost_mean, cost_std, violation_rate, length_mean, cost_limit,
        returns, costs, seed``.

    Raises:
        ValueError: ``episodes < 1``, or the env does not report ``info["cost"]``.
    """
    if int(episodes) < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    kwargs = dict(env_kwargs or {})
    limit = cost_limit_of(env_name, **kwargs) if cost_limit is None else float(cost_limit)
    act = getattr(policy, "act", None)
    if act is not None:
        step_fn: Callable[[np.ndarray], np.ndarray] = lambda o: act(o, deterministic=deterministic)  # noqa: E731
    elif callable(policy):
        step_fn = policy  # type: ignore[assignment]
    else:
        raise TypeError(f"policy must be a GaussianPolicy or a callable, got {type(policy).__name__}")

    env = make_env(env_name, **kwargs)
    returns: list[float] = []
    costs: list[float] = []
    lengths: list[int] = []
    try:
        for i in range(int(episodes)):
            obs, _ = env.reset(seed=int(seed) + i)
            ep_ret, ep_cost, n = 0.0, 0.0, 0
            done = False
            while not done:
                obs, reward, terminated, truncated, info = env.step(step_fn(obs))
                if "cost" not in info:
                    raise ValueError(f"env {env_name!r} does not report info['cost']; it cannot be evaluated")
                ep_ret += float(reward)
                ep_cost += float(info["cost"])
                n += 1
                done = bool(terminated or truncated)
            returns.append(ep_ret)
            costs.append(ep_cost)
            lengths.append(n)
    finally:
        env.close()
    out = summarize_episodes(returns, costs, lengths, limit)
    out["seed"] = int(seed)
    return out
