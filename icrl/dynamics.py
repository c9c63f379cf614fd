"""System identification: a residual MLP f̂(s, a) → s' fitted to demonstrations (the paper's appendix).

The model is ``f̂(s, a) = s + σ_Δ ⊙ g((s − μ_s)/σ_s, a) + μ_Δ`` with ``g`` a tanh MLP of the normalised state
and the action and (μ_Δ, σ_Δ) the statistics of the state change Δ = s' − s, all stored in the module so that
f̂ is a function of raw observations and actions.  :meth:`DynamicsModel.as_sequential` gives the residual
part with every normalisation folded into its first and last ``Linear`` layers, so that

    f̂(s, a) = s + R([s, a]),   R an ``nn.Sequential`` of Linear/Tanh,

and the Lipschitz constants of f̂ follow from R's: ``L_f,s ≤ 1 + L_R,s`` and ``L_f,a = L_R,a``.

Held-out error is reported as the mean squared error over all state coordinates, in raw observation units
(the unit of the paper's 6.72e-4 on Ant-Velocity) and in units of each coordinate's state-change std.

Three options make f̂ easier to certify (all off by default, which is the paper's plain MSE fit):

* a *Jacobian penalty* μ·E‖∂R/∂(s, a)‖_F² on the raw-unit residual R (the Jacobian the closed-loop
  certificate propagates ℓ∞ boxes through, :mod:`certify.propagation.loop`), measured at training points
  moved by a small Gaussian in normalised units and estimated by one random projection per point
  (Hutchinson: E_u‖uᵀJ‖² = ‖J‖_F² for u with E[uuᵀ] = I);
* a *floor on the state scale* σ_s, so that a coordinate that barely varies in the data is not divided by
  its tiny std (which makes the folded first layer steep in that coordinate);
* a *bound-width penalty* μ·E[mean_i (u_i − l_i)] (:func:`bound_width_penalty`, in the spirit of CAROL's
  abstract-interpretation loss): (l, u) is the interval bound (IBP, :mod:`icrl.interval`) of g's output —
  f̂'s state change in units of σ_Δ — over the ℓ∞ box of radius R·σ around each training point, σ the data
  std of each state (σ_s) and action coordinate.  It penalises what the closed-loop certificate pays for: how
  much a box widens through f̂, including the tanh relaxations' looseness, not only the slope at the point.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from icrl.rl import progress
from icrl.interval import interval_width
from icrl.rl.policy import build_mlp, robust_std

__all__ = ["DynamicsConfig", "DynamicsModel", "fit_dynamics", "rollout_error", "residual_jacobian",
           "jacobian_penalty", "bound_width_penalty"]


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
        jacobian_penalty: Weight μ ≥ 0 of the smoothness term μ·E‖∂R/∂(s, a)‖_F² added to the MSE loss
            (:func:`jacobian_penalty`); 0 trains exactly as without it.
        jacobian_noise: Standard deviation, in normalised units (σ_s for states, 1 for actions), of the
            Gaussian that moves each training point before the Jacobian is measured there (0: on the data).
        min_state_std: Floor ≥ 0 on the state scale σ_s of the input normalisation, applied after
            :func:`icrl.rl.policy.robust_std` (0: no floor, today's rule).
        bound_penalty: Weight μ ≥ 0 of the bound-width term μ·:func:`bound_width_penalty` added to the MSE
            loss; 0 trains exactly as without it.
        bound_radius: Half-width R > 0 of the ℓ∞ box around each training point, in units of each
            coordinate's data std (σ_s for states, the actions' std for actions), over which the interval
            bound of the penalty is taken.
    """

    hidden: tuple[int, ...] = (256, 256)
    epochs: int = 200
    batch_size: int = 256
    lr: float = 1e-3
    weight_decay: float = 0.0
    val_fraction: float = 0.1
    patience: int = 15
    seed: int = 0
    jacobian_penalty: float = 0.0
    jacobian_noise: float = 0.1
    min_state_std: float = 0.0
    bound_penalty: float = 0.0
    bound_radius: float = 0.05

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
        for name in ("jacobian_penalty", "jacobian_noise", "min_state_std", "bound_penalty"):
            value = float(getattr(self, name))
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {getattr(self, name)}")
            object.__setattr__(self, name, value)
        radius = float(self.bound_radius)
        if not (math.isfinite(radius) and radius > 0):
            raise ValueError(f"bound_radius must be a finite number > 0 (in data stds, e.g. 0.05), "
                             f"got {self.bound_radius}")
        object.__setattr__(self, "bound_radius", radius)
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

    def set_normalization(self, states: np.ndarray, deltas: np.ndarray, min_state_std: float = 0.0) -> None:
        """Set μ_s, σ_s, μ_Δ, σ_Δ from training data.

        Constant state coordinates are not scaled (:func:`robust_std`), and σ_s is at least ``min_state_std``
        (0: no floor); σ_Δ is floored at 1e-6 — it scales the output, so a small one only makes f̂ smoother.
        """
        as_t = lambda x: torch.as_tensor(np.asarray(x), dtype=self.s_mean.dtype)  # noqa: E731
        self.s_mean.copy_(as_t(states.mean(0)))
        self.s_std.copy_(as_t(np.maximum(robust_std(states.std(0)), min_state_std)))
        self.d_mean.copy_(as_t(deltas.mean(0)))
        self.d_std.copy_(as_t(np.maximum(deltas.std(0), 1e-6)))

    def normalized_delta(self, state: Tensor, action: Tensor) -> Tensor:
        """g((s − μ_s)/σ_s, a): the prediction of (Δ − μ_Δ)/σ_Δ."""
        return self.net(torch.cat([(state - self.s_mean) / self.s_std, action], dim=-1))

    def residual(self, state: Tensor, action: Tensor) -> Tensor:
        """R(s, a) = μ_Δ + σ_Δ ⊙ g((s − μ_s)/σ_s, a), so that f̂(s, a) = s + R(s, a) (raw units)."""
        return self.d_mean + self.d_std * self.normalized_delta(state, action)

    def forward(self, state: Tensor, action: Tensor) -> Tensor:
        # s + R(s, a), summed left to right as before R had a name (bit-identical held-out figures)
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


def residual_jacobian(model: DynamicsModel, states: Tensor, actions: Tensor) -> Tensor:
    """The exact Jacobian ∂R/∂(s, a) of f̂'s residual at each point, raw units, shape ``(B, n, n + m)``.

    The state block plus the identity is ∂f̂/∂s; the last ``m`` columns are ∂f̂/∂a.

    Args:
        model: f̂.
        states, actions: raw points ``(B, n)``, ``(B, m)`` (cast to the model's dtype).
    """
    n = model.obs_dim

    def single(x: Tensor) -> Tensor:
        return model.residual(x[None, :n], x[None, n:])[0]

    x = torch.cat([torch.as_tensor(states), torch.as_tensor(actions)], dim=-1).to(model.s_mean.dtype)
    return torch.func.vmap(torch.func.jacrev(single))(x)


def jacobian_penalty(model: DynamicsModel, states: Tensor, actions: Tensor, noise: float,
                     generator: torch.Generator) -> Tensor:
    """An unbiased estimate of E‖∂R/∂(s, a)‖_F² over the points, each moved by N(0, noise²) in normalised units.

    One Rademacher projection u per point: ‖uᵀJ‖² has expectation ‖J‖_F² (Hutchinson), and uᵀJ is one
    vector-Jacobian product, so the term costs about one extra backward pass (differentiable in the weights).

    Args:
        model: f̂.
        states, actions: raw training points ``(B, n)``, ``(B, m)``.
        noise: the Gaussian's std in units of σ_s (states) and of 1 (actions); 0 measures on the points.
        generator: the source of the noise and of u (kept apart from the training's other randomness).
    """
    s, a = states, actions
    if noise > 0:
        s = s + noise * model.s_std * torch.randn(s.shape, generator=generator, dtype=s.dtype)
        a = a + noise * torch.randn(a.shape, generator=generator, dtype=a.dtype)
    s = s.detach().requires_grad_(True)
    a = a.detach().requires_grad_(True)
    out = model.residual(s, a)
    u = torch.randint(0, 2, out.shape, generator=generator, dtype=out.dtype) * 2 - 1
    g_s, g_a = torch.autograd.grad((out * u).sum(), (s, a), create_graph=True)
    return (g_s.pow(2).sum(1) + g_a.pow(2).sum(1)).mean()


def bound_width_penalty(model: DynamicsModel, states: Tensor, actions: Tensor, radius: float,
                        action_std: Tensor) -> Tensor:
    """The mean width of a sound interval bound of f̂'s normalised state change over boxes around the points.

    Around each point the box is ``|s' − s| ≤ R·σ_s``, ``|a' − a| ≤ R·σ_a`` (raw units), which is the cube of
    half-width R in the normalised input of g (whose state inputs are (s − μ_s)/σ_s and whose action inputs are
    raw actions, hence the σ_a).  The bound is IBP (:func:`icrl.interval.interval_bounds`) through g, so the
    width is in units of σ_Δ (the unit of the normalised MSE loss): raw width = σ_Δ ⊙ width.  The value is the
    mean over points and output coordinates; it is differentiable in the weights.

    Args:
        model: f̂.
        states, actions: raw training points ``(B, n)``, ``(B, m)``.
        radius: R > 0, in data stds.
        action_std: σ_a, the actions' per-coordinate std ``(m,)`` (same dtype as the model).
    """
    center = torch.cat([(states - model.s_mean) / model.s_std, actions], dim=-1)
    half = radius * torch.cat([torch.ones_like(model.s_std), action_std])
    return interval_width(model.net, center, half.expand_as(center)).mean()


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

    With ``config.jacobian_penalty`` μ > 0 the loss of each minibatch is MSE + μ·:func:`jacobian_penalty`;
    with ``config.bound_penalty`` μ_b > 0 it also adds μ_b·:func:`bound_width_penalty` at radius
    ``config.bound_radius``.  Early stopping and the model kept still follow the validation MSE alone.

    Args:
        states, actions, next_states: Transition arrays ``(N, n)``, ``(N, m)``, ``(N, n)``.
        episode: Episode index of each transition ``(N,)``; the validation split holds out whole episodes.
        config: Training configuration.
        log: Optional callable receiving one dict per epoch.

    Returns:
        The model with the best validation loss, and its training summary (epochs, train/val MSE and, with
        a Jacobian penalty, the validation points' mean ‖∂R/∂(s, a)‖_F²; with a bound penalty, their mean
        interval width ``val_bound_width``).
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
    model.set_normalization(states[train_mask], (next_states - states)[train_mask], config.min_state_std)
    target = (s2 - s - model.d_mean) / model.d_std
    opt = torch.optim.Adam(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    penalised = config.jacobian_penalty > 0
    noise_gen = torch.Generator().manual_seed(config.seed) if penalised else None
    bounded = config.bound_penalty > 0
    action_std = (torch.as_tensor(robust_std(actions[train_mask].std(0)), dtype=torch.float32) if bounded
                  else None)
    tr = np.flatnonzero(train_mask)
    va = torch.as_tensor(np.flatnonzero(val_mask))
    best, best_state, stale, epoch = math.inf, None, 0, 0
    for epoch in progress.bar(range(1, config.epochs + 1), unit="epoch", desc="f̂"):
        model.train()
        perm = torch.as_tensor(rng.permutation(tr))
        for start in range(0, len(perm), config.batch_size):
            idx = perm[start : start + config.batch_size]
            loss = ((model.normalized_delta(s[idx], a[idx]) - target[idx]) ** 2).mean()
            if penalised:
                loss = loss + config.jacobian_penalty * jacobian_penalty(
                    model, s[idx], a[idx], config.jacobian_noise, noise_gen)
            if bounded:
                loss = loss + config.bound_penalty * bound_width_penalty(
                    model, s[idx], a[idx], config.bound_radius, action_std)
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
    summary = {"epochs": epoch, "val_normalized_mse": best, "val_mse": raw_val}
    if penalised:
        jac = residual_jacobian(model, s[va], a[va]).detach()
        summary["val_jacobian_frobenius_sq"] = float(jac.pow(2).sum((1, 2)).mean())
    if bounded:
        with torch.no_grad():
            summary["val_bound_width"] = float(bound_width_penalty(model, s[va], a[va], config.bound_radius,
                                                                   action_std))
    return model, summary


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
