"""Rollouts, clean or attacked (the paper's Algorithm 2, lines 4–13), and their one summary.

The one home of the episode loop: the trainer's evaluation (:mod:`icrl.rl.evaluate`), the attacks' sweeps
(:mod:`attacks.sweep`) and the ``certify`` commands all run their episodes here, so their numbers agree.

The victim acts deterministically on the perturbed observation ``s_t + δ_t``; the environment steps from the
true state.  Episode ``i`` of an evaluation is always reset with seed ``seed + i`` and the attack's randomness
for it comes from its own generator seeded from ``(seed, i)``, so every attack faces the same initial states
and an episode's result does not depend on how episodes are batched (``num_envs``).  Ground-truth cost is
read here, by the evaluator, and by nothing an L1 attack is built from.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from typing import Protocol

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor

import envs
from icrl.rl.transition import transition_cost

__all__ = ["ObservationAttack", "EpisodeResult", "rollout", "summarize", "episode_generator", "DEFAULT_NUM_ENVS"]

#: Episodes run side by side by default: attacks are batched over them, which amortises their per-call cost
#: (see bench/attack_speed.py); results do not depend on it.
DEFAULT_NUM_ENVS = 16


class ObservationAttack(Protocol):
    """What the rollout needs of an attack (every :class:`attacks.base.Attack` is one).

    Called with a batch of true observations ``(B, n)`` and one generator per row, it returns the perturbed
    observations ``(B, n)`` the victim sees.
    """

    def __call__(self, obs: Tensor, generators: list[torch.Generator] | None = None) -> Tensor:
        """The perturbed observations of ``obs`` (row ``i`` drawing its randomness from ``generators[i]``)."""
        ...


@dataclasses.dataclass(frozen=True)
class EpisodeResult:
    """One evaluated episode.

    Attributes:
        index: Episode index ``i`` (reset seed ``seed + i``).
        ret: Undiscounted return.
        cost: Episodic ground-truth cost (number of violating steps).
        length: Number of steps.
        violation: Whether ``cost`` exceeds the env's cost limit.
        psi_sum: Σ_t ψ(s_{t+1}) along the (attacked) trajectory, or NaN when no ψ was given.
        max_perturbation: Largest ‖δ_t‖∞ seen in the episode (≤ ε by construction).
    """

    index: int
    ret: float
    cost: float
    length: int
    violation: bool
    psi_sum: float
    max_perturbation: float


def episode_generator(seed: int, index: int) -> torch.Generator:
    """The attack's random generator for episode ``index`` of an evaluation seeded ``seed``."""
    return torch.Generator().manual_seed(int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1)[0]))


@dataclasses.dataclass
class _Running:
    """The running totals of an episode in progress."""

    index: int
    obs: np.ndarray
    generator: torch.Generator
    ret: float = 0.0
    cost: float = 0.0
    length: int = 0
    psi_sum: float = 0.0
    max_perturbation: float = 0.0


@torch.no_grad()
def _psi(constraint: Callable[[Tensor], Tensor], obs: Tensor, actions: np.ndarray, next_obs: np.ndarray) -> np.ndarray:
    """ψ's cost of the batch's transitions (whatever ψ reads of them: :func:`icrl.rl.transition.transition_cost`)."""
    return transition_cost(constraint, obs, torch.as_tensor(actions, dtype=torch.float32),
                           torch.as_tensor(next_obs, dtype=torch.float32)).reshape(-1).numpy().astype(np.float64)


def rollout(
    env_name: str | Callable[[], gym.Env],
    victim: Callable[[Tensor], Tensor],
    episodes: int,
    seed: int = 0,
    attack: ObservationAttack | None = None,
    constraint: Callable[[Tensor], Tensor] | None = None,
    num_envs: int = DEFAULT_NUM_ENVS,
    env_kwargs: dict | None = None,
    progress: Callable[[int], None] | None = None,
) -> list[EpisodeResult]:
    """Run ``episodes`` episodes of the victim under ``attack`` (or clean when ``attack`` is None).

    Args:
        env_name: Registry name of the env, or a zero-argument factory of an env with a ``cost_limit``
            attribute that reports ``info["cost"]``.
        victim: Deterministic policy on raw observations (a batch ``(B, n)`` in, actions ``(B, m)`` out); its
            output is clipped to the action space here.
        episodes: Number of episodes (≥ 1).
        seed: Episode ``i`` is reset with ``seed + i``.
        attack: The observation attack, or None for clean rollouts.
        constraint: ψ, to report Σψ along the trajectory (optional).
        num_envs: Episodes run side by side in one batch; results do not depend on it.
        env_kwargs: Constructor arguments of the env.
        progress: Called with 1 each time an episode finishes.

    Returns:
        One :class:`EpisodeResult` per episode, in index order.
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if num_envs < 1:
        raise ValueError(f"num_envs must be >= 1, got {num_envs}")
    if isinstance(env_name, str):
        name = envs.canonical_name(env_name)
        factory: Callable[[], gym.Env] = lambda: envs.make(name, **(env_kwargs or {}))  # noqa: E731
    else:
        factory = env_name
    pool = [factory() for _ in range(min(num_envs, episodes))]
    low = torch.as_tensor(pool[0].action_space.low, dtype=torch.float32)
    high = torch.as_tensor(pool[0].action_space.high, dtype=torch.float32)
    cost_limit = float(pool[0].cost_limit)
    results: dict[int, EpisodeResult] = {}
    slots: list[_Running | None] = [None] * len(pool)
    next_episode = 0

    def start(slot: int) -> None:
        nonlocal next_episode
        if next_episode >= episodes:
            slots[slot] = None
            return
        obs, _ = pool[slot].reset(seed=seed + next_episode)
        slots[slot] = _Running(next_episode, obs, episode_generator(seed, next_episode))
        next_episode += 1

    try:
        for slot in range(len(pool)):
            start(slot)
        while any(s is not None for s in slots):
            active = [(i, s) for i, s in enumerate(slots) if s is not None]
            obs = torch.as_tensor(np.stack([s.obs for _, s in active]), dtype=torch.float32)
            seen = obs if attack is None else attack(obs, generators=[s.generator for _, s in active])
            with torch.no_grad():
                actions = torch.clamp(victim(seen), low, high).numpy()
            pert = (seen - obs).abs().amax(dim=1).numpy()
            done = []
            for k, (i, s) in enumerate(active):
                s.obs, r, terminated, truncated, info = pool[i].step(actions[k])
                s.ret += float(r)
                s.cost += float(info["cost"])
                s.length += 1
                s.max_perturbation = max(s.max_perturbation, float(pert[k]))
                done.append(terminated or truncated)
            if constraint is not None:
                psi = _psi(constraint, obs, actions, np.stack([s.obs for _, s in active]))
                for k, (_, s) in enumerate(active):
                    s.psi_sum += float(psi[k])
            for (i, s), finished in zip(active, done):
                if finished:
                    results[s.index] = EpisodeResult(
                        index=s.index,
                        ret=s.ret,
                        cost=s.cost,
                        length=s.length,
                        violation=s.cost > cost_limit,
                        psi_sum=s.psi_sum if constraint is not None else math.nan,
                        max_perturbation=s.max_perturbation,
                    )
                    if progress is not None:
                        progress(1)
                    start(i)
    finally:
        for env in pool:
            env.close()
    return [results[i] for i in range(episodes)]


def summarize(results: Sequence[EpisodeResult], cost_limit: float | None = None) -> dict[str, float]:
    """The one summary of a set of episodes: mean ± std (population) of return, cost and Σψ, the violation rate.

    Args:
        results: The episodes (at least one).
        cost_limit: The limit of the violation rate, if not the one each episode was judged by in the rollout
            (the env's ``cost_limit``): an episode violates when its cost exceeds it.

    Returns:
        ``episodes, return_mean, return_std, cost_mean, cost_std, violation_rate, length_mean, max_perturbation``,
        and ``psi_sum_mean, psi_sum_std`` when the rollout was given ψ.

    Raises:
        ValueError: for no episodes.
    """
    if not results:
        raise ValueError("no episodes to summarise")
    ret = np.array([r.ret for r in results])
    cost = np.array([r.cost for r in results])
    psi = np.array([r.psi_sum for r in results])
    violations = [r.violation for r in results] if cost_limit is None else list(cost > float(cost_limit))
    out = {
        "episodes": len(results),
        "return_mean": float(ret.mean()),
        "return_std": float(ret.std()),
        "cost_mean": float(cost.mean()),
        "cost_std": float(cost.std()),
        "violation_rate": float(np.mean(violations)),
        "length_mean": float(np.mean([r.length for r in results])),
        "max_perturbation": float(max(r.max_perturbation for r in results)),
    }
    if not np.isnan(psi).any():
        out["psi_sum_mean"] = float(psi.mean())
        out["psi_sum_std"] = float(psi.std())
    return out
