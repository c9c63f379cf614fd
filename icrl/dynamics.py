"""System identification: a residual MLP f̂(s, a) → s' fitted to demonstrations (the paper's appendix).

The model is ``f̂(s, a) = s + σ_Δ ⊙ g((s − μ_s)/σ_s, a) + μ_Δ`` with ``g`` a tanh MLP of the normalised state
and the action and (μ_Δ, σ_Δ) the statistics of the state change Δ = s' − s, all stored in the module so that
f̂ is a function of raw observations and actions.  :meth:`DynamicsModel.as_sequential` gives the residual
part with every normalisation folded into its first and last ``Linear`` layers, so that

    f̂(s, a) = s + R([s, a]),   R an ``nn.Sequential`` of Linear/Tanh,

and the Lipschitz constants of f̂ follow from R's: ``L_f,s ≤ 1 + L_R,s`` and ``L_f,a = L_R,a``.

Held-out error is reported as the mean squared error over all state coordinates, in raw observation units
(the unit of the paper's 6.72e-4 on Ant-Velocity) and in units of each coordinate's state-change std.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from icrl.policy import build_mlp, robust_std

__all__ = ["DynamicsConfig", "DynamicsModel", "fit_dynamics", "rollout_error"]


@dataclasses.dataclass(frozen=True)
class DynamicsConfig:
    """Training configuration of f̂.

    Attributes:
        hidden: Hidden layer sizes of the residual MLP.
        epochs: Maximum passes over the training transitions.
        batch_size: Minibatch size.
        lr: Adam learning rate.
        weight_decay: Adam weight decay.
        val_fraction: Share of training *episodes* held out for early stopping.
        patience: Epochs without validation improvement before stopping.
        seed: Seed of initialisation, shuffling and the validation split.
    """

    hidden: tuple[int, ...] = (256, 256)
    epochs: int = 200
    batch_size: int = 256
    lr: float = 1e-3
    weight_decay: float = 0.0
    val_fraction: float = 0.1
    patience: int = 15
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.hidden or any(int(h) < 1 for h in self.hidden):
            raise ValueError(f"hidden must be positive sizes, got {self.hidden}")
        for name in ("epochs", "batch_size", "patience"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not self.lr > 0:
            raise ValueError(f"lr must be > 0, got {self.lr}")
        if not 0 < self.val_fraction < 1:
            raise ValueError(f"val_fraction must be in (0, 1), got {self.val_fraction}")
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))


class DynamicsModel(nn.Module):
    """f̂(s, a) = s + σ_Δ ⊙ g((s − μ_s)/σ_s, a) + μ_Δ on raw observations and actions.

    Args:
        obs_dim: State (observation) size n.
        act_dim: Action size m.
        hidden: Hidden sizes of g.
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...] = (256, 256)) -> None:
        super().__init__()
        self.obs_dim, self.act_dim, self.hidden = int(obs_dim), int(act_dim), tuple(int(h) for h in hidden)
        self.net = build_mlp(self.obs_dim + self.act_dim, self.obs_dim, self.hidden, "tanh", out_gain=1.0)
        self.register_buffer("s_mean", torch.zeros(self.obs_dim))
        self.register_buffer("s_std", torch.ones(self.obs_dim))
        self.register_buffer("d_mean", torch.zeros(self.obs_dim))
        self.register_buffer("d_std", torch.ones(self.obs_dim))

    def architecture(self) -> dict[str, Any]:
        """What :meth:`from_architecture` needs to rebuild the module."""
        return {"kind": "dynamics", "obs_dim": self.obs_dim, "act_dim": self.act_dim, "hidden": list(self.hidden)}

    @classmethod
    def from_architecture(cls, arch: dict[str, Any]) -> DynamicsModel:
        return cls(int(arch["obs_dim"]), int(arch["act_dim"]), tuple(arch["hidden"]))

    def set_normalization(self, states: np.ndarray, deltas: np.ndarray) -> None:
        """Set μ_s, σ_s, μ_Δ, σ_Δ from training data (constant state coordinates not scaled: :func:`robust_std`;
        σ_Δ floored at 1e-6 — it scales the output, so a small one only makes f̂ smoother)."""
        as_t = lambda x: torch.as_tensor(np.asarray(x), dtype=self.s_mean.dtype)  # noqa: E731
        self.s_mean.copy_(as_t(states.mean(0)))
        self.s_std.copy_(as_t(robust_std(states.std(0))))
        self.d_mean.copy_(as_t(deltas.mean(0)))
        self.d_std.copy_(as_t(np.maximum(deltas.std(0), 1e-6)))

    def normalized_delta(self, state: Tensor, action: Tensor) -> Tensor:
        """g((s − μ_s)/σ_s, a): the prediction of (Δ − μ_Δ)/σ_Δ."""
        return self.net(torch.cat([(state - self.s_mean) / self.s_std, action], dim=-1))

    def forward(self, state: Tensor, action: Tensor) -> Tensor:
        return state + self.d_mean + self.d_std * self.normalized_delta(state, action)

    def as_sequential(self, dtype: torch.dtype = torch.float64) -> nn.Sequential:
        """The residual R with ``f̂(s, a) = s + R([s, a])`` as Linear/Tanh layers (a copy, normalisations folded)."""
        layers: list[nn.Module] = []
        linears = [m for m in self.net if isinstance(m, nn.Linear)]
        with torch.no_grad():
            for layer in self.net:
                if not isinstance(layer, nn.Linear):
                    layers.append(type(layer)())
                    continue
                w = layer.weight.detach().to(torch.float64).clone()
                b = layer.bias.detach().to(torch.float64).clone()
                if layer is linears[0]:
                    scale = torch.cat([1 / self.s_std.double(), torch.ones(self.act_dim, dtype=torch.float64)])
                    shift = torch.cat([self.s_mean.double() / self.s_std.double(), torch.zeros(self.act_dim, dtype=torch.float64)])
                    b = b - w @ shift
                    w = w * scale
                if layer is linears[-1]:
                    w = self.d_std.double()[:, None] * w
                    b = self.d_std.double() * b + self.d_mean.double()
                lin = nn.Linear(w.shape[1], w.shape[0], dtype=dtype)
                lin.weight.copy_(w.to(dtype))
                lin.bias.copy_(b.to(dtype))
                layers.append(lin)
        return nn.Sequential(*layers)


def _split_episodes(n_episodes: int, fraction: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    order = rng.permutation(n_episodes)
    n_val = max(1, int(round(fraction * n_episodes))) if n_episodes > 1 else 0
    return np.sort(order[n_val:]), np.sort(order[:n_val])


def fit_dynamics(
    states: np.ndarray,
    actions: np.ndarray,
    next_states: np.ndarray,
    episode: np.ndarray,
    config: DynamicsConfig,
    log: Any = None,
) -> tuple[DynamicsModel, dict[str, float]]:
    """Fit f̂ to transitions by minimising the MSE of the normalised state change (early-stopped).

    Args:
        states, actions, next_states: Transition arrays ``(N, n)``, ``(N, m)``, ``(N, n)``.
        episode: Episode index of each transition ``(N,)``; the validation split holds out whole episodes.
        config: Training configuration.
        log: Optional callable receiving one dict per epoch.

    Returns:
        The model with the best validation loss, and its training summary (epochs, train/val MSE).
    """
    if not (len(states) == len(actions) == len(next_states) == len(episode)):
        raise ValueError("states, actions, next_states and episode must have the same length")
    if len(states) < 2:
        raise ValueError("need at least 2 transitions to fit dynamics; collect demonstrations first")
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    episodes = np.unique(episode)
    train_eps, val_eps = _split_episodes(len(episodes), config.val_fraction, rng)
    train_mask = np.isin(episode, episodes[train_eps])
    val_mask = ~train_mask if val_eps.size else train_mask
    s = torch.as_tensor(states, dtype=torch.float32)
    a = torch.as_tensor(actions, dtype=torch.float32)
    s2 = torch.as_tensor(next_states, dtype=torch.float32)
    model = DynamicsModel(states.shape[1], actions.shape[1], config.hidden)
    model.set_normalization(states[train_mask], (next_states - states)[train_mask])
    target = (s2 - s - model.d_mean) / model.d_std
    opt = torch.optim.Adam(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    tr = np.flatnonzero(train_mask)
    va = torch.as_tensor(np.flatnonzero(val_mask))
    best, best_state, stale, epoch = math.inf, None, 0, 0
    for epoch in range(1, config.epochs + 1):
        model.train()
        perm = torch.as_tensor(rng.permutation(tr))
        for start in range(0, len(perm), config.batch_size):
            idx = perm[start : start + config.batch_size]
            loss = ((model.normalized_delta(s[idx], a[idx]) - target[idx]) ** 2).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        model.eval()
        with torch.no_grad():
            val = float(((model.normalized_delta(s[va], a[va]) - target[va]) ** 2).mean())
        if log is not None:
            log({"epoch": epoch, "val_normalized_mse": val})
        if val < best - 1e-7:
            best, stale = val, 0
            best_state = {k: v.clone() for k, v in model.state_dict().items()}
        else:
            stale += 1
            if stale >= config.patience:
                break
    if best_state is None:
        raise RuntimeError("dynamics training produced a NaN validation loss; lower --lr or check the data")
    model.load_state_dict(best_state)
    model.eval()
    with torch.no_grad():
        raw_val = float(((model(s[va], a[va]) - s2[va]) ** 2).mean())
    return model, {"epochs": epoch, "val_normalized_mse": best, "val_mse": raw_val}


@torch.no_grad()
def rollout_error(
    model: DynamicsModel,
    states: np.ndarray,
    actions: np.ndarray,
    next_states: np.ndarray,
    episode: np.ndarray,
    horizons: tuple[int, ...] = (1, 10),
) -> dict[str, float]:
    """Open-loop prediction error of f̂ on held-out episodes: MSE after k model steps, for each k.

    From every start t of each episode with t + k inside it, f̂ is iterated k times on the recorded actions
    and compared with the recorded s_{t+k}.  The one-step value is the usual held-out MSE.

    Returns:
        ``{"mse_1": …, "mse_10": …, "normalized_mse_1": …}``: raw units and units of the state-change std.
    """
    model.eval()
    out: dict[str, float] = {}
    s_all = torch.as_tensor(states, dtype=torch.float32)
    a_all = torch.as_tensor(actions, dtype=torch.float32)
    s2_all = torch.as_tensor(next_states, dtype=torch.float32)
    for k in horizons:
        errs, nerrs = [], []
        for e in np.unique(episode):
            idx = np.flatnonzero(episode == e)
            if len(idx) < k:
                continue
            starts = idx[: len(idx) - k + 1]
            pred = s_all[starts]
            for j in range(k):
                pred = model(pred, a_all[starts + j])
            true = s2_all[starts + k - 1]
            errs.append(((pred - true) ** 2).mean(dim=1))
            nerrs.append((((pred - true) / model.d_std) ** 2).mean(dim=1))
        if not errs:
            raise ValueError(f"no held-out episode is at least {k} steps long")
        out[f"mse_{k}"] = float(torch.cat(errs).mean())
        out[f"normalized_mse_{k}"] = float(torch.cat(nerrs).mean())
    return out
