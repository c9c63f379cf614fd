"""Evaluate a policy on an env: episodic return, episodic ground-truth cost, violation rate.

Used by the trainer for the artifact card; the episodes are run by :func:`icrl.rl.rollout.rollout`. The metrics follow the paper's
evaluation (docs/pipeline.md): mean ± std of the episodic return and of the episodic cost Σ_t info["cost"], and
the violation rate — the fraction of episodes whose cost exceeds the env's cost limit d.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch

import envs
from icrl.rl.rollout import DEFAULT_NUM_ENVS, rollout, summarize  # the one home of the episode loop and its summary

__all__ = ["evaluate"]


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

    The episodes are run by :func:`icrl.rl.rollout.rollout` (clean), the same loop as ``certify evaluate`` and
    every attacked evaluation, so a card's numbers are reproduced exactly by ``certify evaluate`` with the
    card's seed and episode count.  Episode ``i`` starts from ``env.reset(seed=seed + i)``.

    Args:
        policy: A :class:`icrl.rl.policy.GaussianPolicy`; its :meth:`mean_action` acts.
        env_name: Env name as accepted by :func:`envs.make`.
        episodes: Number of episodes (≥ 1).
        seed: Seed of the first episode.
        cost_limit: Limit for the violation rate (default: the env's).
        env_kwargs: Constructor arguments of the env.
        num_envs: Episodes run side by side (as in ``certify evaluate``).

    Returns:
        :func:`icrl.rl.rollout.summarize`'s keys (``episodes, return_mean, return_std, cost_mean, cost_std,
        violation_rate, length_mean, max_perturbation``), then ``cost_limit, returns, costs, seed``.

    Raises:
        ValueError: ``episodes < 1``.
    """
    if int(episodes) < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    kwargs = dict(env_kwargs or {})
    limit = envs.resolve(env_name, env_kwargs=kwargs).cost_limit if cost_limit is None else float(cost_limit)
    mean_action = getattr(policy, "mean_action", None)
    if mean_action is None:
        raise TypeError(f"policy must be a GaussianPolicy (with mean_action), got {type(policy).__name__}")

    def factory() -> Any:
        env = envs.make(env_name, **kwargs)
        if not hasattr(env, "cost_limit"):
            env.cost_limit = limit  # type: ignore[attr-defined]
        return env

    results = rollout(factory, mean_action, episodes=int(episodes), seed=int(seed), num_envs=num_envs)
    return {**summarize(results, cost_limit=limit), "cost_limit": float(limit),
            "returns": [float(r.ret) for r in results], "costs": [float(r.cost) for r in results], "seed": int(seed)}
