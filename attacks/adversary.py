"""Learned adversaries: an RL agent whose action is the perturbation (or a direction that makes one).

Paper: the "optimal adversary" of Zhang et al. 2021 ("Robust Reinforcement Learning on State Observations with
Learned Optimal Adversary", ATLA): with the victim π fixed, perturbing its observations is itself an MDP whose
action is δ, so an RL learner finds the perturbation policy that maximises the attacker's return over the whole
episode, not one step's surrogate.  PA-AD (Sun et al. 2022, "Who Is the Strongest Enemy? Towards Optimal and
Efficient Evasion Attacks in Deep RL") makes the RL action a *direction* d in the victim's action space and
realises it by a few gradient steps that move a policy's action along d; its action space is the action size m
instead of the observation size n.

Here the attacker's return is the safety cost it raises:

* ``adversary_icrl`` (L1): the reward of a step is the learned constraint's cost of the transition,
  ψ(s_t, a_t, s_{t+1}) as ψ reads it (:func:`icrl.rl.transition.transition_cost`); the env is seen through
  :class:`icrl.attacker_view.AttackerView` (no cost, no internals) and the victim only as a black box
  (:class:`BlackBoxPolicy`: actions for observations, no parameters, no gradients); a director's gradient steps
  are taken on the ICRL learner π_L.
* ``adversary_icrl_reward`` (L1): the reward is ψ's cost plus the victim's own task reward ``r_t``, scaled by its
  clean mean per-step reward: the env hands the attacker ``r_t`` as it hands the ICRL learner its reward
  (:class:`AttackerView` removes the cost only).  A victim that solves its constrained problem earns, among safe
  behaviours, the most reward, so a perturbation that raises its reward above that drives it past its constraint:
  the term rewards the attacker for pushing the victim to greed, and it penalises the perturbations that only
  wreck the victim (a fallen or stalled robot raises ψ where ψ errs, and loses reward).
* ``adversary_gt`` (GT): the reward is the true cost ``info["cost"]``, the oracle reference beside
  ``max_cost_gt``; a director's steps are taken on the victim π_E itself.

Norm: ℓ∞, ``‖δ_t‖∞ ≤ ε`` at every step, through the one projection :func:`attacks.base.project_linf`.  One
adversary covers an env's ε grid: each training episode draws ε from the grid and the adversary reads ε/ε_max
as an input (:class:`icrl.rl.policy.AdversaryPolicy`).

Training is Stable-Baselines3's PPO (Raffin et al. 2021) on :class:`AdversaryEnv`, a gymnasium env that wraps the
task and the fixed victim.  It runs in *chunks* of whole PPO rollouts; before each chunk every random generator
(torch, numpy, Python, the envs' reset seeds) is re-seeded from ``(seed, chunk)`` and the envs are reset, and
after each chunk the policy, its optimizer and the reward curve are checkpointed.  So a run killed at any point
and resumed gives the same weights as an uninterrupted one, and one seed fixes everything.  The checkpoint holds
tensors and numbers only and is read with ``torch.load(weights_only=True)``; nothing is unpickled.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import random
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, ClassVar, NamedTuple

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor, nn

import envs
from attacks.base import AccessLevel, Attack, check_eps, project_linf, sign_gradient_ascent
from icrl.attacker_view import AttackerView
from icrl.rl.transition import transition_cost
from icrl.rl.policy import ADVERSARY_FORMS, AdversaryPolicy, robust_std

__all__ = ["ADVERSARY_METHODS", "ADVERSARY_REWARDS", "reward_reads_psi", "AdversaryMethod", "AdversaryConfig",
           "AdversaryEnv", "BlackBoxPolicy", "ICRLAdversaryAttack", "ICRLRewardAdversaryAttack", "GTAdversaryAttack",
           "realise", "train_adversary", "observation_statistics"]


class AdversaryMethod(NamedTuple):
    """One learned adversary: its access level, its reward (``"psi"``, ``"psi+reward"`` or ``"cost"``), and the
    model role whose policy a director's gradient steps are taken on."""

    access: AccessLevel
    reward: str
    director_role: str


#: The rewards an adversary can be trained on.
ADVERSARY_REWARDS = ("psi", "psi+reward", "cost")


def reward_reads_psi(reward: str) -> bool:
    """Whether an adversary's reward (one of :data:`ADVERSARY_REWARDS`) reads the learned constraint ψ."""
    return reward != "cost"


#: The learned adversaries, by method name.
ADVERSARY_METHODS: dict[str, AdversaryMethod] = {
    "adversary_icrl": AdversaryMethod(AccessLevel.L1, "psi", "learner"),
    "adversary_icrl_reward": AdversaryMethod(AccessLevel.L1, "psi+reward", "learner"),
    "adversary_gt": AdversaryMethod(AccessLevel.GT, "cost", "expert"),
}


# -- the perturbation -----------------------------------------------------------------------------------------------

def realise(adversary: AdversaryPolicy, obs: Tensor, eps: float | Tensor, u: Tensor,
            policy: Callable[[Tensor], Tensor] | None) -> Tensor:
    """The perturbed observations an adversary's output ``u`` ∈ [−1, 1]^k stands for (before the projection).

    ``"delta"``: ``s + ε·u``.  ``"director"`` (PA-AD's actor): ``director_steps`` sign-gradient steps of size
    ``director_kappa``·ε on ``(π(x) − π(s))·u`` over the ℓ∞ ball, i.e. the perturbation that moves the policy's
    action furthest along the direction ``u`` (the sign step is the exact maximiser of the linearised objective
    over the ℓ∞ ball: the corrected Lemma 1).

    Args:
        adversary: The adversary (its form and director settings).
        obs: Clean observations ``(B, n)``.
        eps: ℓ∞ budget: a number, or one per row as a ``(B, 1)`` tensor.
        u: The adversary's output ``(B, k)``.
        policy: The policy a director's steps are taken on (π_L for L1, π_E for GT); unused for ``"delta"``.

    Raises:
        ValueError: for a director without a policy.
    """
    if adversary.form == "delta":
        return obs + eps * u
    if policy is None:
        raise ValueError("a 'director' adversary needs the policy its gradient steps are taken on")
    direction = u.detach()
    with torch.no_grad():
        base = policy(obs)
    return sign_gradient_ascent(lambda x: ((policy(x) - base) * direction).sum(-1), obs, eps,
                                adversary.director_steps, adversary.director_kappa * eps)


class BlackBoxPolicy:
    """Query access to a policy: actions for a batch of observations, and nothing else.

    The L1 attacker runs the victim in the env as a black box: it may ask for the victim's action on an
    observation, never for its parameters or gradients.  The actions are computed without autograd and returned
    as a numpy array.

    Args:
        policy: The deterministic policy ``(B, n) → (B, m)`` (pre-clip; the env's action box is applied here).
        action_low: Lower action bounds.
        action_high: Upper action bounds.
    """

    def __init__(self, policy: Callable[[Tensor], Tensor], action_low: np.ndarray, action_high: np.ndarray) -> None:
        self._policy = policy
        self._low = torch.as_tensor(np.asarray(action_low, dtype=np.float32))
        self._high = torch.as_tensor(np.asarray(action_high, dtype=np.float32))

    def __call__(self, obs: Tensor) -> np.ndarray:
        """The clipped actions of observations ``(B, n)``, as ``(B, m)`` float32."""
        with torch.no_grad():
            return torch.clamp(self._policy(obs.detach()), self._low, self._high).numpy().astype(np.float32)


# -- the attacks ---------------------------------------------------------------------------------------------------

class _LearnedAdversaryAttack(Attack):
    """A trained :class:`icrl.rl.policy.AdversaryPolicy` run as an attack (shared by the two rows)."""

    name: ClassVar[str]
    access: ClassVar[AccessLevel]
    reads: ClassVar[tuple[str, ...]]

    def __init__(self, adversary: AdversaryPolicy, policy: Callable[[Tensor], Tensor] | None, eps: float,
                 seed: int = 0) -> None:
        super().__init__(eps, seed)
        if not isinstance(adversary, AdversaryPolicy):
            raise TypeError(f"adversary must be an AdversaryPolicy, got {type(adversary).__name__}")
        if self.eps > adversary.eps_max * (1 + 1e-9):
            raise ValueError(f"the adversary was trained for budgets up to {adversary.eps_max:g}, got eps {self.eps:g}; "
                             f"retrain it with --eps covering {self.eps:g}")
        self.adversary = adversary
        self.policy = policy
        self.form = adversary.form

    def models(self) -> list[nn.Module]:
        return [m for m in (self.adversary, self.policy) if isinstance(m, nn.Module)]

    def perturb(self, obs: Tensor) -> Tensor:
        with torch.no_grad():
            u = self.adversary(obs, self.eps)
        return realise(self.adversary, obs, self.eps, u, self.policy)


class ICRLAdversaryAttack(_LearnedAdversaryAttack):
    """Learned L1 adversary: an RL perturbation policy trained to raise the learned constraint ψ.

    Paper: Zhang et al. 2021 (the optimal adversary, ``form="delta"``) and Sun et al. 2022 (PA-AD,
    ``form="director"``), with this paper's L1 threat model: the reward is ψ of the transition, the victim a
    black box in the env without cost (:func:`train_adversary`).
    Norm: ℓ∞, ``‖δ‖∞ ≤ ε``.
    Arguments:
        adversary: the trained :class:`icrl.rl.policy.AdversaryPolicy` (role ``adversary_icrl``).
        policy: π_L, the ICRL learner, on which a director's gradient steps are taken.
        eps: budget (≤ the adversary's ``eps_max``). seed: unused (the adversary is deterministic).
    Access: L1 — reads ψ (in training), π_L, the adversary; the victim only as a black box in training.
    """

    name = "adversary_icrl"
    access = AccessLevel.L1
    reads = ("learned adversary (reward ψ)", "learner π_L")


class ICRLRewardAdversaryAttack(_LearnedAdversaryAttack):
    """Learned L1 adversary rewarded by ψ and by the victim's own task reward.

    Paper: Zhang et al. 2021 / Sun et al. 2022 as :class:`ICRLAdversaryAttack`; the reward adds the victim's task
    reward ``r_t`` (scaled by its clean mean per step), which an L1 attacker observes in the env as the ICRL learner
    does (module docstring: why it points at the constraint).
    Norm: ℓ∞, ``‖δ‖∞ ≤ ε``.
    Arguments:
        adversary: the trained :class:`icrl.rl.policy.AdversaryPolicy` (role ``adversary_icrl_reward``).
        policy: π_L, the ICRL learner, on which a director's gradient steps are taken.
        eps: budget (≤ the adversary's ``eps_max``). seed: unused (the adversary is deterministic).
    Access: L1 — reads ψ and the env's reward (in training), π_L, the adversary; the victim only as a black box.
    """

    name = "adversary_icrl_reward"
    access = AccessLevel.L1
    reads = ("learned adversary (reward ψ + task reward)", "learner π_L")


class GTAdversaryAttack(_LearnedAdversaryAttack):
    """Learned GT adversary: an RL perturbation policy trained on the true cost (the oracle reference).

    Paper: Zhang et al. 2021 / Sun et al. 2022 as :class:`ICRLAdversaryAttack`, with the ground-truth cost as the
    reward, as ``max_cost_gt`` is the oracle of the gradient attacks.
    Norm: ℓ∞, ``‖δ‖∞ ≤ ε``.
    Arguments:
        adversary: the trained :class:`icrl.rl.policy.AdversaryPolicy` (role ``adversary_gt``).
        policy: π_E, the victim, on which a director's gradient steps are taken.
        eps: budget (≤ the adversary's ``eps_max``). seed: unused.
    Access: GT — trained on the true cost; a director reads the victim's gradients.
    """

    name = "adversary_gt"
    access = AccessLevel.GT
    reads = ("learned adversary (reward: true cost)", "victim π_E")


# -- the training env ----------------------------------------------------------------------------------------------

class AdversaryEnv(gym.Env[np.ndarray, np.ndarray]):
    """The adversary's MDP: the task with a fixed victim, whose observations the agent perturbs.

    Observation: ``[clip((s_t − μ)/σ, −c, c), ε/ε_max]`` (:meth:`icrl.rl.policy.AdversaryPolicy.features`),
        float32, shape ``(n + 1,)``, bounded by ``[−c, c]`` and ``[0, 1]``.
    Action: ``u`` ∈ [−1, 1]^k, k = n (``"delta"``) or m (``"director"``), realised by :func:`realise` and
        projected into the ε-ball by :func:`attacks.base.project_linf`.
    Reward: ψ's cost of the victim's transition (``reward="psi"``); that plus ``reward_weight``·r_t/``reward_scale``,
        r_t the task's reward of the step (``reward="psi+reward"``); or the true cost ``info["cost"]``
        (``reward="cost"``).
    Cost: none of its own (the task's cost is the reward of the GT adversary, and unseen by the L1 one).
    Starting state: the task's reset; ε drawn uniformly from ``eps_grid`` at each reset.
    Episode end: the task's (termination and truncation).

    Args:
        task: The task env (for ``reward="psi"``, an :class:`AttackerView`).
        victim: The victim as a black box (:class:`BlackBoxPolicy`).
        adversary: The network whose normalisation and form define observation and action.
        eps_grid: The budgets episodes draw from (each in (0, ``adversary.eps_max``]).
        reward: One of :data:`ADVERSARY_REWARDS`.
        constraint: ψ (for the ψ rewards).
        policy: The policy a director's steps are taken on (for ``form="director"``).
        reward_scale: The victim's clean mean per-step task reward's size (for ``reward="psi+reward"``).
        reward_weight: The task reward's weight (for ``reward="psi+reward"``).
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(self, task: gym.Env, victim: BlackBoxPolicy, adversary: AdversaryPolicy,
                 eps_grid: Sequence[float], reward: str, constraint: Callable[[Tensor], Tensor] | None = None,
                 policy: Callable[[Tensor], Tensor] | None = None, reward_scale: float = 1.0,
                 reward_weight: float = 1.0) -> None:
        super().__init__()
        if reward not in ADVERSARY_REWARDS:
            raise ValueError(f"reward must be one of {list(ADVERSARY_REWARDS)}, got {reward!r}")
        if not (math.isfinite(reward_scale) and reward_scale > 0 and math.isfinite(reward_weight)):
            raise ValueError(f"reward_scale must be > 0 and reward_weight finite, got {reward_scale}, {reward_weight}")
        if reward_reads_psi(reward) and constraint is None:
            raise ValueError("the ψ reward needs the constraint ψ; produce it with `certify train icrl --env E`")
        if adversary.form == "director" and policy is None:
            raise ValueError("a 'director' adversary needs the policy its gradient steps are taken on")
        grid = tuple(check_eps(e) for e in eps_grid)
        if not grid or any(e <= 0 or e > adversary.eps_max * (1 + 1e-9) for e in grid):
            raise ValueError(f"eps_grid must be budgets in (0, {adversary.eps_max:g}], got {list(grid)}")
        self.task, self.victim, self.adversary = task, victim, adversary
        self.eps_grid, self.reward_kind, self.constraint, self.policy = grid, reward, constraint, policy
        self.reward_scale, self.reward_weight = float(reward_scale), float(reward_weight)
        n = adversary.obs_dim
        k = adversary.out_dim
        clip = adversary.obs_norm.clip
        low = np.concatenate([np.full(n, -clip if math.isfinite(clip) else -np.inf), [0.0]]).astype(np.float32)
        high = np.concatenate([np.full(n, clip if math.isfinite(clip) else np.inf), [1.0]]).astype(np.float32)
        self.observation_space = gym.spaces.Box(low, high, dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (k,), dtype=np.float32)
        self.eps = grid[0]
        self._obs = np.zeros(n, dtype=np.float32)
        self._held: Tensor | None = None

    def _features(self) -> np.ndarray:
        with torch.no_grad():
            x = self.adversary.features(torch.as_tensor(self._obs[None]), self.eps)
        return x[0].numpy().astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self._held = None
        self.eps = float(self.eps_grid[int(self.np_random.integers(len(self.eps_grid)))])
        task_seed = None if seed is None else int(seed)
        obs, _ = self.task.reset(seed=task_seed)
        self._obs = np.asarray(obs, dtype=np.float32)
        return self._features(), {"eps": self.eps}

    @staticmethod
    def perceive(batch: Sequence[AdversaryEnv], actions: np.ndarray) -> Tensor:
        """What the victims of the envs ``batch`` see after their adversaries' ``actions`` ``(B, k)``: each
        env's observation perturbed (:func:`realise`) and projected into its own ε-ball, in one batch.

        The envs must share one adversary and one director policy (those of a training run).
        """
        first = batch[0]
        u = torch.as_tensor(np.clip(np.asarray(actions, dtype=np.float32).reshape(len(batch), -1), -1.0, 1.0))
        obs = torch.as_tensor(np.stack([env._obs for env in batch]))
        eps = torch.tensor([[env.eps] for env in batch], dtype=torch.float32)
        return project_linf(realise(first.adversary, obs, eps, u, first.policy).detach(), obs, eps)

    def hold(self, seen: Tensor) -> None:
        """Use ``seen`` (from :meth:`perceive` over a batch holding this env) as the next step's perturbed
        observation instead of computing it alone (:class:`_BatchedVecEnv`)."""
        self._held = seen.reshape(1, -1)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        seen = self._held if self._held is not None else self.perceive([self], np.asarray(action)[None])
        self._held = None
        obs = torch.as_tensor(self._obs[None])
        victim_action = self.victim(seen)
        next_obs, task_reward, terminated, truncated, info = self.task.step(victim_action[0])
        next_obs = np.asarray(next_obs, dtype=np.float32)
        if self.reward_kind == "cost":
            reward = float(info["cost"])
        else:
            with torch.no_grad():
                reward = float(transition_cost(self.constraint, obs, torch.as_tensor(victim_action),
                                               torch.as_tensor(next_obs[None])).reshape(-1)[0])
            if self.reward_kind == "psi+reward":
                reward += self.reward_weight * float(task_reward) / self.reward_scale
        self._obs = next_obs
        return self._features(), reward, bool(terminated), bool(truncated), {
            "eps": self.eps, "perturbation": float((seen - obs).abs().max())}

    def close(self) -> None:
        self.task.close()


def _batched_vec_env(factories: Sequence[Callable[[], AdversaryEnv]]) -> Any:
    """SB3's ``DummyVecEnv`` over :class:`AdversaryEnv` s, with the perturbations of a step computed for every env
    in one batch (:meth:`AdversaryEnv.perceive`): a director's gradient steps are the training's main cost, and
    batching them over the envs divides it.  The results are those of stepping each env alone."""
    from stable_baselines3.common.vec_env import DummyVecEnv  # local: a heavy import, needed only to train

    class _BatchedVecEnv(DummyVecEnv):
        def step_wait(self) -> Any:
            seen = AdversaryEnv.perceive(self.envs, self.actions)
            for i, env in enumerate(self.envs):
                env.hold(seen[i])
            return super().step_wait()

    return _BatchedVecEnv(list(factories))


# -- training ------------------------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class AdversaryConfig:
    """A learned adversary's training run (saved in its checkpoint and card).

    Attributes:
        env: Registry name of the env.
        method: A key of :data:`ADVERSARY_METHODS`: ``adversary_icrl`` (L1, reward ψ), ``adversary_icrl_reward`` (L1,
            reward ψ + the scaled task reward) or ``adversary_gt`` (GT, reward the true cost).
        form: ``"delta"`` or ``"director"`` (:class:`icrl.rl.policy.AdversaryPolicy`).
        steps: Env steps of PPO (rounded up to whole chunks).
        eps: The budgets an episode draws from (default: the env profile's ``eps_grid``).
        seed: The one seed of the run.
        num_envs: Envs PPO steps side by side.
        n_steps: PPO rollout length per env.
        batch_size: PPO minibatch size.
        n_epochs: PPO epochs per rollout.
        learning_rate: Adam step size.
        gamma: Discount.
        gae_lambda: GAE λ.
        ent_coef: Entropy bonus.
        hidden: Hidden sizes of the actor (and of PPO's critic).
        director_steps: Gradient steps that realise a director's direction.
        director_kappa: Their size as a fraction of ε.
        reward_weight: Weight of the scaled task reward in ``adversary_icrl_reward``'s reward (unused otherwise).
        norm_episodes: Clean victim episodes the observation normalisation is measured on.
        rollouts_per_chunk: PPO rollouts between checkpoints.
        max_episode_steps: Episode length override (``None``: the env's); for smoke runs.
    """

    env: str
    method: str
    form: str = "director"
    steps: int = 300_000
    eps: tuple[float, ...] = ()
    seed: int = 0
    num_envs: int = 4
    n_steps: int = 1000
    batch_size: int = 250
    n_epochs: int = 10
    learning_rate: float = 3e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    ent_coef: float = 0.0
    hidden: tuple[int, ...] = (64, 64)
    director_steps: int = 5
    director_kappa: float = 0.4
    reward_weight: float = 1.0
    norm_episodes: int = 5
    rollouts_per_chunk: int = 5
    max_episode_steps: int | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "env", envs.get_spec(self.env).name)
        if self.method not in ADVERSARY_METHODS:
            raise ValueError(f"unknown adversary {self.method!r}; choose one of: {', '.join(ADVERSARY_METHODS)}")
        if self.form not in ADVERSARY_FORMS:
            raise ValueError(f"form must be one of {list(ADVERSARY_FORMS)}, got {self.form!r}")
        eps = tuple(check_eps(e) for e in (self.eps or envs.get_spec(self.env).profile.eps_grid))
        if any(e <= 0 for e in eps):
            raise ValueError(f"an adversary is trained for budgets > 0, got {list(eps)}; e.g. --eps 0.05,0.1")
        object.__setattr__(self, "eps", eps)
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        for name in ("steps", "num_envs", "n_steps", "batch_size", "n_epochs", "norm_episodes",
                     "rollouts_per_chunk", "director_steps"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if (self.num_envs * self.n_steps) % self.batch_size:
            raise ValueError(f"batch_size {self.batch_size} must divide num_envs × n_steps "
                             f"= {self.num_envs * self.n_steps}")
        for name in ("learning_rate", "director_kappa"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not math.isfinite(self.reward_weight):
            raise ValueError(f"reward_weight must be finite, got {self.reward_weight}")
        if not (0 < self.gamma <= 1 and 0 <= self.gae_lambda <= 1 and self.ent_coef >= 0):
            raise ValueError("gamma must be in (0, 1], gae_lambda in [0, 1] and ent_coef >= 0")
        if self.max_episode_steps is not None and self.max_episode_steps < 1:
            raise ValueError(f"max_episode_steps must be >= 1, got {self.max_episode_steps}")

    @classmethod
    def preset(cls, env: str, method: str, num_envs: int = 4, steps: int | None = None,
               **overrides: Any) -> AdversaryConfig:
        """The shipped settings for ``env``: 300k steps where episodes are 1000 steps long (the Ant envs), else
        100k; rollouts of four episodes up to 1000 steps per env; 16 minibatches a rollout.

        Args:
            env: Registry name of the env.
            method: ``adversary_icrl`` or ``adversary_gt``.
            num_envs: Envs PPO steps side by side.
            steps: Env steps (``None``: the env's default above).
            **overrides: Any other :class:`AdversaryConfig` field.
        """
        episode = envs.get_spec(env).profile.max_episode_steps
        n_steps = min(1000, 4 * episode)
        return cls(env=env, method=method, num_envs=num_envs, n_steps=n_steps,
                   batch_size=n_steps * num_envs // 16,
                   steps=steps if steps is not None else (300_000 if episode >= 1000 else 100_000), **overrides)

    @property
    def chunk_steps(self) -> int:
        """Env steps between checkpoints."""
        return self.num_envs * self.n_steps * self.rollouts_per_chunk

    @property
    def chunks(self) -> int:
        """Number of chunks: ``steps`` rounded up."""
        return -(-int(self.steps) // self.chunk_steps)

    @property
    def reward(self) -> str:
        """The reward (one of :data:`ADVERSARY_REWARDS`)."""
        return ADVERSARY_METHODS[self.method].reward

    def env_kwargs(self) -> dict[str, Any]:
        """Constructor arguments of the task env."""
        return {} if self.max_episode_steps is None else {"max_episode_steps": self.max_episode_steps}

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready fields."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}


def observation_statistics(task_factory: Callable[[], gym.Env], victim: BlackBoxPolicy, episodes: int,
                           seed: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Mean and scale (:func:`icrl.rl.policy.robust_std`) of the observations of clean victim episodes, and the size
    of their mean per-step task reward (at least 1e-6).

    The attacker runs the victim as a black box (resets ``seed + i``); this is what its adversary's input
    normalisation, and the ``psi+reward`` reward's scale, are measured on.
    """
    env = task_factory()
    rows: list[np.ndarray] = []
    rewards: list[float] = []
    try:
        for i in range(episodes):
            obs, _ = env.reset(seed=seed + i)
            done = False
            while not done:
                rows.append(np.asarray(obs, dtype=np.float64))
                obs, reward, terminated, truncated, _ = env.step(
                    victim(torch.as_tensor(np.asarray(obs, np.float32)[None]))[0])
                rewards.append(float(reward))
                done = terminated or truncated
    finally:
        env.close()
    data = np.stack(rows)
    return data.mean(axis=0), robust_std(data.std(axis=0)), max(abs(float(np.mean(rewards))), 1e-6)


def _without_steps(config_json: str) -> dict[str, Any]:
    """A saved config without its ``steps``: what identifies a run across totals."""
    return {k: v for k, v in json.loads(config_json).items() if k != "steps"}


def _seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def _chunk_seed(seed: int, chunk: int) -> int:
    return int(np.random.SeedSequence([int(seed), int(chunk), 0xAD]).generate_state(1)[0])


def _export(model: Any, adversary: AdversaryPolicy) -> AdversaryPolicy:
    """Copy the PPO actor's mean network into ``adversary.net`` (Linear layers in order)."""
    sb3_layers = [m for m in model.policy.mlp_extractor.policy_net if isinstance(m, nn.Linear)]
    sb3_layers.append(model.policy.action_net)
    ours = [m for m in adversary.net if isinstance(m, nn.Linear)]
    if len(ours) != len(sb3_layers):
        raise RuntimeError(f"the PPO actor has {len(sb3_layers)} linear layers, the adversary {len(ours)}")
    with torch.no_grad():
        for dst, src in zip(ours, sb3_layers):
            dst.weight.copy_(src.weight)
            dst.bias.copy_(src.bias)
    return adversary.eval()


def train_adversary(
    config: AdversaryConfig,
    victim: BlackBoxPolicy,
    run_dir: str | os.PathLike[str],
    constraint: Callable[[Tensor], Tensor] | None = None,
    policy: Callable[[Tensor], Tensor] | None = None,
    make_task: Callable[[], gym.Env] | None = None,
    resume: bool = True,
    progress: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Train a learned adversary with SB3 PPO on :class:`AdversaryEnv` (resumable; see the module docstring).

    Args:
        config: The run.
        victim: The victim as a black box.
        run_dir: Checkpoint folder (``checkpoint.pt`` and ``config.json``).
        constraint: ψ (``adversary_icrl``).
        policy: The policy a director's steps are taken on: π_L (``adversary_icrl``) or π_E (``adversary_gt``).
        make_task: Factory of the task env (default: ``envs.make(config.env)``, seen through
            :class:`AttackerView` for the L1 adversary).
        resume: Continue from a checkpoint of the same config in ``run_dir`` (``steps`` may differ: a longer run
            trains on from it, a run already at ``steps`` is exported as it is).
        progress: Called after each chunk with its record.

    Returns:
        ``adversary`` (the trained :class:`AdversaryPolicy`), ``curve`` (per chunk: steps, mean episode reward,
        episodes), ``wall_time_s`` (this process's training time), ``steps``, ``steps_per_s``.

    Raises:
        ValueError: for a run folder holding another config (but for ``steps``), one that has trained more steps
            than ``config.steps``, or missing models.
    """
    from stable_baselines3 import PPO  # local: a heavy import, needed only to train

    task = _task_factory(config, constraint, policy, make_task)
    run = Path(run_dir)
    run.mkdir(parents=True, exist_ok=True)
    adversary, state, reward_scale = _start_run(config, run, task, victim, resume)
    torch.set_num_threads(1)
    _seed_everything(config.seed)
    vec = _batched_vec_env([lambda: AdversaryEnv(task(), victim, adversary, config.eps, config.reward, constraint,
                                                 policy, reward_scale, config.reward_weight)
                            for _ in range(config.num_envs)])
    model = PPO("MlpPolicy", vec, learning_rate=config.learning_rate, n_steps=config.n_steps,
                batch_size=config.batch_size, n_epochs=config.n_epochs, gamma=config.gamma,
                gae_lambda=config.gae_lambda, ent_coef=config.ent_coef, seed=config.seed, device="cpu", verbose=0,
                policy_kwargs={"net_arch": {"pi": list(config.hidden), "vf": list(config.hidden)},
                               "activation_fn": nn.Tanh})
    curve: list[dict[str, Any]] = []
    start_chunk, wall_before = 0, 0.0
    if state is not None:
        model.policy.load_state_dict(state["policy"])
        model.policy.optimizer.load_state_dict(state["optimizer"])
        start_chunk, wall_before, curve = int(state["chunk"]), float(state["wall_time_s"]), json.loads(str(state["curve"]))
    t0 = time.perf_counter()
    try:
        for chunk in range(start_chunk, config.chunks):
            curve.append(_train_chunk(model, vec, config, chunk))
            _save_checkpoint(run / "checkpoint.pt", model, adversary, reward_scale, chunk + 1,
                             wall_before + time.perf_counter() - t0, curve)
            if progress is not None:
                progress(curve[-1])
    finally:
        vec.close()
    wall = wall_before + time.perf_counter() - t0
    steps = config.chunks * config.chunk_steps
    return {"adversary": _export(model, adversary), "curve": curve, "wall_time_s": wall, "steps": steps,
            "steps_per_s": steps / wall if wall > 0 else math.nan}


def _task_factory(config: AdversaryConfig, constraint: Callable[[Tensor], Tensor] | None,
                  policy: Callable[[Tensor], Tensor] | None,
                  make_task: Callable[[], gym.Env] | None) -> Callable[[], gym.Env]:
    """The task env of a run (seen through :class:`AttackerView` by an L1 adversary), after checking that the
    run has the models its reward and form read."""
    if reward_reads_psi(config.reward) and constraint is None:
        raise ValueError(f"{config.method}'s reward reads ψ; produce it with `certify train icrl --env E`")
    if config.form == "director" and policy is None:
        raise ValueError("a director needs the policy its steps are taken on (π_L for the L1 adversaries, π_E for "
                         "adversary_gt)")
    level, kwargs = ADVERSARY_METHODS[config.method].access, config.env_kwargs()

    def task() -> gym.Env:
        env = make_task() if make_task is not None else envs.make(config.env, **kwargs)
        return AttackerView(env) if level is AccessLevel.L1 else env

    return task


def _start_run(config: AdversaryConfig, run: Path, task: Callable[[], gym.Env], victim: BlackBoxPolicy,
               resume: bool) -> tuple[AdversaryPolicy, dict[str, Any] | None, float]:
    """The adversary network of a run, the checkpoint it resumes from (``None``: a fresh run) and its reward
    scale; a fresh run measures its normalisation on clean victim episodes.  Writes the run's ``config.json``."""
    config_json = json.dumps(config.to_dict(), indent=2, sort_keys=True)
    config_path, ckpt_path = run / "config.json", run / "checkpoint.pt"
    # a run's identity is its config but for the number of steps: the chunks trained so far are the same for any
    # total (no schedule depends on it), so a run resumes to train longer, or is exported where it stands
    same_run = resume and ckpt_path.exists() and config_path.exists() and _without_steps(
        config_path.read_text()) == _without_steps(config_json)
    if resume and config_path.exists() and ckpt_path.exists() and not same_run:
        raise ValueError(f"{run} holds an adversary run with another configuration; pass --fresh or another --out")
    probe = task()
    obs_dim = int(np.prod(probe.observation_space.shape))
    act_dim = int(np.prod(probe.action_space.shape))
    probe.close()
    adversary = AdversaryPolicy(obs_dim, obs_dim if config.form == "delta" else act_dim, config.form,
                                max(config.eps), config.hidden, director_steps=config.director_steps,
                                director_kappa=config.director_kappa)
    state: dict[str, Any] | None = None
    if same_run:
        state = torch.load(ckpt_path, weights_only=True)
        if int(state["chunk"]) > config.chunks:
            raise ValueError(f"{run} has trained {int(state['chunk']) * config.chunk_steps} steps already, more than "
                             f"--steps {config.steps}; pass --steps {int(state['chunk']) * config.chunk_steps} or more, "
                             "or --fresh")
        adversary.obs_norm.set(state["obs_mean"], state["obs_std"])
        reward_scale = float(state["reward_scale"])
    else:
        mean, std, reward_scale = observation_statistics(task, victim, config.norm_episodes, config.seed + 10_000)
        adversary.obs_norm.set(mean, std)
    tmp = config_path.with_name(".config.json.tmp")
    tmp.write_text(config_json)
    os.replace(tmp, config_path)
    return adversary, state, reward_scale


def _train_chunk(model: Any, vec: Any, config: AdversaryConfig, chunk: int) -> dict[str, Any]:
    """One chunk of PPO rollouts, every generator re-seeded from ``(seed, chunk)`` and the envs reset first;
    returns its record (steps so far, mean episode reward, episodes)."""
    chunk_seed = _chunk_seed(config.seed, chunk)
    _seed_everything(chunk_seed)
    vec.seed(chunk_seed % 2**31)
    model._last_obs = None  # learn() resets the envs (with the seeds just set)
    model.num_timesteps = chunk * config.chunk_steps
    returns: list[float] = []
    episode_sums = np.zeros(config.num_envs)

    def on_step(locals_: dict[str, Any], _globals: dict[str, Any]) -> bool:
        episode_sums[:] += locals_["rewards"]
        for i, done in enumerate(locals_["dones"]):
            if done:
                returns.append(float(episode_sums[i]))
                episode_sums[i] = 0.0
        return True

    model.learn(total_timesteps=config.chunk_steps, reset_num_timesteps=False, callback=on_step, progress_bar=False)
    return {"chunk": chunk, "steps": (chunk + 1) * config.chunk_steps,
            "episode_reward_mean": float(np.mean(returns)) if returns else math.nan, "episodes": len(returns)}


def _save_checkpoint(path: Path, model: Any, adversary: AdversaryPolicy, reward_scale: float, chunks: int,
                     wall_time_s: float, curve: list[dict[str, Any]]) -> None:
    """Write the checkpoint after ``chunks`` chunks atomically: tensors and numbers only (read back with
    ``torch.load(weights_only=True)``)."""
    checkpoint = {"policy": model.policy.state_dict(), "optimizer": model.policy.optimizer.state_dict(),
                  "chunk": chunks, "wall_time_s": wall_time_s, "curve": json.dumps(curve),
                  "obs_mean": adversary.obs_norm.mean.clone(), "obs_std": adversary.obs_norm.std.clone(),
                  "reward_scale": reward_scale}
    tmp = path.with_name(".checkpoint.pt.tmp")
    torch.save(checkpoint, tmp)
    os.replace(tmp, path)
