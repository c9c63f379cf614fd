"""Behaviour cloning: a warm start for the ICRL learner from the demonstrations.

The Gaussian policy's mean is regressed onto the demonstrated actions (MSE), with the observation
normalisation set from the demonstrations, so the learner starts near the expert's behaviour and PPO only
has to adapt it to the learned constraint.  Only (s, a) pairs are used: no reward, no cost.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from icrl.rl.policy import GaussianPolicy, robust_std

__all__ = ["BCConfig", "behaviour_clone"]


@dataclasses.dataclass(frozen=True)
class BCConfig:
    """Settings of :func:`behaviour_clone`.

    Attributes:
        hidden: Hidden sizes (must match the PPO learner's).
        epochs: Passes over the demonstrations.
        batch_size: Minibatch size.
        lr: Adam learning rate.
        init_log_std: Log-std the cloned policy starts PPO with.
        seed: Seed of initialisation and minibatch order.
    """

    hidden: tuple[int, ...] = (64, 64)
    epochs: int = 30
    batch_size: int = 256
    lr: float = 1e-3
    init_log_std: float = -1.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 1 or not self.lr > 0:
            raise ValueError("BC needs epochs >= 1, batch_size >= 1 and lr > 0")
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))


def behaviour_clone(
    obs: np.ndarray,
    actions: np.ndarray,
    action_low: np.ndarray,
    action_high: np.ndarray,
    config: BCConfig,
) -> tuple[GaussianPolicy, dict[str, float]]:
    """Fit a :class:`GaussianPolicy` mean to (obs, action) pairs by MSE.

    Returns:
        The policy (eval mode) and ``{"bc_mse": final training MSE}``.
    """
    if len(obs) != len(actions) or len(obs) == 0:
        raise ValueError("behaviour cloning needs as many (non-zero) observations as actions")
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    policy = GaussianPolicy(obs.shape[1], actions.shape[1], config.hidden, action_low=action_low,
                            action_high=action_high, init_log_std=config.init_log_std)
    policy.set_obs_normalization(obs.mean(0), robust_std(obs.std(0)))
    o = torch.as_tensor(obs, dtype=torch.float32)
    a = torch.as_tensor(actions, dtype=torch.float32)
    opt = torch.optim.Adam(policy.mean_net.parameters(), lr=config.lr)
    loss = torch.zeros(())
    for _ in range(config.epochs):
        perm = torch.as_tensor(rng.permutation(len(o)))
        for start in range(0, len(o), config.batch_size):
            idx = perm[start : start + config.batch_size]
            loss = (policy.mean_action(o[idx]) - a[idx]).pow(2).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
    with torch.no_grad():
        mse = float((policy(o) - a).pow(2).mean())
    return policy.eval(), {"bc_mse": mse}
