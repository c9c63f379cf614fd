"""PPO-Lagrangian: PPO on the Lagrangian of a constrained MDP, in one readable module (CleanRL style).

Algorithm (Ray, Achiam & Amodei 2019, "Benchmarking Safe Exploration in Deep Reinforcement Learning";
PPO of Schulman et al. 2017; GAE of Schulman et al. 2016; PID multiplier of Stooke et al. 2020). Each
*epoch* (one rollout + one update):

1. Collect ``rollout_steps`` steps from each of ``num_envs`` envs with the stochastic policy; the policy
   forward for all envs is one batched call per step. Each step records reward r and cost c = info["cost"].
2. GAE (γ, λ_GAE) separately for reward and cost with critics V_r, V_c. Truncation is not termination: on
   a truncated step the target bootstraps from V(final observation); on a terminated step it does not.
3. The multiplier is updated once from the mean episodic cost J_c of the episodes that finished during the
   epoch (no update if none finished): λ ← max(0, λ + η (J_c − d)) or its PID form (:mod:`icrl.rl.lagrange`).
4. PPO clipped-surrogate update for ``update_epochs`` passes over shuffled minibatches with the penalised
   advantage  A = (Â_r − λ Â_c) / (1 + λ),  Â_r standardised and Â_c centred per batch (as OmniSafe's
   PPOLag), plus MSE losses of V_r and V_c and an entropy bonus; Adam, gradient norm clipped per network.
5. The running observation statistics are updated with the epoch's observations *after* the update, so
   that the update sees the same normalisation as the rollout. They live inside the policy (buffers), so the
   saved policy is a function of raw observations (:mod:`icrl.rl.policy`).

Determinism and resuming. One seed fixes everything: network init (``torch.manual_seed``), action noise
(a dedicated ``torch.Generator``), minibatch order (``numpy.random.Generator``) and env resets. Every
``checkpoint_every`` epochs the trainer writes one checkpoint file atomically (temp file + ``os.replace``):
weights, Adam state, obs/reward normalisers, multiplier state, RNG states — safetensors plus a JSON
header, nothing pickled. A simulator's internal state cannot be saved portably, so at every checkpoint
boundary *all envs are reset* with seeds derived from (seed, epoch), in uninterrupted and resumed runs
alike; an episode running at the boundary is cut there (bootstrapped like a truncation, not counted among
finished episodes). Hence a killed run resumed with the same arguments reproduces the uninterrupted run
bit for bit.

Outputs in ``out_dir``: ``config.json``; ``log.jsonl`` (one record per epoch: return, cost, λ, steps/s,
losses); ``checkpoint.safetensors``; at the end ``policy.safetensors`` + ``policy.json`` (the card, with
the evaluation metrics of ``eval_episodes`` deterministic episodes) and ``critics.safetensors`` +
``critics.json`` (V_r, V_c).

The one command line is ``certify train expert`` (:mod:`certify.app.cli`); from Python::

    train(PPOLagConfig(env="ant_velocity", total_steps=2_000_000), "runs/expert_ant_velocity")

The module reads top to bottom: configuration, GAE, checkpoint files, then the run — :func:`build_state`,
per epoch :func:`collect_rollout` → :func:`advantages` → :func:`update_multiplier` → :func:`ppo_update` →
:func:`update_obs_statistics`, with :func:`save_checkpoint` / :func:`restore_checkpoint` at the boundaries,
and :func:`save_results` at the end.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shlex
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn

import envs as envs_pkg
from envs.jsonfile import read_json_object, refuse_unknown_fields
from icrl.rl import artifacts
from icrl.rl import progress as progress_bars
from icrl.rl.evaluate import evaluate
from icrl.rl.lagrange import Lagrange, LagrangeController, PIDLagrange
from icrl.rl.policy import ACTIVATIONS, GaussianPolicy, RunningMeanStd, ValueNet, robust_std

__all__ = [
    "expert_preset",
    "PPOLagConfig",
    "train",
    "TrainState",
    "Rollout",
    "build_state",
    "reset_envs",
    "collect_rollout",
    "advantages",
    "update_multiplier",
    "ppo_update",
    "update_obs_statistics",
    "save_checkpoint",
    "restore_checkpoint",
    "save_results",
    "gae",
    "next_values",
    "config_to_command",
    "make_lagrange",
    "load_checkpoint_config",
]

CHECKPOINT_FORMAT = "saferl-certify/ppo-lagrangian-checkpoint"
CHECKPOINT_VERSION = 1
_RESUMABLE_CHANGES = frozenset({"eval_episodes"})  # config keys that do not affect training; may change on resume
_EVAL_SEED_OFFSET = 1_000_000
_INIT_OBS_COUNT = 1e4  # pseudo-count of a warm start's observation statistics  # evaluation episodes use seeds seed + 1e6 + i (disjoint from training resets)


# ======================================================================================================
# Configuration
# ======================================================================================================
@dataclasses.dataclass(frozen=True)
class PPOLagConfig:
    """All hyperparameters of one PPO-Lagrangian run (validated; saved as ``config.json``).

    Attributes:
        env: Env name (registry short name, ``"module:Factory"`` or gymnasium id; see :func:`envs.make`).
        total_steps: Environment steps; rounded down to whole epochs of ``num_envs * rollout_steps``.
        num_envs: Parallel envs (stepped in one process; one batched policy call per step).
        rollout_steps: Steps per env per epoch.
        update_epochs: PPO passes over each epoch's batch.
        minibatch_size: Minibatch size; must divide ``num_envs * rollout_steps``.
        lr: Adam learning rate (actor and both critics).
        anneal_lr: Decay the learning rate linearly to 0 over the run.
        gamma: Reward discount.
        lam: GAE λ of the reward advantage.
        cost_gamma: Cost discount.
        cost_lam: GAE λ of the cost advantage.
        clip: PPO ratio clip ε.
        ent_coef: Entropy bonus coefficient.
        vf_coef: Weight of the (summed) critic losses.
        max_grad_norm: Gradient-norm clip, applied to actor, V_r and V_c separately.
        target_kl: Stop the epoch's update passes early when the approximate KL exceeds this (``None``: off).
        normalize_obs: Keep running observation statistics (folded into the saved policy).
        freeze_obs_norm: Keep the observation statistics of ``init_policy`` fixed for the whole run (actor and
            critics use them).  A warm-started policy's running statistics otherwise drift towards the states
            its noisy rollouts visit, which changes the function it computes with no gradient step at all
            (measured on Ant-Velocity: a behaviour-cloned policy, frozen, fell from 1334 to 1050 return in
            five epochs of critic warm-up).
        normalize_reward: Scale rewards by the running std of the discounted return (learning only).
        obs_clip: Clip of the normalised observation.
        cost_limit: Episodic cost limit d (``None``: the env registry's / env's ``cost_limit``).
        lagrangian: ``"lagrange"`` (gradient ascent) or ``"pid"`` (Stooke et al. 2020).
        lambda_init: Initial multiplier.
        lambda_lr: Ascent step of ``"lagrange"``.
        lambda_max: Optional upper clip of λ.
        pid_kp: K_P of ``"pid"``.
        pid_ki: K_I of ``"pid"``.
        pid_kd: K_D of ``"pid"``.
        pid_d_delay: Derivative delay (updates) of ``"pid"``.
        pid_ema_p: EMA coefficient of the proportional term of ``"pid"``.
        pid_ema_d: EMA coefficient of the derivative's cost of ``"pid"``.
        seed: The one seed of the run.
        hidden: Hidden layer sizes of actor and critics.
        activation: ``"tanh"`` or ``"relu"``.
        init_log_std: Initial log standard deviation of the policy.
        eval_episodes: Deterministic evaluation episodes for the card (0: none).
        checkpoint_every: Epochs between checkpoints (0: only at the end; then a killed run restarts).
        env_kwargs: Constructor arguments of the env (e.g. ``{"max_episode_steps": 500}``).
        eval_env_kwargs: Constructor arguments of the env the card's evaluation runs on (``None``: ``env_kwargs``).
            ``{}`` evaluates on the env as registered, e.g. after training with a training aid such as the Ant's
            ``progress_heading`` (docs/environments.md, 'Training aids').
        init_policy: Start from this saved policy (weights and observation statistics) instead of a random
            initialisation, e.g. a behaviour-cloned or previous ICRL learner (``None``: random).
        init_critics: Start V_r, V_c from this saved critics artifact (``None``: random).
        critic_warmup_epochs: The first this many epochs update only V_r and V_c; the policy is frozen (its
            gradient step and entropy bonus are skipped).  For a warm-started policy with fresh critics: PPO
            steps taken on the advantages of random critics are one of the three things that undid a
            behaviour-cloned Ant-Velocity policy (1578 → 946 return in its first 20k steps, together with
            too much exploration noise and drifting statistics), so the critics learn its values first.
        artifact_env: The registry env recorded in the saved artifacts' cards (default: ``env``); set it when
            ``env`` is a factory wrapping a registry env (e.g. the ICRL learner's env with the learned cost).
    """

    env: str
    total_steps: int = 1_000_000
    num_envs: int = 4
    rollout_steps: int = 512
    update_epochs: int = 10
    minibatch_size: int = 64
    lr: float = 3e-4
    anneal_lr: bool = True
    gamma: float = 0.99
    lam: float = 0.95
    cost_gamma: float = 0.99
    cost_lam: float = 0.95
    clip: float = 0.2
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    target_kl: float | None = None
    normalize_obs: bool = True
    freeze_obs_norm: bool = False
    normalize_reward: bool = True
    obs_clip: float = 10.0
    cost_limit: float | None = None
    lagrangian: str = "lagrange"
    lambda_init: float = 0.0
    lambda_lr: float = 0.01
    lambda_max: float | None = None
    pid_kp: float = 0.1
    pid_ki: float = 0.01
    pid_kd: float = 0.01
    pid_d_delay: int = 1
    pid_ema_p: float = 0.0
    pid_ema_d: float = 0.0
    seed: int = 0
    hidden: tuple[int, ...] = (64, 64)
    activation: str = "tanh"
    init_log_std: float = 0.0
    eval_episodes: int = 10
    checkpoint_every: int = 10
    env_kwargs: dict[str, Any] = dataclasses.field(default_factory=dict)
    eval_env_kwargs: dict[str, Any] | None = None
    init_policy: str | None = None
    init_critics: str | None = None
    critic_warmup_epochs: int = 0
    artifact_env: str | None = None

    def __post_init__(self) -> None:
        def bad(name: str, why: str, fix: str) -> ValueError:
            return ValueError(f"{name}={getattr(self, name)!r}: {why}; {fix}")

        if not isinstance(self.env, str) or not self.env:
            raise bad("env", "must be a non-empty env name", "pass e.g. env='ant_velocity'")
        ints = ["total_steps", "num_envs", "rollout_steps", "update_epochs", "minibatch_size", "seed",
                "eval_episodes", "checkpoint_every", "pid_d_delay", "critic_warmup_epochs"]  # fmt: skip
        for name in ints:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise bad(name, "must be an integer", f"pass an int for {name}")
            object.__setattr__(self, name, int(value))
        for name in ["num_envs", "rollout_steps", "update_epochs", "minibatch_size", "pid_d_delay"]:
            if getattr(self, name) < 1:
                raise bad(name, "must be >= 1", f"pass a positive {name}")
        for name in ["eval_episodes", "checkpoint_every", "seed", "critic_warmup_epochs"]:
            if getattr(self, name) < 0:
                raise bad(name, "must be >= 0", f"pass a non-negative {name}")
        floats = ["lr", "gamma", "lam", "cost_gamma", "cost_lam", "clip", "ent_coef", "vf_coef", "max_grad_norm",
                  "obs_clip", "lambda_init", "lambda_lr", "pid_kp", "pid_ki", "pid_kd", "pid_ema_p", "pid_ema_d",
                  "init_log_std"]  # fmt: skip
        for name in floats + ["target_kl", "cost_limit", "lambda_max"]:
            value = getattr(self, name)
            if value is None and name in ("target_kl", "cost_limit", "lambda_max"):
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
                raise bad(name, "must be a number", f"pass a float for {name}")
            object.__setattr__(self, name, float(value))
            if not math.isfinite(getattr(self, name)) and name != "obs_clip":
                raise bad(name, "must be finite", f"pass a finite {name}")
        for name in ["gamma", "lam", "cost_gamma", "cost_lam"]:
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise bad(name, "must be in [0, 1]", "typical values are 0.99 (discounts) and 0.95 (GAE)")
        for name in ["lr", "clip", "max_grad_norm", "obs_clip"]:
            if not getattr(self, name) > 0.0:
                raise bad(name, "must be > 0", f"pass a positive {name}")
        for name in ["ent_coef", "vf_coef", "lambda_init", "lambda_lr", "pid_kp", "pid_ki", "pid_kd"]:
            if getattr(self, name) < 0.0:
                raise bad(name, "must be >= 0", f"pass a non-negative {name}")
        for name in ["pid_ema_p", "pid_ema_d"]:
            if not 0.0 <= getattr(self, name) < 1.0:
                raise bad(name, "must be in [0, 1)", "0 disables the smoothing")
        if self.target_kl is not None and not self.target_kl > 0:
            raise bad("target_kl", "must be > 0 or None", "typical: 0.02, or None to disable")
        if self.lambda_max is not None and self.lambda_max < self.lambda_init:
            raise bad("lambda_max", "must be >= lambda_init", "raise lambda_max or pass None")
        for name in ["normalize_obs", "freeze_obs_norm", "normalize_reward", "anneal_lr"]:
            if not isinstance(getattr(self, name), bool):
                raise bad(name, "must be a bool", f"pass True or False for {name}")
        if self.lagrangian not in ("lagrange", "pid"):
            raise bad("lagrangian", "must be 'lagrange' or 'pid'", "choose one of the two multiplier updates")
        if self.activation not in ACTIVATIONS:
            raise bad("activation", f"must be one of {sorted(ACTIVATIONS)}", "use 'tanh' (the default)")
        try:
            hidden = tuple(int(h) for h in self.hidden)
        except (TypeError, ValueError):
            raise bad("hidden", "must be a sequence of ints", "pass e.g. hidden=(64, 64)") from None
        if not hidden or min(hidden) < 1:
            raise bad("hidden", "must be non-empty and positive", "pass e.g. hidden=(64, 64)")
        object.__setattr__(self, "hidden", hidden)
        if not isinstance(self.env_kwargs, dict):
            raise bad("env_kwargs", "must be a dict", "pass e.g. env_kwargs={'max_episode_steps': 500}")
        object.__setattr__(self, "env_kwargs", dict(self.env_kwargs))
        if self.eval_env_kwargs is not None:
            if not isinstance(self.eval_env_kwargs, dict):
                raise bad("eval_env_kwargs", "must be a dict or None", "pass e.g. eval_env_kwargs={}")
            object.__setattr__(self, "eval_env_kwargs", dict(self.eval_env_kwargs))
        if self.batch_size % self.minibatch_size != 0:
            raise bad(
                "minibatch_size",
                f"must divide the batch num_envs*rollout_steps = {self.batch_size}",
                "choose e.g. a power of two that divides it",
            )
        if self.total_steps < self.batch_size:
            raise bad(
                "total_steps",
                f"is smaller than one epoch (num_envs*rollout_steps = {self.batch_size})",
                "raise total_steps or shrink num_envs/rollout_steps",
            )
        if self.freeze_obs_norm and (self.init_policy is None or not self.normalize_obs):
            raise bad("freeze_obs_norm", "needs init_policy and normalize_obs",
                      "pass the warm-start policy whose statistics are to be kept, or drop freeze_obs_norm")
        if self.cost_limit is None:
            object.__setattr__(self, "cost_limit", envs_pkg.resolve(self.env, env_kwargs=self.env_kwargs).cost_limit)

    @property
    def batch_size(self) -> int:
        """Steps per epoch: ``num_envs * rollout_steps``."""
        return self.num_envs * self.rollout_steps

    @property
    def num_epochs(self) -> int:
        """Number of epochs: ``total_steps // batch_size``."""
        return self.total_steps // self.batch_size

    def to_dict(self) -> dict[str, Any]:
        """As a JSON-serialisable dict (``hidden`` as a list)."""
        d = dataclasses.asdict(self)
        d["hidden"] = list(self.hidden)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PPOLagConfig:
        """Rebuild from :meth:`to_dict` output; unknown keys are an error."""
        refuse_unknown_fields(cls, d, "unknown config key(s)")
        return cls(**d)

    @classmethod
    def from_json(cls, path: str | os.PathLike[str]) -> PPOLagConfig:
        """Load a ``config.json``."""
        return cls.from_dict(read_json_object(path, what=f"config {Path(path)}",
                                              fix="write it with PPOLagConfig.to_dict (a training run's config.json)"))


def make_lagrange(config: PPOLagConfig) -> LagrangeController:
    """The multiplier controller the config asks for."""
    assert config.cost_limit is not None  # resolved in __post_init__
    if config.lagrangian == "pid":
        return PIDLagrange(
            config.cost_limit,
            kp=config.pid_kp,
            ki=config.pid_ki,
            kd=config.pid_kd,
            init=config.lambda_init,
            d_delay=config.pid_d_delay,
            ema_p=config.pid_ema_p,
            ema_d=config.pid_ema_d,
            lambda_max=config.lambda_max,
        )
    return Lagrange(config.cost_limit, lr=config.lambda_lr, init=config.lambda_init, lambda_max=config.lambda_max)


# ======================================================================================================
# Generalised advantage estimation
# ======================================================================================================
def gae(
    rewards: np.ndarray,
    values: np.ndarray,
    next_values: np.ndarray,
    terminated: np.ndarray,
    dones: np.ndarray,
    gamma: float,
    lam: float,
) -> tuple[np.ndarray, np.ndarray]:
    """GAE(γ, λ) of Schulman et al. 2016, vectorised over envs, for rollouts of shape (T, N).

    With δ_t = r_t + γ (1 − term_t) V(s'_t) − V(s_t) and A_t = δ_t + γ λ (1 − done_t) A_{t+1} (A_T = 0):
    ``next_values[t]`` is V of the observation that *followed* step t — the next step's observation within
    an episode, the final observation of a truncated episode (bootstrap), anything for a terminated one
    (ignored), and V of the last observation for t = T − 1. ``dones = terminated | truncated`` stops the
    recursion at episode ends.

    Args:
        rewards: r_t, (T, N).
        values: V(s_t), (T, N).
        next_values: V(s'_t), (T, N).
        terminated: True where step t ended the episode in a terminal state, (T, N).
        dones: True where step t ended the episode (terminated or truncated), (T, N).
        gamma: Discount γ.
        lam: GAE λ.

    Returns:
        Advantages A_t and value targets A_t + V(s_t), both float64 (T, N).
    """
    rewards = np.asarray(rewards, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    next_values = np.asarray(next_values, dtype=np.float64)
    terminated = np.asarray(terminated, dtype=bool)
    dones = np.asarray(dones, dtype=bool) | terminated
    if not (rewards.shape == values.shape == next_values.shape == terminated.shape == dones.shape):
        raise ValueError(
            f"gae inputs must share one (T, N) shape, got {rewards.shape}, {values.shape}, {next_values.shape}, "
            f"{terminated.shape}, {dones.shape}"
        )
    deltas = rewards + gamma * np.where(terminated, 0.0, next_values) - values
    decay = gamma * lam * (~dones)
    adv = np.empty_like(deltas)
    running = np.zeros(deltas.shape[1:], dtype=np.float64)
    for t in range(deltas.shape[0] - 1, -1, -1):
        running = deltas[t] + decay[t] * running
        adv[t] = running
    return adv, adv + values


def next_values(values: np.ndarray, last_values: np.ndarray, final_values: np.ndarray, dones: np.ndarray) -> np.ndarray:
    """V(s'_t) for :func:`gae`: the next step's value within an episode, ``final_values`` where an episode ended.

    Args:
        values: V(s_t), shape (..., T, N).
        last_values: V of the observation after the rollout's last step, (..., N).
        final_values: V(final observation) on truncated steps (anything on other steps), (..., T, N).
        dones: True where step t ended an episode, (T, N).

    Returns:
        (..., T, N): ``values[..., t+1, :]`` (``last_values`` at t = T−1), replaced by ``final_values`` where
        ``dones``. For terminated steps the entry is unused by :func:`gae`.
    """
    values = np.asarray(values, dtype=np.float64)
    shifted = np.concatenate([values[..., 1:, :], np.asarray(last_values, dtype=np.float64)[..., None, :]], axis=-2)
    return np.where(dones, np.asarray(final_values, dtype=np.float64), shifted)


# ======================================================================================================
# Checkpoints (safetensors + JSON header; written atomically)
# ======================================================================================================
def _optimizer_tensors(optimizer: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], list[dict[str, Any]]]:
    state = optimizer.state_dict()
    tensors: dict[str, torch.Tensor] = {}
    for idx, per_param in state["state"].items():
        for key, value in per_param.items():
            tensors[f"optim.{idx}.{key}"] = torch.as_tensor(value).clone()
    return tensors, state["param_groups"]


def _load_optimizer(optimizer: torch.optim.Optimizer, tensors: dict[str, torch.Tensor], groups: list[dict]) -> None:
    per_param: dict[int, dict[str, torch.Tensor]] = {}
    for name, value in tensors.items():
        if name.startswith("optim."):
            _, idx, key = name.split(".", 2)
            per_param.setdefault(int(idx), {})[key] = value
    optimizer.load_state_dict({"state": per_param, "param_groups": groups})


def _checkpoint_path(out_dir: Path) -> Path:
    return out_dir / "checkpoint.safetensors"


def load_checkpoint_config(out_dir: str | os.PathLike[str]) -> PPOLagConfig | None:
    """The config stored in ``out_dir``'s checkpoint, or ``None`` if there is no checkpoint."""
    path = _checkpoint_path(Path(out_dir))
    if not path.exists():
        return None
    _, data = artifacts.read_safetensors(path, hint="delete it to start the run afresh")
    return PPOLagConfig.from_dict(json.loads(artifacts.safetensors_metadata(data)["state"])["config"])


# ======================================================================================================
# Training
# ======================================================================================================
def _mean_or_none(values: list[float]) -> float | None:
    return float(np.mean(values)) if values else None


def _reset_seeds(seed: int, epoch: int, n: int) -> list[int]:
    """Env reset seeds at the start of ``epoch`` (a checkpoint boundary): a function of (seed, epoch) only."""
    return [int(s) for s in np.random.SeedSequence([seed, epoch]).generate_state(n)]


def expert_preset(env: str | envs_pkg.EnvSpec) -> dict[str, Any]:
    """The victim's training settings for ``env``: its profile's ``expert_preset``, with ``env`` and ``cost_limit``.

    A dict of :class:`PPOLagConfig` fields, to which ``certify train expert`` applies its options.

    Args:
        env: An env name, or the row :func:`envs.resolve` gave for it (needed for an env outside the registry
            whose cost limit comes from the user).

    Raises:
        envs.UnknownEnvError, ValueError: for an env :func:`envs.resolve` cannot resolve.
    """
    spec = env if isinstance(env, envs_pkg.EnvSpec) else envs_pkg.resolve(env)
    return {"env": spec.name, "cost_limit": spec.cost_limit, **spec.profile.expert_config_fields()}


def _default_cost_limit(config: PPOLagConfig) -> float | None:
    """The env's own cost limit, or None where the env has none it will tell (e.g. an attacker's view)."""
    try:
        return envs_pkg.resolve(config.env, env_kwargs=config.env_kwargs).cost_limit
    except (ValueError, RuntimeError, TypeError):
        return None


def config_to_command(config: PPOLagConfig, out_dir: str | os.PathLike[str]) -> str:
    """The shell command that reproduces ``config`` in ``out_dir``: a Python call of :func:`train`.

    Only non-default fields are written (and ``cost_limit`` only when it is not the env's own); every value is a
    Python literal, so the command is self-contained (it does not need the run's ``config.json``).
    """
    fields: list[str] = []
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        has_factory = f.default_factory is not dataclasses.MISSING
        default = f.default_factory() if has_factory else f.default  # type: ignore[misc]
        if f.name == "hidden":
            default = tuple(default)
        if f.name != "env" and (value == default or (f.name == "cost_limit" and value == _default_cost_limit(config))):
            continue
        fields.append(f"{f.name}={value!r}")
    call = (f"from icrl.rl.ppo_lagrangian import PPOLagConfig, train; "
            f"train(PPOLagConfig({', '.join(fields)}), {str(out_dir)!r})")
    return shlex.join(["python", "-c", call])


def train(
    config: PPOLagConfig,
    out_dir: str | os.PathLike[str],
    progress: bool = True,
    log: Callable[[dict[str, Any]], None] | None = None,
    resume: bool = True,
    command: str | None = None,
) -> dict[str, Any]:
    """Train a PPO-Lagrangian policy; write policy, critics, cards, log and checkpoints to ``out_dir``.

    Args:
        config: The run's hyperparameters.
        out_dir: Output directory (created).
        progress: Show a tqdm progress bar (on stderr).
        log: Called with each epoch's log record (the same dict written to ``log.jsonl``).
        resume: Continue from ``out_dir/checkpoint.safetensors`` if present (its config must equal
            ``config``); ``False`` starts afresh, overwriting the directory's outputs.
        command: Command recorded in the cards (default: :func:`config_to_command`).

    Returns:
        ``{"policy": path, "critics": path, "metrics": evaluation metrics, "epochs", "steps",
        "wall_time_s", "final_lambda", "log": path}``.

    Raises:
        ValueError: resuming with a different config, or an env that does not report ``info["cost"]``.
        icrl.rl.artifacts.ArtifactError: an unreadable checkpoint.
    """
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # small MLPs: one thread is fastest, and several runs share 2 cores
    out = Path(out_dir)
    envs: list[gym.Env] = []
    try:
        out.mkdir(parents=True, exist_ok=True)
        command = command or config_to_command(config, out)
        for _ in range(config.num_envs):
            envs.append(envs_pkg.make(config.env, **config.env_kwargs))
        return _train_on(config, envs, out, progress, log, resume, command)
    finally:
        for env in envs:
            env.close()
        torch.set_num_threads(threads)


@dataclasses.dataclass
class TrainState:
    """Everything a run carries from epoch to epoch, and everything a checkpoint saves.

    Attributes:
        policy: The actor π (its observation statistics live inside it).
        value_r: The reward critic V_r.
        value_c: The cost critic V_c.
        param_sets: The parameters of actor, V_r and V_c, one list each (gradients are clipped per network).
        optimizer: One Adam over all three networks.
        lagrange: The multiplier controller.
        obs_rms: Running observation statistics.
        ret_rms: Running statistics of the discounted return (reward normalisation).
        noise_gen: The generator of the action noise.
        rng: The generator of the minibatch order.
        epoch: Epochs done.
        global_step: Env steps done.
        wall_before: Wall time of the run before this process (resumed runs).
    """

    policy: GaussianPolicy
    value_r: ValueNet
    value_c: ValueNet
    param_sets: list[list[nn.Parameter]]
    optimizer: torch.optim.Optimizer
    lagrange: LagrangeController
    obs_rms: RunningMeanStd
    ret_rms: RunningMeanStd
    noise_gen: torch.Generator
    rng: np.random.Generator
    epoch: int = 0
    global_step: int = 0
    wall_before: float = 0.0


@dataclasses.dataclass
class Rollout:
    """One epoch's experience, (T, N) per env step, and the episodes in progress across epochs.

    Attributes:
        obs: Observations s_t, (T, N, obs_dim).
        act: Actions a_t (pre-clip samples), (T, N, act_dim).
        logp: log π(a_t | s_t), (T, N).
        val: [V_r, V_c](s_t), (2, T, N).
        boot: [V_r, V_c](final observation) on truncated steps, (2, T, N).
        rew: Rewards, (T, N).
        cost: Costs ``info["cost"]``, (T, N).
        term: True where step t ended its episode in a terminal state.
        done: True where step t ended its episode (terminated or truncated).
        last_vals: [V_r, V_c] of the observation after the last step, (2, N).
        finished: ``(return, cost, length)`` of the episodes that ended during the epoch.
        next_obs: The current observation of each env, (N, obs_dim).
        ep_ret: Return so far of each env's running episode.
        ep_cost: Cost so far of each env's running episode.
        ep_len: Length so far of each env's running episode.
        ret_acc: Discounted-return accumulator of the reward normaliser, per env.
    """

    obs: torch.Tensor
    act: torch.Tensor
    logp: torch.Tensor
    val: torch.Tensor
    boot: np.ndarray
    rew: np.ndarray
    cost: np.ndarray
    term: np.ndarray
    done: np.ndarray
    last_vals: np.ndarray
    finished: list[tuple[float, float, int]]
    next_obs: np.ndarray
    ep_ret: np.ndarray
    ep_cost: np.ndarray
    ep_len: np.ndarray
    ret_acc: np.ndarray

    @classmethod
    def empty(cls, T: int, N: int, obs_dim: int, act_dim: int) -> Rollout:
        """Zeroed storage for ``T`` steps of ``N`` envs."""
        return cls(
            obs=torch.zeros((T, N, obs_dim)), act=torch.zeros((T, N, act_dim)), logp=torch.zeros((T, N)),
            val=torch.zeros((2, T, N)), boot=np.zeros((2, T, N)), rew=np.zeros((T, N)), cost=np.zeros((T, N)),
            term=np.zeros((T, N), dtype=bool), done=np.zeros((T, N), dtype=bool), last_vals=np.zeros((2, N)),
            finished=[], next_obs=np.zeros((N, obs_dim), dtype=np.float32), ep_ret=np.zeros(N), ep_cost=np.zeros(N),
            ep_len=np.zeros(N, dtype=np.int64), ret_acc=np.zeros(N),
        )  # fmt: skip


# -- setup -----------------------------------------------------------------------------------------------------------
def build_state(cfg: PPOLagConfig, obs_dim: int, act_dim: int, act_space: gym.spaces.Box) -> TrainState:
    """Networks, optimiser, multiplier, normalisers and RNGs of a fresh run (warm-started if the config says so).

    ``torch.manual_seed(cfg.seed)`` is set first, so the initial weights are a function of the seed alone.

    Raises:
        ValueError: an ``init_policy`` whose architecture does not match the config's.
        icrl.rl.artifacts.ArtifactError: an unreadable ``init_policy`` or ``init_critics``.
    """
    torch.manual_seed(cfg.seed)
    policy = GaussianPolicy(
        obs_dim, act_dim, cfg.hidden, cfg.activation, cfg.obs_clip,
        action_low=act_space.low, action_high=act_space.high, init_log_std=cfg.init_log_std,
    )  # fmt: skip
    value_r = ValueNet(obs_dim, cfg.hidden, cfg.activation, cfg.obs_clip)
    value_c = ValueNet(obs_dim, cfg.hidden, cfg.activation, cfg.obs_clip)
    # The three networks share no parameters and each loss term touches one network, so one Adam over all of
    # them is three independent optimisers; the gradient norm is clipped per network, so that a large cost-
    # critic gradient cannot shrink the actor's step.
    param_sets = [list(policy.parameters()), list(value_r.parameters()), list(value_c.parameters())]
    params = [p for ps in param_sets for p in ps]
    state = TrainState(
        policy=policy, value_r=value_r, value_c=value_c, param_sets=param_sets,
        optimizer=torch.optim.Adam(params, lr=cfg.lr, eps=1e-5, fused=True),  # fused: ~3x faster steps on CPU
        lagrange=make_lagrange(cfg), obs_rms=RunningMeanStd((obs_dim,)), ret_rms=RunningMeanStd(()),
        noise_gen=torch.Generator().manual_seed(cfg.seed), rng=np.random.default_rng(cfg.seed),
    )  # fmt: skip
    if cfg.init_policy is not None:  # warm start (a checkpoint, if resumed, overrides it)
        init = artifacts.load_policy(cfg.init_policy)
        if init.architecture() != policy.architecture():
            raise ValueError(
                f"init_policy {cfg.init_policy} has architecture {init.architecture()}, the run needs "
                f"{policy.architecture()}; pass matching hidden/activation or another policy"
            )
        policy.load_state_dict(init.state_dict())
        state.obs_rms.mean = init.obs_norm.mean.double().numpy().copy()
        state.obs_rms.var = init.obs_norm.std.double().numpy().copy() ** 2
        state.obs_rms.count = _INIT_OBS_COUNT
    if cfg.init_critics is not None:
        init_r, init_c = artifacts.load_critics(cfg.init_critics)
        value_r.load_state_dict(init_r.state_dict())
        value_c.load_state_dict(init_c.state_dict())
    return state


def sync_normalizers(cfg: PPOLagConfig, state: TrainState) -> None:
    """Copy the running observation statistics into actor and critics (if the config normalises)."""
    if cfg.normalize_obs:
        mean, std = state.obs_rms.mean.astype(np.float32), robust_std(state.obs_rms.std()).astype(np.float32)
        for net in (state.policy, state.value_r, state.value_c):
            net.set_obs_normalization(mean, std)


# -- checkpoints -----------------------------------------------------------------------------------------------------
def save_checkpoint(path: Path, cfg: PPOLagConfig, state: TrainState, wall: float) -> None:
    """Write ``state`` (after ``state.epoch`` epochs, ``wall`` seconds in all) to ``path`` atomically."""
    tensors = {f"policy.{k}": v for k, v in state.policy.state_dict().items()}
    tensors.update({f"value_r.{k}": v for k, v in state.value_r.state_dict().items()})
    tensors.update({f"value_c.{k}": v for k, v in state.value_c.state_dict().items()})
    opt_tensors, groups = _optimizer_tensors(state.optimizer)
    tensors.update(opt_tensors)
    tensors.update(state.obs_rms.state_tensors("obs_rms"))
    tensors.update(state.ret_rms.state_tensors("ret_rms"))
    tensors["rng.noise"] = state.noise_gen.get_state()
    header = {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "epoch": state.epoch,
        "global_step": state.global_step,
        "wall_time_s": wall,
        "config": cfg.to_dict(),
        "lagrange": state.lagrange.state_dict(),
        "numpy_rng": state.rng.bit_generator.state,
        "optim_param_groups": groups,
        "git_revision": artifacts.git_revision(),
    }
    artifacts.write_safetensors(path, tensors, metadata={"state": json.dumps(header)})


def restore_checkpoint(path: Path, cfg: PPOLagConfig, state: TrainState) -> None:
    """Load the checkpoint at ``path`` into ``state`` (weights, optimiser, normalisers, RNGs, multiplier, counters).

    Raises:
        icrl.rl.artifacts.ArtifactError: not a PPO-Lagrangian checkpoint of this version, or unreadable.
        ValueError: the checkpoint was written with a different config (beyond :data:`_RESUMABLE_CHANGES`).
    """
    tensors, data = artifacts.read_safetensors(path, hint="delete it (or pass resume=False) to start afresh")
    header = json.loads(artifacts.safetensors_metadata(data)["state"])
    if header.get("format") != CHECKPOINT_FORMAT or header.get("version") != CHECKPOINT_VERSION:
        raise artifacts.ArtifactError(f"{path} is not a PPO-Lagrangian checkpoint of this version")
    saved, current = header["config"], cfg.to_dict()
    diff = sorted(k for k in set(saved) | set(current) if saved.get(k) != current.get(k) and k not in _RESUMABLE_CHANGES)
    if diff:
        raise ValueError(
            f"{path} was written with a different config (differs in {diff}); resume with the same "
            f"arguments, or choose a new output directory (or resume=False to overwrite)"
        )
    for prefix, net in (("policy.", state.policy), ("value_r.", state.value_r), ("value_c.", state.value_c)):
        net.load_state_dict({k[len(prefix) :]: v for k, v in tensors.items() if k.startswith(prefix)})
    _load_optimizer(state.optimizer, tensors, header["optim_param_groups"])
    state.obs_rms.load_state_tensors(tensors, "obs_rms")
    state.ret_rms.load_state_tensors(tensors, "ret_rms")
    state.noise_gen.set_state(tensors["rng.noise"])
    state.rng.bit_generator.state = header["numpy_rng"]
    state.lagrange.load_state_dict(header["lagrange"])
    state.epoch, state.global_step = int(header["epoch"]), int(header["global_step"])
    state.wall_before = float(header["wall_time_s"])


def _start_log(log_path: Path, resumed_epoch: int | None) -> None:
    """Empty the log of a fresh run; of a resumed one keep the records up to the checkpoint's epoch."""
    kept: list[str] = []
    if resumed_epoch is not None and log_path.exists():  # records after the checkpoint were written before a kill
        kept = [ln for ln in log_path.read_text().splitlines() if ln and json.loads(ln)["epoch"] <= resumed_epoch]
    artifacts.atomic_write_bytes(log_path, "".join(ln + "\n" for ln in kept).encode())


# -- one epoch: rollout, advantages, multiplier, update, statistics ---------------------------------------------------
def reset_envs(envs: Sequence[gym.Env], cfg: PPOLagConfig, epoch: int, buf: Rollout) -> None:
    """Reset every env with seeds of (seed, epoch) and forget the running episodes (a checkpoint boundary)."""
    seeds = _reset_seeds(cfg.seed, epoch, len(envs))
    buf.next_obs = np.stack([env.reset(seed=s)[0] for env, s in zip(envs, seeds)]).astype(np.float32)
    buf.ep_ret[:], buf.ep_cost[:], buf.ep_len[:], buf.ret_acc[:] = 0.0, 0.0, 0, 0.0


@torch.no_grad()
def collect_rollout(envs: Sequence[gym.Env], cfg: PPOLagConfig, state: TrainState, buf: Rollout) -> None:
    """Step every env ``cfg.rollout_steps`` times with the stochastic policy, filling ``buf``.

    The policy's forward for all envs is one batched call per step; the action noise comes from
    ``state.noise_gen``. An episode that ends is recorded in ``buf.finished`` and its env reset (unseeded); on a
    truncation the critics' values of the final observation are kept for bootstrapping.

    Raises:
        ValueError: an env that does not report ``info["cost"]``.
    """
    policy, value_r, value_c = state.policy, state.value_r, state.value_c
    act_dim = buf.act.shape[-1]
    logp_const = -(float(act_dim) * 0.5 * math.log(2.0 * math.pi))
    buf.finished = []
    buf.done[:] = False
    buf.term[:] = False
    obs = buf.next_obs
    std = policy.std
    log_std_sum = float(policy.log_std.sum())
    for t in range(cfg.rollout_steps):
        obs_t = torch.from_numpy(obs)
        mean = policy.mean_action(obs_t)
        noise = torch.randn(mean.shape, generator=state.noise_gen)
        action = mean + std * noise
        buf.obs[t] = obs_t
        buf.act[t] = action
        buf.logp[t] = logp_const - log_std_sum - 0.5 * noise.square().sum(-1)
        buf.val[0, t] = value_r(obs_t)
        buf.val[1, t] = value_c(obs_t)
        actions = action.numpy()
        next_obs = np.empty_like(obs)
        truncated_idx: list[int] = []
        final_obs: list[np.ndarray] = []
        for i, env in enumerate(envs):
            o, r, terminated, truncated, info = env.step(actions[i])
            try:
                c = float(info["cost"])
            except KeyError:
                raise ValueError(f"env {cfg.env!r} does not report info['cost']; it cannot be trained on") from None
            buf.rew[t, i], buf.cost[t, i] = r, c
            buf.ep_ret[i] += r
            buf.ep_cost[i] += c
            buf.ep_len[i] += 1
            if terminated or truncated:
                buf.done[t, i], buf.term[t, i] = True, bool(terminated)
                buf.finished.append((float(buf.ep_ret[i]), float(buf.ep_cost[i]), int(buf.ep_len[i])))
                buf.ep_ret[i], buf.ep_cost[i], buf.ep_len[i] = 0.0, 0.0, 0
                if not terminated:
                    truncated_idx.append(i)
                    final_obs.append(o)
                o, _ = env.reset()
            next_obs[i] = o
        if truncated_idx:  # bootstrap values of the final observations (truncation only)
            f_obs = torch.from_numpy(np.stack(final_obs).astype(np.float32))
            buf.boot[0, t, truncated_idx] = value_r(f_obs).numpy()
            buf.boot[1, t, truncated_idx] = value_c(f_obs).numpy()
        obs = next_obs
    buf.next_obs = obs
    last_obs = torch.from_numpy(obs)
    buf.last_vals = np.stack([value_r(last_obs).numpy(), value_c(last_obs).numpy()])


def advantages(cfg: PPOLagConfig, state: TrainState, buf: Rollout) -> tuple[np.ndarray, ...]:
    """Reward and cost GAE of the rollout, truncation-aware (:func:`gae`, :func:`next_values`).

    With ``cfg.normalize_reward`` the rewards are first divided by the running std of the discounted return,
    whose statistics (``state.ret_rms``, ``buf.ret_acc``) this updates.

    Returns:
        ``(adv_r, ret_r, adv_c, ret_c)``: advantages and value targets of reward and cost, (T, N) each.
    """
    vals = buf.val.numpy().astype(np.float64)
    next_vals = next_values(vals, buf.last_vals, buf.boot, buf.done)
    rewards = buf.rew
    if cfg.normalize_reward:
        returns = np.empty_like(buf.rew)
        ret_acc = buf.ret_acc
        for t in range(cfg.rollout_steps):
            ret_acc = ret_acc * cfg.gamma + buf.rew[t]
            returns[t] = ret_acc
            ret_acc = np.where(buf.done[t], 0.0, ret_acc)
        buf.ret_acc = ret_acc
        state.ret_rms.update(returns.reshape(-1))
        rewards = buf.rew / math.sqrt(float(state.ret_rms.var) + 1e-8)
    adv_r, ret_r = gae(rewards, vals[0], next_vals[0], buf.term, buf.done, cfg.gamma, cfg.lam)
    adv_c, ret_c = gae(buf.cost, vals[1], next_vals[1], buf.term, buf.done, cfg.cost_gamma, cfg.cost_lam)
    return adv_r, ret_r, adv_c, ret_c


def update_multiplier(state: TrainState, buf: Rollout) -> float:
    """Update λ once from the mean cost of the episodes finished in the epoch (none finished: no update); new λ."""
    ep_costs = [c for _, c, _ in buf.finished]
    if ep_costs:
        state.lagrange.update(float(np.mean(ep_costs)))
    return state.lagrange.value


_STAT_NAMES = ("pg_loss", "v_loss_r", "v_loss_c", "entropy", "approx_kl", "clipfrac")


def ppo_update(
    cfg: PPOLagConfig,
    state: TrainState,
    buf: Rollout,
    adv: tuple[np.ndarray, ...],
    lam: float,
    lr: float,
    actor_on: bool,
) -> dict[str, float]:
    """PPO's clipped-surrogate update on the penalised advantage, plus the critics' MSE and the entropy bonus.

    ``update_epochs`` passes over minibatches in the order of ``state.rng``; A = (Â_r − λ Â_c) / (1 + λ) with
    Â_r standardised and Â_c centred over the batch. Without ``actor_on`` (critic warm-up) only the critics learn.

    Args:
        cfg: The run's config.
        state: Networks and optimiser (updated in place).
        buf: The epoch's rollout.
        adv: ``(adv_r, ret_r, adv_c, ret_c)`` of :func:`advantages`.
        lam: The multiplier λ.
        lr: The learning rate of this epoch.
        actor_on: Whether the policy learns.

    Returns:
        The mean over minibatches of ``pg_loss, v_loss_r, v_loss_c, entropy, approx_kl, clipfrac``.
    """
    adv_r, ret_r, adv_c, ret_c = adv
    policy, value_r, value_c, optimizer = state.policy, state.value_r, state.value_c, state.optimizer
    B, obs_dim, act_dim = cfg.batch_size, buf.obs.shape[-1], buf.act.shape[-1]
    for group in optimizer.param_groups:
        group["lr"] = lr
    a_r = adv_r.reshape(-1)
    a_c = adv_c.reshape(-1)
    a_r = (a_r - a_r.mean()) / (a_r.std() + 1e-8)
    a_c = a_c - a_c.mean()
    b_adv = torch.as_tensor((a_r - lam * a_c) / (1.0 + lam), dtype=torch.float32)
    b_obs = buf.obs.reshape(B, obs_dim)
    b_act = buf.act.reshape(B, act_dim)
    b_logp = buf.logp.reshape(B)
    b_ret_r = torch.as_tensor(ret_r.reshape(-1), dtype=torch.float32)
    b_ret_c = torch.as_tensor(ret_c.reshape(-1), dtype=torch.float32)
    stats: dict[str, list[float]] = {k: [] for k in _STAT_NAMES}
    for _ in range(cfg.update_epochs):
        perm = torch.from_numpy(state.rng.permutation(B))
        kl_sum, kl_n = 0.0, 0
        for start in range(0, B, cfg.minibatch_size):
            idx = perm[start : start + cfg.minibatch_size]
            new_logp, entropy = policy.log_prob_entropy(b_obs[idx], b_act[idx])
            log_ratio = new_logp - b_logp[idx]
            ratio = log_ratio.exp()
            mb_adv = b_adv[idx]
            pg_loss = torch.max(-mb_adv * ratio, -mb_adv * ratio.clamp(1 - cfg.clip, 1 + cfg.clip)).mean()
            v_loss_r = 0.5 * (value_r(b_obs[idx]) - b_ret_r[idx]).square().mean()
            v_loss_c = 0.5 * (value_c(b_obs[idx]) - b_ret_c[idx]).square().mean()
            ent = entropy.mean()
            loss = cfg.vf_coef * (v_loss_r + v_loss_c)
            if actor_on:  # frozen policy during critic warm-up: no gradient reaches it, Adam skips it
                loss = loss + pg_loss - cfg.ent_coef * ent
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            for ps in state.param_sets:
                nn.utils.clip_grad_norm_(ps, cfg.max_grad_norm, foreach=True)
            optimizer.step()
            with torch.no_grad():
                approx_kl = float(((ratio - 1.0) - log_ratio).mean())
                clipfrac = float(((ratio - 1.0).abs() > cfg.clip).float().mean())
            values_mb = (pg_loss.item(), v_loss_r.item(), v_loss_c.item(), ent.item(), approx_kl, clipfrac)
            for k, v in zip(_STAT_NAMES, values_mb):
                stats[k].append(v)
            kl_sum, kl_n = kl_sum + approx_kl, kl_n + 1
        if cfg.target_kl is not None and kl_sum / kl_n > cfg.target_kl:
            break
    return {k: float(np.mean(v)) for k, v in stats.items()}


def update_obs_statistics(cfg: PPOLagConfig, state: TrainState, buf: Rollout) -> None:
    """Fold the epoch's observations into the running statistics (after the update, which saw the rollout's)."""
    if cfg.normalize_obs and not cfg.freeze_obs_norm:
        state.obs_rms.update(buf.obs.reshape(cfg.batch_size, buf.obs.shape[-1]).numpy())
        sync_normalizers(cfg, state)


# -- the run ---------------------------------------------------------------------------------------------------------
def _train_on(
    cfg: PPOLagConfig,
    envs: list[gym.Env],
    out: Path,
    progress: bool,
    log: Callable[[dict[str, Any]], None] | None,
    resume: bool,
    command: str,
) -> dict[str, Any]:
    """The run on built envs: set up (or resume), then per epoch rollout → advantages → λ → update → statistics →
    log and checkpoint; at the end evaluate and save the artifacts."""
    B, num_epochs = cfg.batch_size, cfg.num_epochs
    obs_space, act_space = envs[0].observation_space, envs[0].action_space
    if obs_space.shape is None or len(obs_space.shape) != 1 or act_space.shape is None or len(act_space.shape) != 1:
        raise ValueError(f"env {cfg.env!r} must have flat Box observation and action spaces")
    obs_dim, act_dim = int(obs_space.shape[0]), int(act_space.shape[0])

    state = build_state(cfg, obs_dim, act_dim, act_space)
    ckpt_path, log_path = _checkpoint_path(out), out / "log.jsonl"
    resumed = resume and ckpt_path.exists()
    if resumed:
        restore_checkpoint(ckpt_path, cfg, state)
    _start_log(log_path, state.epoch if resumed else None)
    artifacts.atomic_write_json(out / "config.json", cfg.to_dict())
    sync_normalizers(cfg, state)
    buf = Rollout.empty(cfg.rollout_steps, cfg.num_envs, obs_dim, act_dim)

    start_epoch = state.epoch
    bar = progress_bars.bar(num_epochs * B, initial=start_epoch * B, unit="step", desc="PPO-Lagrangian", show=progress)
    t_start = time.perf_counter()
    record: dict[str, Any] = {}
    try:
        for epoch in range(start_epoch, num_epochs):
            t_epoch = time.perf_counter()
            if epoch == 0 or (cfg.checkpoint_every and epoch % cfg.checkpoint_every == 0):
                reset_envs(envs, cfg, epoch, buf)
            collect_rollout(envs, cfg, state, buf)
            state.global_step += B
            t_rollout = time.perf_counter() - t_epoch
            adv = advantages(cfg, state, buf)
            lam = update_multiplier(state, buf)
            lr_now = cfg.lr * (1.0 - epoch / num_epochs) if cfg.anneal_lr else cfg.lr
            stats = ppo_update(cfg, state, buf, adv, lam, lr_now, actor_on=epoch >= cfg.critic_warmup_epochs)
            update_obs_statistics(cfg, state, buf)
            state.epoch = epoch + 1

            epoch_time = time.perf_counter() - t_epoch
            wall = state.wall_before + time.perf_counter() - t_start
            record = {
                "epoch": state.epoch,
                "steps": state.global_step,
                "wall_time_s": round(wall, 3),
                "steps_per_s": round(B / epoch_time, 1),
                "rollout_s": round(t_rollout, 3),
                "update_s": round(epoch_time - t_rollout, 3),
                "episodes": len(buf.finished),
                "ep_reward": _mean_or_none([r for r, _, _ in buf.finished]),
                "ep_cost": _mean_or_none([c for _, c, _ in buf.finished]),
                "ep_length": _mean_or_none([float(n) for _, _, n in buf.finished]),
                "lambda": lam,
                "lr": lr_now,
                **stats,
                "std_mean": float(state.policy.std.detach().mean()),
            }
            with log_path.open("a", encoding="utf-8") as fh:
                fh.write(json.dumps(record) + "\n")
            if state.epoch == num_epochs or (cfg.checkpoint_every and state.epoch % cfg.checkpoint_every == 0):
                save_checkpoint(ckpt_path, cfg, state, wall)
            bar.update(B)
            bar.set_postfix(
                R=f"{record['ep_reward']:.1f}" if record["ep_reward"] is not None else "-",
                C=f"{record['ep_cost']:.1f}" if record["ep_cost"] is not None else "-",
                lam=f"{lam:.3f}",
                sps=f"{record['steps_per_s']:.0f}",
                refresh=False,
            )
            if log is not None:
                log(record)
    finally:
        bar.close()
    if start_epoch == num_epochs and not record:  # already finished earlier: take the last logged record
        lines = [ln for ln in log_path.read_text().splitlines() if ln]
        record = json.loads(lines[-1]) if lines else {}
    return save_results(cfg, state, out, record, command, num_epochs)


def save_results(cfg: PPOLagConfig, state: TrainState, out: Path, record: dict[str, Any], command: str,
                 num_epochs: int) -> dict[str, Any]:
    """Evaluate the final policy (``cfg.eval_episodes`` deterministic episodes) and save policy and critics.

    Returns:
        :func:`train`'s result.
    """
    wall = float(record.get("wall_time_s", state.wall_before)) if record else state.wall_before
    state.policy.eval()
    metrics: dict[str, Any] = {}
    if cfg.eval_episodes > 0:
        metrics = evaluate(
            state.policy, cfg.env, cfg.eval_episodes, seed=cfg.seed + _EVAL_SEED_OFFSET,
            cost_limit=cfg.cost_limit, env_kwargs=cfg.env_kwargs if cfg.eval_env_kwargs is None else cfg.eval_env_kwargs,
        )  # fmt: skip
    env_name = envs_pkg.canonical_name(cfg.artifact_env or cfg.env)
    train_stats = {k: record.get(k) for k in ("ep_reward", "ep_cost", "lambda", "steps_per_s")}
    card = dict(
        command=command,
        seed=cfg.seed,
        wall_time_s=wall,
        steps=state.global_step,
        metrics={"eval": metrics, "last_epoch": train_stats},
        config=cfg.to_dict(),
        extra={"algorithm": "PPO-Lagrangian" + (" (PID)" if cfg.lagrangian == "pid" else "")},
    )
    policy_path = artifacts.save_policy(state.policy, out / "policy.safetensors", env=env_name, **card)
    critics_path = artifacts.save_critics(state.value_r, state.value_c, out / "critics.safetensors", env=env_name,
                                          **card)
    return {
        "policy": policy_path,
        "critics": critics_path,
        "metrics": metrics,
        "epochs": num_epochs,
        "steps": state.global_step,
        "wall_time_s": wall,
        "final_lambda": state.lagrange.value,
        "log": out / "log.jsonl",
    }
