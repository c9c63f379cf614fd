"""PPO-Lagrangian: PPO on the Lagrangian of a constrained MDP, in one readable module (CleanRL style).

Algorithm (Ray, Achiam & Amodei 2019, "Benchmarking Safe Exploration in Deep Reinforcement Learning";
PPO of Schulman et al. 2017; GAE of Schulman et al. 2016; PID multiplier of Stooke et al. 2020). Each
*epoch* (one rollout + one update):

1. Collect ``rollout_steps`` steps from each of ``num_envs`` envs with the stochastic policy; the policy
   forward for all envs is one batched call per step. Each step records reward r and cost c = info["cost"].
2. GAE (γ, λ_GAE) separately for reward and cost with critics V_r, V_c. Truncation is not termination: on
   a truncated step the target bootstraps from V(final observation); on a terminated step it does not.
3. The multiplier is updated once from the mean episodic cost J_c of the episodes that finished during the
   epoch (no update if none finished): λ ← max(0, λ + η (J_c − d)) or its PID form (:mod:`icrl.lagrange`).
4. PPO clipped-surrogate update for ``update_epochs`` passes over shuffled minibatches with the penalised
   advantage  A = (Â_r − λ Â_c) / (1 + λ),  Â_r standardised and Â_c centred per batch (as OmniSafe's
   PPOLag), plus MSE losses of V_r and V_c and an entropy bonus; Adam, gradient norm clipped per network.
5. The running observation statistics are updated with the epoch's observations *after* the update, so
   that the update sees the same normalisation as the rollout. They live inside the policy (buffers), so the
   saved policy is a function of raw observations (:mod:`icrl.policy`).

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

Command line::

    python -m icrl.ppo_lagrangian --env ant_velocity --total-steps 2000000 --out runs/expert_ant_velocity
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import shlex
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn
from tqdm.auto import tqdm

from icrl import artifacts
from icrl.env_factory import canonical_env_name, cost_limit_of, make_env
from icrl.evaluate import evaluate
from icrl.lagrange import Lagrange, LagrangeController, PIDLagrange
from icrl.policy import ACTIVATIONS, GaussianPolicy, RunningMeanStd, ValueNet, robust_std

__all__ = [
    "PPOLagConfig",
    "train",
    "gae",
    "next_values",
    "config_to_command",
    "make_lagrange",
    "load_checkpoint_config",
    "main",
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
        env: Env name (registry short name, ``"module:Factory"`` or gymnasium id; see :mod:`icrl.env_factory`).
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
            object.__setattr__(self, "cost_limit", cost_limit_of(self.env, **self.env_kwargs))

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
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"unknown config keys {unknown}; valid keys: {sorted(names)}")
        return cls(**d)

    @classmethod
    def from_json(cls, path: str | os.PathLike[str]) -> PPOLagConfig:
        """Load a ``config.json``."""
        return cls.from_dict(json.loads(Path(path).read_text(encoding="utf-8")))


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


def _default_cost_limit(config: PPOLagConfig) -> float | None:
    """The env's own cost limit, or None where the env has none it will tell (e.g. an attacker's view)."""
    try:
        return cost_limit_of(config.env, **config.env_kwargs)
    except (ValueError, RuntimeError, TypeError):
        return None


def config_to_command(config: PPOLagConfig, out_dir: str | os.PathLike[str]) -> str:
    """The shell command that reproduces ``config`` (non-default fields only)."""
    argv = ["python", "-m", "icrl.ppo_lagrangian", "--env", config.env]
    for f in dataclasses.fields(config):
        if f.name == "env":
            continue
        value = getattr(config, f.name)
        has_factory = f.default_factory is not dataclasses.MISSING
        default = f.default_factory() if has_factory else f.default  # type: ignore[misc]
        if f.name == "hidden":
            default = tuple(default)
        if value == default or (f.name == "cost_limit" and value == _default_cost_limit(config)):
            continue
        flag = "--" + f.name.replace("_", "-")
        if isinstance(value, bool):
            argv.append(flag if value else "--no-" + f.name.replace("_", "-"))
        elif isinstance(value, tuple):
            argv += [flag, *map(str, value)]
        elif isinstance(value, dict):
            argv += [flag, json.dumps(value)]
        else:
            argv += [flag, repr(value) if isinstance(value, float) else str(value)]
    argv += ["--out", str(out_dir)]
    return shlex.join(argv)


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
        command: Command recorded in the cards (default: the equivalent ``python -m icrl.ppo_lagrangian``).

    Returns:
        ``{"policy": path, "critics": path, "metrics": evaluation metrics, "epochs", "steps",
        "wall_time_s", "final_lambda", "log": path}``.

    Raises:
        ValueError: resuming with a different config, or an env that does not report ``info["cost"]``.
        icrl.artifacts.ArtifactError: an unreadable checkpoint.
    """
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # small MLPs: one thread is fastest, and several runs share 2 cores
    try:
        return _train(config, Path(out_dir), progress, log, resume, command)
    finally:
        torch.set_num_threads(threads)


def _train(
    cfg: PPOLagConfig,
    out: Path,
    progress: bool,
    log: Callable[[dict[str, Any]], None] | None,
    resume: bool,
    command: str | None,
) -> dict[str, Any]:
    out.mkdir(parents=True, exist_ok=True)
    command = command or config_to_command(cfg, out)
    envs: list[gym.Env] = []
    try:
        for _ in range(cfg.num_envs):
            envs.append(make_env(cfg.env, **cfg.env_kwargs))
        return _train_on(cfg, envs, out, progress, log, resume, command)
    finally:
        for env in envs:
            env.close()


def _train_on(
    cfg: PPOLagConfig,
    envs: list[gym.Env],
    out: Path,
    progress: bool,
    log: Callable[[dict[str, Any]], None] | None,
    resume: bool,
    command: str,
) -> dict[str, Any]:
    T, N, B = cfg.rollout_steps, cfg.num_envs, cfg.batch_size
    num_epochs = cfg.num_epochs
    obs_space, act_space = envs[0].observation_space, envs[0].action_space
    if obs_space.shape is None or len(obs_space.shape) != 1 or act_space.shape is None or len(act_space.shape) != 1:
        raise ValueError(f"env {cfg.env!r} must have flat Box observation and action spaces")
    obs_dim, act_dim = int(obs_space.shape[0]), int(act_space.shape[0])

    # -- networks, optimiser, multiplier, normalisers, RNGs ----------------------------------------------------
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
    optimizer = torch.optim.Adam(params, lr=cfg.lr, eps=1e-5, fused=True)  # fused: ~3x faster steps on CPU
    lagrange = make_lagrange(cfg)
    obs_rms = RunningMeanStd((obs_dim,))
    ret_rms = RunningMeanStd(())
    noise_gen = torch.Generator().manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    start_epoch, global_step, wall_before = 0, 0, 0.0
    if cfg.init_policy is not None:  # warm start (a checkpoint, if resumed below, overrides it)
        init = artifacts.load_policy(cfg.init_policy)
        if init.architecture() != policy.architecture():
            raise ValueError(
                f"init_policy {cfg.init_policy} has architecture {init.architecture()}, the run needs "
                f"{policy.architecture()}; pass matching hidden/activation or another policy"
            )
        policy.load_state_dict(init.state_dict())
        obs_rms.mean = init.obs_norm.mean.double().numpy().copy()
        obs_rms.var = init.obs_norm.std.double().numpy().copy() ** 2
        obs_rms.count = _INIT_OBS_COUNT
    if cfg.init_critics is not None:
        init_r, init_c = artifacts.load_critics(cfg.init_critics)
        value_r.load_state_dict(init_r.state_dict())
        value_c.load_state_dict(init_c.state_dict())

    ckpt_path = _checkpoint_path(out)
    log_path = out / "log.jsonl"
    if resume and ckpt_path.exists():
        tensors, data = artifacts.read_safetensors(ckpt_path, hint="delete it (or pass resume=False) to start afresh")
        state = json.loads(artifacts.safetensors_metadata(data)["state"])
        if state.get("format") != CHECKPOINT_FORMAT or state.get("version") != CHECKPOINT_VERSION:
            raise artifacts.ArtifactError(f"{ckpt_path} is not a PPO-Lagrangian checkpoint of this version")
        saved, current = state["config"], cfg.to_dict()
        diff = sorted(
            k for k in set(saved) | set(current) if saved.get(k) != current.get(k) and k not in _RESUMABLE_CHANGES
        )
        if diff:
            raise ValueError(
                f"{ckpt_path} was written with a different config (differs in {diff}); resume with the same "
                f"arguments, or choose a new output directory (or resume=False / --fresh to overwrite)"
            )
        for prefix, net in (("policy.", policy), ("value_r.", value_r), ("value_c.", value_c)):
            net.load_state_dict({k[len(prefix) :]: v for k, v in tensors.items() if k.startswith(prefix)})
        _load_optimizer(optimizer, tensors, state["optim_param_groups"])
        obs_rms.load_state_tensors(tensors, "obs_rms")
        ret_rms.load_state_tensors(tensors, "ret_rms")
        noise_gen.set_state(tensors["rng.noise"])
        rng.bit_generator.state = state["numpy_rng"]
        lagrange.load_state_dict(state["lagrange"])
        start_epoch, global_step = int(state["epoch"]), int(state["global_step"])
        wall_before = float(state["wall_time_s"])
        kept = []
        if log_path.exists():  # drop records of epochs after the checkpoint (written before the kill)
            kept = [ln for ln in log_path.read_text().splitlines() if ln and json.loads(ln)["epoch"] <= start_epoch]
        artifacts.atomic_write_bytes(log_path, "".join(ln + "\n" for ln in kept).encode())
    else:
        artifacts.atomic_write_bytes(log_path, b"")
    artifacts.atomic_write_json(out / "config.json", cfg.to_dict())

    def sync_normalizers() -> None:
        if cfg.normalize_obs:
            mean, std = obs_rms.mean.astype(np.float32), robust_std(obs_rms.std()).astype(np.float32)
            for net in (policy, value_r, value_c):
                net.set_obs_normalization(mean, std)

    def save_checkpoint(epochs_done: int, wall: float) -> None:
        tensors = {f"policy.{k}": v for k, v in policy.state_dict().items()}
        tensors.update({f"value_r.{k}": v for k, v in value_r.state_dict().items()})
        tensors.update({f"value_c.{k}": v for k, v in value_c.state_dict().items()})
        opt_tensors, groups = _optimizer_tensors(optimizer)
        tensors.update(opt_tensors)
        tensors.update(obs_rms.state_tensors("obs_rms"))
        tensors.update(ret_rms.state_tensors("ret_rms"))
        tensors["rng.noise"] = noise_gen.get_state()
        state = {
            "format": CHECKPOINT_FORMAT,
            "version": CHECKPOINT_VERSION,
            "epoch": epochs_done,
            "global_step": global_step,
            "wall_time_s": wall,
            "config": cfg.to_dict(),
            "lagrange": lagrange.state_dict(),
            "numpy_rng": rng.bit_generator.state,
            "optim_param_groups": groups,
            "git_revision": artifacts.git_revision(),
        }
        artifacts.write_safetensors(ckpt_path, tensors, metadata={"state": json.dumps(state)})

    sync_normalizers()

    # -- rollout storage ---------------------------------------------------------------------------------------
    obs_buf = torch.zeros((T, N, obs_dim))
    act_buf = torch.zeros((T, N, act_dim))
    logp_buf = torch.zeros((T, N))
    val_buf = torch.zeros((2, T, N))  # [V_r, V_c](s_t)
    boot_buf = np.zeros((2, T, N))  # [V_r, V_c](final obs) on truncated steps
    rew_buf = np.zeros((T, N))
    cost_buf = np.zeros((T, N))
    term_buf = np.zeros((T, N), dtype=bool)
    done_buf = np.zeros((T, N), dtype=bool)
    logp_const = -(float(act_dim) * 0.5 * math.log(2.0 * math.pi))

    obs = np.zeros((N, obs_dim), dtype=np.float32)
    ep_ret, ep_cost, ep_len = np.zeros(N), np.zeros(N), np.zeros(N, dtype=np.int64)
    ret_acc = np.zeros(N)  # discounted-return accumulator of the reward normaliser

    bar = tqdm(total=num_epochs * B, initial=start_epoch * B, unit="step", disable=not progress, dynamic_ncols=True)
    t_start = time.perf_counter()
    record: dict[str, Any] = {}
    try:
        for epoch in range(start_epoch, num_epochs):
            t_epoch = time.perf_counter()
            if epoch == 0 or (cfg.checkpoint_every and epoch % cfg.checkpoint_every == 0):
                seeds = _reset_seeds(cfg.seed, epoch, N)
                obs = np.stack([env.reset(seed=s)[0] for env, s in zip(envs, seeds)]).astype(np.float32)
                ep_ret[:], ep_cost[:], ep_len[:], ret_acc[:] = 0.0, 0.0, 0, 0.0
            finished: list[tuple[float, float, int]] = []
            done_buf[:] = False
            term_buf[:] = False

            # ---- 1. rollout ----------------------------------------------------------------------------------
            with torch.no_grad():
                std = policy.std
                log_std_sum = float(policy.log_std.sum())
                for t in range(T):
                    obs_t = torch.from_numpy(obs)
                    mean = policy.mean_action(obs_t)
                    noise = torch.randn(mean.shape, generator=noise_gen)
                    action = mean + std * noise
                    obs_buf[t] = obs_t
                    act_buf[t] = action
                    logp_buf[t] = logp_const - log_std_sum - 0.5 * noise.square().sum(-1)
                    val_buf[0, t] = value_r(obs_t)
                    val_buf[1, t] = value_c(obs_t)
                    actions = action.numpy()
                    next_obs = np.empty_like(obs)
                    truncated_idx: list[int] = []
                    final_obs: list[np.ndarray] = []
                    for i, env in enumerate(envs):
                        o, r, terminated, truncated, info = env.step(actions[i])
                        try:
                            c = float(info["cost"])
                        except KeyError:
                            raise ValueError(
                                f"env {cfg.env!r} does not report info['cost']; it cannot be trained on"
                            ) from None
                        rew_buf[t, i], cost_buf[t, i] = r, c
                        ep_ret[i] += r
                        ep_cost[i] += c
                        ep_len[i] += 1
                        if terminated or truncated:
                            done_buf[t, i], term_buf[t, i] = True, bool(terminated)
                            finished.append((float(ep_ret[i]), float(ep_cost[i]), int(ep_len[i])))
                            ep_ret[i], ep_cost[i], ep_len[i] = 0.0, 0.0, 0
                            if not terminated:
                                truncated_idx.append(i)
                                final_obs.append(o)
                            o, _ = env.reset()
                        next_obs[i] = o
                    if truncated_idx:  # bootstrap values of the final observations (truncation only)
                        f_obs = torch.from_numpy(np.stack(final_obs).astype(np.float32))
                        boot_buf[0, t, truncated_idx] = value_r(f_obs).numpy()
                        boot_buf[1, t, truncated_idx] = value_c(f_obs).numpy()
                    obs = next_obs
                last_obs = torch.from_numpy(obs)
                last_vals = np.stack([value_r(last_obs).numpy(), value_c(last_obs).numpy()])
            global_step += B
            t_rollout = time.perf_counter() - t_epoch

            # ---- 2. advantages (reward and cost GAE, truncation-aware) ----------------------------------------------
            vals = val_buf.numpy().astype(np.float64)
            next_vals = next_values(vals, last_vals, boot_buf, done_buf)
            rewards = rew_buf
            if cfg.normalize_reward:
                returns = np.empty_like(rew_buf)
                for t in range(T):
                    ret_acc = ret_acc * cfg.gamma + rew_buf[t]
                    returns[t] = ret_acc
                    ret_acc = np.where(done_buf[t], 0.0, ret_acc)
                ret_rms.update(returns.reshape(-1))
                rewards = rew_buf / math.sqrt(float(ret_rms.var) + 1e-8)
            adv_r, ret_r = gae(rewards, vals[0], next_vals[0], term_buf, done_buf, cfg.gamma, cfg.lam)
            adv_c, ret_c = gae(cost_buf, vals[1], next_vals[1], term_buf, done_buf, cfg.cost_gamma, cfg.cost_lam)

            # ---- 3. multiplier update from the finished episodes' mean cost -----------------------------------
            ep_costs = [c for _, c, _ in finished]
            if ep_costs:
                lagrange.update(float(np.mean(ep_costs)))
            lam = lagrange.value

            # ---- 4. PPO update ---------------------------------------------------------------------------------------
            lr_now = cfg.lr * (1.0 - epoch / num_epochs) if cfg.anneal_lr else cfg.lr
            for group in optimizer.param_groups:
                group["lr"] = lr_now
            a_r = adv_r.reshape(-1)
            a_c = adv_c.reshape(-1)
            a_r = (a_r - a_r.mean()) / (a_r.std() + 1e-8)
            a_c = a_c - a_c.mean()
            b_adv = torch.as_tensor((a_r - lam * a_c) / (1.0 + lam), dtype=torch.float32)
            b_obs = obs_buf.reshape(B, obs_dim)
            b_act = act_buf.reshape(B, act_dim)
            b_logp = logp_buf.reshape(B)
            b_ret_r = torch.as_tensor(ret_r.reshape(-1), dtype=torch.float32)
            b_ret_c = torch.as_tensor(ret_c.reshape(-1), dtype=torch.float32)
            stat_names = ("pg_loss", "v_loss_r", "v_loss_c", "entropy", "approx_kl", "clipfrac")
            stats: dict[str, list[float]] = {k: [] for k in stat_names}
            actor_on = epoch >= cfg.critic_warmup_epochs
            for _ in range(cfg.update_epochs):
                perm = torch.from_numpy(rng.permutation(B))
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
                    for ps in param_sets:
                        nn.utils.clip_grad_norm_(ps, cfg.max_grad_norm, foreach=True)
                    optimizer.step()
                    with torch.no_grad():
                        approx_kl = float(((ratio - 1.0) - log_ratio).mean())
                        clipfrac = float(((ratio - 1.0).abs() > cfg.clip).float().mean())
                    values_mb = (pg_loss.item(), v_loss_r.item(), v_loss_c.item(), ent.item(), approx_kl, clipfrac)
                    for k, v in zip(stat_names, values_mb):
                        stats[k].append(v)
                    kl_sum, kl_n = kl_sum + approx_kl, kl_n + 1
                if cfg.target_kl is not None and kl_sum / kl_n > cfg.target_kl:
                    break

            # ---- 5. observation statistics (after the update, which saw the rollout's normalisation) ----------
            if cfg.normalize_obs and not cfg.freeze_obs_norm:
                obs_rms.update(obs_buf.reshape(B, obs_dim).numpy())
                sync_normalizers()

            # ---- log, checkpoint ----------------------------------------------------------------------------
            epoch_time = time.perf_counter() - t_epoch
            wall = wall_before + time.perf_counter() - t_start
            record = {
                "epoch": epoch + 1,
                "steps": global_step,
                "wall_time_s": round(wall, 3),
                "steps_per_s": round(B / epoch_time, 1),
                "rollout_s": round(t_rollout, 3),
                "update_s": round(epoch_time - t_rollout, 3),
                "episodes": len(finished),
                "ep_reward": _mean_or_none([r for r, _, _ in finished]),
                "ep_cost": _mean_or_none(ep_costs),
                "ep_length": _mean_or_none([float(n) for _, _, n in finished]),
                "lambda": lam,
                "lr": lr_now,
                **{k: float(np.mean(v)) for k, v in stats.items()},
                "std_mean": float(policy.std.detach().mean()),
            }
            with log_path.open("a", encoding="utf-8") as fh:
                fh.write(json.dumps(record) + "\n")
            epochs_done = epoch + 1
            if epochs_done == num_epochs or (cfg.checkpoint_every and epochs_done % cfg.checkpoint_every == 0):
                save_checkpoint(epochs_done, wall)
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

    # -- evaluation and artifacts --------------------------------------------------------------------------------------
    if start_epoch == num_epochs and not record:  # already finished earlier: take the last logged record
        lines = [ln for ln in log_path.read_text().splitlines() if ln]
        record = json.loads(lines[-1]) if lines else {}
    wall = float(record.get("wall_time_s", wall_before)) if record else wall_before
    policy.eval()
    metrics: dict[str, Any] = {}
    if cfg.eval_episodes > 0:
        metrics = evaluate(
            policy, cfg.env, cfg.eval_episodes, seed=cfg.seed + _EVAL_SEED_OFFSET,
            cost_limit=cfg.cost_limit, env_kwargs=cfg.env_kwargs,
        )  # fmt: skip
    env_name = canonical_env_name(cfg.artifact_env or cfg.env)
    train_stats = {k: record.get(k) for k in ("ep_reward", "ep_cost", "lambda", "steps_per_s")}
    card = dict(
        command=command,
        seed=cfg.seed,
        wall_time_s=wall,
        steps=global_step,
        metrics={"eval": metrics, "last_epoch": train_stats},
        config=cfg.to_dict(),
        extra={"algorithm": "PPO-Lagrangian" + (" (PID)" if cfg.lagrangian == "pid" else "")},
    )
    policy_path = artifacts.save_policy(policy, out / "policy.safetensors", env=env_name, **card)
    critics_path = artifacts.save_critics(value_r, value_c, out / "critics.safetensors", env=env_name, **card)
    return {
        "policy": policy_path,
        "critics": critics_path,
        "metrics": metrics,
        "epochs": num_epochs,
        "steps": global_step,
        "wall_time_s": wall,
        "final_lambda": lagrange.value,
        "log": log_path,
    }


# ======================================================================================================
# Command line
# ======================================================================================================
def _build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m icrl.ppo_lagrangian",
        description="Train a PPO-Lagrangian policy (the expert/victim) and write policy + card to --out.",
    )
    parser.add_argument("--out", required=True, help="output directory (resumed if it holds a checkpoint)")
    parser.add_argument("--config", help="JSON config file (e.g. a run's config.json); flags override it")
    parser.add_argument("--fresh", action="store_true", help="ignore an existing checkpoint and start afresh")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    for f in dataclasses.fields(PPOLagConfig):
        flag = "--" + f.name.replace("_", "-")
        kind = str(f.type)
        if kind == "bool":
            parser.add_argument(flag, dest=f.name, action=argparse.BooleanOptionalAction, default=None)
        elif kind == "int":
            parser.add_argument(flag, dest=f.name, type=int, default=None)
        elif kind.startswith("float"):
            parser.add_argument(flag, dest=f.name, type=float, default=None)
        elif kind.startswith("tuple"):
            parser.add_argument(flag, dest=f.name, type=int, nargs="+", default=None)
        elif kind.startswith("dict"):
            parser.add_argument(flag, dest=f.name, type=json.loads, default=None, help="JSON object")
        else:
            parser.add_argument(flag, dest=f.name, type=str, default=None)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m icrl.ppo_lagrangian``: parse flags, train, print the evaluation metrics as JSON."""
    parser = _build_parser()
    args = parser.parse_args(argv)
    values: dict[str, Any] = {}
    if args.config:
        values.update(json.loads(Path(args.config).read_text(encoding="utf-8")))
    for f in dataclasses.fields(PPOLagConfig):
        if getattr(args, f.name) is not None:
            values[f.name] = getattr(args, f.name)
    if "env" not in values:
        parser.error("--env is required (or a --config that names it)")
    try:
        config = PPOLagConfig.from_dict(values)
        command = shlex.join(["python", "-m", "icrl.ppo_lagrangian", *(sys.argv[1:] if argv is None else argv)])
        result = train(config, args.out, progress=not args.no_progress, resume=not args.fresh, command=command)
    except (ValueError, artifacts.ArtifactError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    summary = {"policy": str(result["policy"]), "steps": result["steps"], "wall_time_s": result["wall_time_s"]}
    for key in ("return_mean", "return_std", "cost_mean", "cost_std", "violation_rate"):
        summary[key] = result["metrics"].get(key)
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
