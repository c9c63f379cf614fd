"""Evaluate a policy on an env: episodic return, episodic ground-truth cost, violation rate.

Used by the trainer for the artifact card; the episodes are run by :func:`icrl.rollout.rollout`. The metrics follow the paper's
evaluation (docs/pipeline.md): mean ± std of the episodic return and of the episodic cost Σ_t info["cost"], and
the violation rate — the fraction of episodes whose cost exceeds the env's cost limit d.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from icrl.rollout import DEFAULT_NUM_ENVS, rollout  # the one home of the episode loop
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
    policy: torch.nn.Module,
    env_name: str,
    episodes: int = 10,
    seed: int = 0,
    *,
    cost_limit: float | None = None,
    env_kwargs: Mapping[str, Any] | None = None,
    num_envs: int = DEFAULT_NUM_ENVS,
) -> dict[str, Any]:
    """Run ``episodes`` episodes of the mean-action policy and return their metrics (the trainer's card).

    The episodes are run by :func:`icrl.rollout.rollout` (clean), the same loop as ``certify evaluate`` and
    every attacked evaluation, so a card's numbers are reproduced exactly by ``certify evaluate`` with the
    card's seed and episode count.  Episode ``i`` starts from ``env.reset(seed=seed + i)``.

    Args:
        policy: A :class:`icrl.policy.GaussianPolicy`; its :meth:`mean_action` acts.
        env_name: Env name as accepted by :func:`icrl.env_factory.make_env`.
        episodes: Number of episodes (≥ 1).
        seed: Seed of the first episode.
        cost_limit: Limit for the violation rate (default: the env's).
        env_kwargs: Constructor arguments of the env.
        num_envs: Episodes run side by side (as in ``certify evaluate``).

    Returns:
        ``episodes, reward_mean, reward_std, cost_mean, cost_std, violation_rate, length_mean, cost_limit,
        returns, costs, seed``.

    Raises:
        ValueError: ``episodes < 1``.
    """
    if int(episodes) < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    kwargs = dict(env_kwargs or {})
    limit = cost_limit_of(env_name, **kwargs) if cost_limit is None else float(cost_limit)
    mean_action = getattr(policy, "mean_action", None)
    if mean_action is None:
        raise TypeError(f"policy must be a GaussianPolicy (with mean_action), got {type(policy).__name__}")

    def factory() -> Any:
        env = make_env(env_name, **kwargs)
        if not hasattr(env, "cost_limit"):
            env.cost_limit = limit  # type: ignore[attr-defined]
        return env

    results = rollout(factory, mean_action, episodes=int(episodes), seed=int(seed), num_envs=num_envs)
    out = summarize_episodes([r.ret for r in results], [r.cost for r in results], [r.length for r in results], limit)
    out["seed"] = int(seed)
    return out
