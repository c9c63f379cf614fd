"""Q-critics of a fixed policy, fitted by fitted-Q evaluation: the victim's Q_r, Q_c and the learner's Q_c^ψ.

The L2 baselines (FGSM, PGD, max-reward, max-cost; Liu et al. 2022) need the victim's critics
``Q_r(s, a)``, ``Q_c(s, a)`` of its deployed deterministic policy π; the paper's Table 3 ICRL column needs a
cost critic ``Q_c^ψ`` of the learner π_L under the learned cost ψ.  All three are fitted the same way:

1. :func:`collect_transitions`: rollouts of π with Gaussian action noise of a few scales (so that the
   critic sees actions around π(s), which is where attacks query it: π(s + δ));
2. :func:`fit_q`: temporal-difference regression of Q(s, a) on ``y = x + γ (1 − terminated) Q̄(s', π(s'))``
   with a Polyak-averaged target network Q̄, where ``x`` is the per-step signal (reward, ground-truth cost,
   or ψ(s')).  Truncation bootstraps (the episode would have gone on); termination does not.

The held-out TD error (on whole held-out episodes) and its ratio to the variance of the targets go in the
critic's card.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor, nn

from icrl.rl import progress
from icrl.rl.policy import build_mlp, robust_std

__all__ = ["QCritic", "QFitConfig", "Transitions", "collect_transitions", "fit_q"]


class QCritic(nn.Module):
    """Q(s, a) = scale · R([(s − μ)/σ, a]) on raw observations; output shape ``(B,)``.

    Args:
        obs_dim: Observation size.
        act_dim: Action size.
        hidden: Hidden sizes of R.
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden: Sequence[int] = (256, 256)) -> None:
        super().__init__()
        self.obs_dim, self.act_dim, self.hidden = int(obs_dim), int(act_dim), tuple(int(h) for h in hidden)
        self.net = build_mlp(self.obs_dim + self.act_dim, 1, self.hidden, "tanh", out_gain=1.0)
        self.register_buffer("mean", torch.zeros(self.obs_dim))
        self.register_buffer("std", torch.ones(self.obs_dim))
        self.register_buffer("scale", torch.ones(()))

    def architecture(self) -> dict[str, Any]:
        return {"class": "QCritic", "obs_dim": self.obs_dim, "act_dim": self.act_dim, "hidden": list(self.hidden)}

    @classmethod
    def from_architecture(cls, arch: dict[str, Any]) -> QCritic:
        if arch.get("class") != "QCritic":
            raise ValueError(f"architecture is for {arch.get('class')!r}, not QCritic")
        return cls(int(arch["obs_dim"]), int(arch["act_dim"]), tuple(arch["hidden"]))

    def forward(self, obs: Tensor, action: Tensor) -> Tensor:
        z = torch.cat([(obs - self.mean) / self.std, action], dim=-1)
        return self.scale * self.net(z).squeeze(-1)


@dataclasses.dataclass
class Transitions:
    """Flattened rollouts: ``(s, a, s', terminated, episode)`` and the per-step signals that were recorded."""

    obs: np.ndarray
    actions: np.ndarray
    next_obs: np.ndarray
    terminated: np.ndarray
    episode: np.ndarray
    signals: dict[str, np.ndarray]


def collect_transitions(
    make_env: Callable[[], gym.Env],
    policy: Callable[[Tensor], Tensor],
    episodes: int,
    seed: int,
    noise_stds: Sequence[float] = (0.0, 0.1, 0.3),
    signals: Sequence[str] = ("reward", "cost"),
) -> Transitions:
    """Roll out ``policy`` with Gaussian action noise, episode ``i`` with std ``noise_stds[i % len]``.

    Args:
        make_env: Env factory (an :class:`icrl.attacker_view.AttackerView` for L1 data, where ``"cost"``
            cannot be recorded).
        policy: Deterministic policy on raw observations (batch in, batch out).
        episodes: Number of episodes.
        seed: Episode ``i`` is reset with ``seed + i``; the noise is seeded from ``seed`` too.
        noise_stds: Action-noise scales, cycled over episodes.
        signals: What to record per step: ``"reward"`` and/or ``"cost"`` (``info["cost"]``).
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    env = make_env()
    rng = np.random.default_rng(seed)
    low, high = env.action_space.low, env.action_space.high
    rows: dict[str, list] = {k: [] for k in ("obs", "actions", "next_obs", "terminated", "episode", *signals)}
    try:
        for i in range(episodes):
            std = float(noise_stds[i % len(noise_stds)])
            obs, _ = env.reset(seed=seed + i)
            done = False
            while not done:
                with torch.no_grad():
                    act = policy(torch.as_tensor(obs[None], dtype=torch.float32))[0].numpy()
                act = np.clip(act + std * rng.standard_normal(act.shape), low, high).astype(np.float32)
                next_obs, reward, terminated, truncated, info = env.step(act)
                rows["obs"].append(obs)
                rows["actions"].append(act)
                rows["next_obs"].append(next_obs)
                rows["terminated"].append(terminated)
                rows["episode"].append(i)
                if "reward" in signals:
                    rows["reward"].append(reward)
                if "cost" in signals:
                    rows["cost"].append(info["cost"])
                obs, done = next_obs, terminated or truncated
    finally:
        env.close()
    return Transitions(
        obs=np.asarray(rows["obs"], np.float32),
        actions=np.asarray(rows["actions"], np.float32),
        next_obs=np.asarray(rows["next_obs"], np.float32),
        terminated=np.asarray(rows["terminated"], bool),
        episode=np.asarray(rows["episode"], np.int64),
        signals={k: np.asarray(rows[k], np.float64) for k in signals},
    )


@dataclasses.dataclass(frozen=True)
class QFitConfig:
    """Fitted-Q evaluation settings.

    Attributes:
        gamma: Discount (the trainer's: 0.99).
        hidden: Hidden sizes of the critic.
        updates: Gradient steps.
        batch_size: Minibatch size.
        lr: Adam learning rate.
        tau: Polyak rate of the target network.
        val_fraction: Share of episodes held out for the reported TD error.
        seed: Seed of initialisation, minibatches and the split.
    """

    gamma: float = 0.99
    hidden: tuple[int, ...] = (256, 256)
    updates: int = 20000
    batch_size: int = 256
    lr: float = 3e-4
    tau: float = 0.005
    val_fraction: float = 0.2
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0 <= self.gamma < 1:
            raise ValueError(f"gamma must be in [0, 1), got {self.gamma}")
        if self.updates < 1 or self.batch_size < 1:
            raise ValueError("updates and batch_size must be >= 1")
        if not (self.lr > 0 and 0 < self.tau <= 1 and 0 < self.val_fraction < 1):
            raise ValueError("need lr > 0, tau in (0, 1], val_fraction in (0, 1)")
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))


def fit_q(
    data: Transitions,
    signal: np.ndarray,
    policy: Callable[[Tensor], Tensor],
    config: QFitConfig,
) -> tuple[QCritic, dict[str, float]]:
    """Fit Q^π for the per-step ``signal`` by TD regression with a target network (fitted-Q evaluation).

    Args:
        data: Transitions (from :func:`collect_transitions`).
        signal: The per-step quantity whose discounted sum Q estimates (reward, cost, or ψ(s')), ``(N,)``.
        policy: The evaluated deterministic policy π (used for the bootstrap action π(s')).
        config: Settings.

    Returns:
        The critic and its held-out metrics: the TD MSE on held-out episodes, the variance of their TD targets,
        and the ratio of the two.
    """
    if len(signal) != len(data.obs):
        raise ValueError(f"signal has {len(signal)} rows but the data has {len(data.obs)} transitions")
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    episodes = np.unique(data.episode)
    n_val = max(1, int(round(config.val_fraction * len(episodes))))
    val_eps = rng.choice(episodes, size=n_val, replace=False)
    val = np.isin(data.episode, val_eps)
    tr_idx, va_idx = np.flatnonzero(~val), np.flatnonzero(val)
    if len(tr_idx) == 0:
        raise ValueError("need at least 2 episodes to fit and validate a critic")

    s = torch.as_tensor(data.obs)
    a = torch.as_tensor(data.actions)
    s2 = torch.as_tensor(data.next_obs)
    x = torch.as_tensor(signal, dtype=torch.float32)
    not_done = torch.as_tensor(~data.terminated, dtype=torch.float32)
    with torch.no_grad():
        a2 = policy(s2)

    q = QCritic(s.shape[1], a.shape[1], config.hidden)
    q.mean.copy_(s[tr_idx].mean(0))
    q.std.copy_(torch.as_tensor(robust_std(s[tr_idx].std(0)), dtype=q.std.dtype))
    q.scale.fill_(max(float(x[tr_idx].abs().mean()) / (1 - config.gamma), 1e-3))
    target = QCritic(s.shape[1], a.shape[1], config.hidden)
    target.load_state_dict(q.state_dict())
    opt = torch.optim.Adam(q.net.parameters(), lr=config.lr)
    tr = torch.as_tensor(tr_idx)
    for _ in progress.bar(config.updates, unit="update", desc="fitted Q"):
        idx = tr[torch.as_tensor(rng.integers(0, len(tr), config.batch_size))]
        with torch.no_grad():
            y = x[idx] + config.gamma * not_done[idx] * target(s2[idx], a2[idx])
        loss = ((q(s[idx], a[idx]) - y) / q.scale).pow(2).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        with torch.no_grad():
            for p, tp in zip(q.net.parameters(), target.net.parameters()):
                tp.mul_(1 - config.tau).add_(config.tau * p)
    q.eval()
    va = torch.as_tensor(va_idx)
    with torch.no_grad():
        y = x[va] + config.gamma * not_done[va] * q(s2[va], a2[va])
        td = float((q(s[va], a[va]) - y).pow(2).mean())
        var = float(y.var())
    return q, {
        "td_mse_heldout": td,
        "target_var_heldout": var,
        "td_mse_over_var": td / var if var > 0 else math.nan,
        "train_transitions": int(len(tr_idx)),
        "heldout_transitions": int(len(va_idx)),
    }
