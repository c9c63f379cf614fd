"""The learned closed loop under observation attack: the one home of the system every certificate is about.

With the victim's deterministic policy π (the Gaussian's mean, observation normalisation and clip folded in,
action clamped to the action box), the learned dynamics f̂ and the learned constraint ψ, the loop is

    s_{t+1} = f̂(s_t, clamp(π(s_t + δ_t))) + w_t,        t = 0 … T−1,
    R(δ_{0:T−1}) = Σ_{t=0..T−1} ψ(x_t) − ψ(x_t^nom),

where x_t is what ψ reads of the transition (s_t, a_t, s_{t+1}) (``constraint_input``,
:func:`icrl.rl.transition.constraint_input`): s_{t+1} (the default), (s_t, a_t) or (s_t, s_{t+1});

where s_0 is a real initial state, δ_t ∈ B∞(ε) is an independent perturbation of the observation at every
step (not one δ shared by all steps), w_t ∈ B∞(r) is an optional model-error disturbance (the bridge to the
real environment, :mod:`certify.conformal`; ``r = 0`` for the model's own certificate) and s^nom is the
clean rollout (δ = 0, w = 0).  ``docs/certificates.md`` states the assumptions.

Everything runs in float64 (certificates are computed in float64; the rollout used to check them must see
the same function).
"""

from __future__ import annotations

import copy
import dataclasses
import math

import torch
from torch import Tensor, nn

from icrl.rl.transition import PSI_INPUTS, input_size, transition_cost

__all__ = ["ClosedLoop"]


def _deepcopy_f64(net: nn.Sequential) -> nn.Sequential:
    """A float64 deep copy of ``net`` (the caller's network is left untouched)."""
    return copy.deepcopy(net).to(torch.float64)


def _f64_copy(module: nn.Module) -> nn.Module:
    seq = module.as_sequential(torch.float64)  # type: ignore[operator]
    for p in seq.parameters():
        p.requires_grad_(False)
    return seq.eval()


class _Psi(nn.Module):
    def __init__(self, net: nn.Module, kind: str) -> None:
        super().__init__()
        self.net, self.input = net, kind

    def forward(self, x: Tensor) -> Tensor:
        return self.net(x).reshape(-1)


@dataclasses.dataclass(frozen=True, eq=False)
class ClosedLoop:
    """The learned closed loop f̂ ∘ clamp ∘ π with the learned cost ψ, in float64.

    Attributes:
        obs_mean: the policy's observation normalisation μ, shape ``(n,)``.
        obs_std: σ, shape ``(n,)``.
        obs_clip: the clip c of the normalised observation (``inf``: none).
        policy_net: the policy's mean network on *normalised* observations (Linear/Tanh|ReLU layers).
        action_low: the action box's lower corner, shape ``(m,)``.
        action_high: its upper corner.
        dynamics_residual: R with f̂(s, a) = s + R([s, a]) (normalisations folded in).
        constraint: ψ on its raw input vector, ``Linear/Tanh …, Linear, Sigmoid`` with output ``(B, 1)``.
        constraint_input: what ψ reads of a transition: ``"state"`` (s_{t+1}), ``"state_action"`` (s_t, a_t) or
            ``"transition"`` (s_t, s_{t+1}); :data:`icrl.rl.transition.PSI_INPUTS`.
    """

    obs_mean: Tensor
    obs_std: Tensor
    obs_clip: float
    policy_net: nn.Module
    action_low: Tensor
    action_high: Tensor
    dynamics_residual: nn.Module
    constraint: nn.Module
    constraint_input: str = "state"

    def __post_init__(self) -> None:
        if self.constraint_input not in PSI_INPUTS:
            raise ValueError(f"constraint_input must be one of {', '.join(PSI_INPUTS)}, got {self.constraint_input!r}")

    @classmethod
    def from_models(cls, policy: nn.Module, dynamics: nn.Module, constraint: nn.Module) -> ClosedLoop:
        """Build the loop from the project's models.

        Args:
            policy: an :class:`icrl.rl.policy.GaussianPolicy` (its deterministic mean is the deployed action).
            dynamics: an :class:`icrl.dynamics.DynamicsModel` (residual form).
            constraint: an :class:`icrl.constraint.ConstraintNet` (sigmoid output, so ψ ∈ (0, 1)).

        Raises:
            TypeError: if a model lacks the methods the loop needs (``obs_norm``, ``mean_net``,
                ``as_sequential``).
        """
        for name, m, attrs in (("policy", policy, ("obs_norm", "mean_net", "action_low", "action_high")),
                               ("dynamics", dynamics, ("as_sequential",)),
                               ("constraint", constraint, ("as_sequential",))):
            missing = [a for a in attrs if not hasattr(m, a)]
            if missing:
                raise TypeError(f"the {name} model {type(m).__name__} lacks {', '.join(missing)}; pass the "
                                "project's GaussianPolicy / DynamicsModel / ConstraintNet (or wrap yours alike)")
        pol = policy.mean_net
        layers = []
        for layer in pol:
            if isinstance(layer, nn.Linear):
                lin = nn.Linear(layer.in_features, layer.out_features, dtype=torch.float64)
                with torch.no_grad():
                    lin.weight.copy_(layer.weight.detach().double())
                    lin.bias.copy_(layer.bias.detach().double())
                layers.append(lin)
            else:
                layers.append(type(layer)())
        policy_net = nn.Sequential(*layers).eval()
        for p in policy_net.parameters():
            p.requires_grad_(False)
        return cls(
            obs_mean=policy.obs_norm.mean.detach().double().clone(),
            obs_std=policy.obs_norm.std.detach().double().clone(),
            obs_clip=float(policy.obs_norm.clip),
            policy_net=policy_net,
            action_low=policy.action_low.detach().double().clone(),
            action_high=policy.action_high.detach().double().clone(),
            dynamics_residual=_f64_copy(dynamics),
            constraint=_f64_copy(constraint),
            constraint_input=str(getattr(constraint, "input", "state")),
        )

    @classmethod
    def from_networks(cls, policy: nn.Sequential, dynamics_residual: nn.Sequential, constraint: nn.Sequential, *,
                      action_low: Tensor | list[float], action_high: Tensor | list[float],
                      obs_mean: Tensor | list[float] | None = None, obs_std: Tensor | list[float] | None = None,
                      obs_clip: float = math.inf, constraint_input: str = "state") -> ClosedLoop:
        """Build the loop from plain torch networks (no files, no project classes).

        Args:
            policy: π's mean on normalised observations ``(o − obs_mean) / obs_std``: an ``nn.Sequential`` of
                ``Linear`` / ``Tanh`` / ``ReLU`` layers, ``n`` inputs, ``m`` outputs.
            dynamics_residual: R of f̂(s, a) = s + R([s, a]) (the residual form: learn ``s' − s``), the same
                layer kinds, ``n + m`` inputs, ``n`` outputs, on raw states and actions.
            constraint: ψ on raw inputs, the same layer kinds ending in ``Sigmoid`` (so ψ ∈ (0, 1)), 1 output;
                ``n`` inputs (s_{t+1}), ``n + m`` ((s_t, a_t)) or ``2n`` ((s_t, s_{t+1})) as ``constraint_input`` says.
            action_low: The action box's lower corner (length m); the deployed action is clamped to the box.
            action_high: Its upper corner.
            obs_mean: The policy's observation normalisation μ (default 0).
            obs_std: σ (default 1, every entry > 0).
            obs_clip: Clip c of the normalised observation (default: none).
            constraint_input: What ψ reads of a transition (``"state"``, ``"state_action"``, ``"transition"``).

        Raises:
            TypeError: if a network has a layer other than Linear / Tanh / ReLU (and ψ's final Sigmoid).
            ValueError: if the sizes do not fit together, or σ, the box or the clip are invalid.
        """
        nets = {"policy": policy, "dynamics_residual": dynamics_residual, "constraint": constraint}
        for name, net in nets.items():
            if not isinstance(net, nn.Sequential) or not any(isinstance(l, nn.Linear) for l in net):
                raise TypeError(f"{name} must be an nn.Sequential of Linear/Tanh/ReLU layers, got {type(net).__name__}")
            allowed = (nn.Linear, nn.Tanh, nn.ReLU, nn.Sigmoid) if name == "constraint" else (nn.Linear, nn.Tanh,
                                                                                                nn.ReLU)
            bad = [type(l).__name__ for l in net if not isinstance(l, allowed)]
            if bad or (name == "constraint" and not isinstance(net[-1], nn.Sigmoid)):
                raise TypeError(f"{name} has layers {bad or 'without a final Sigmoid'}; use Linear, Tanh and ReLU"
                                f"{', ending in Sigmoid' if name == 'constraint' else ''} (fold normalisations "
                                "into the Linear layers)")
        linears = {k: [l for l in v if isinstance(l, nn.Linear)] for k, v in nets.items()}
        n, m = linears["policy"][0].in_features, linears["policy"][-1].out_features
        want = {"dynamics_residual": (n + m, n), "constraint": (input_size(constraint_input, n, m), 1)}
        for name, (i, o) in want.items():
            got = (linears[name][0].in_features, linears[name][-1].out_features)
            if got != (i, o):
                raise ValueError(f"{name} maps {got[0]} -> {got[1]} features; with an n = {n} state and m = {m} "
                                 f"action it must map {i} -> {o}")

        def vec(x: Tensor | list[float] | None, default: float, size: int, what: str) -> Tensor:
            v = torch.full((size,), default, dtype=torch.float64) if x is None else \
                torch.as_tensor(x, dtype=torch.float64).detach().clone().reshape(-1)
            if v.shape != (size,) or not torch.isfinite(v).all():
                raise ValueError(f"{what} must be {size} finite numbers, got {tuple(v.shape)}")
            return v

        mean, std = vec(obs_mean, 0.0, n, "obs_mean"), vec(obs_std, 1.0, n, "obs_std")
        low, high = vec(action_low, 0.0, m, "action_low"), vec(action_high, 0.0, m, "action_high")
        if (std <= 0).any():
            raise ValueError("obs_std must be > 0 in every entry")
        if (low > high).any():
            raise ValueError("action_low must be <= action_high in every entry")
        if not obs_clip > 0:
            raise ValueError(f"obs_clip must be > 0 (inf for none), got {obs_clip}")

        def f64(net: nn.Sequential) -> nn.Sequential:
            out = _deepcopy_f64(net)
            for p in out.parameters():
                p.requires_grad_(False)
            return out.eval()

        return cls(obs_mean=mean, obs_std=std, obs_clip=float(obs_clip), policy_net=f64(policy), action_low=low,
                   action_high=high, dynamics_residual=f64(dynamics_residual), constraint=f64(constraint),
                   constraint_input=constraint_input)

    def to(self, device: torch.device | str) -> ClosedLoop:
        """A copy of the loop with every tensor and network on ``device`` (still float64; the networks are
        copied, so this loop's stay where they are)."""
        dev = torch.device(device)
        return dataclasses.replace(
            self, obs_mean=self.obs_mean.to(dev), obs_std=self.obs_std.to(dev), action_low=self.action_low.to(dev),
            action_high=self.action_high.to(dev), policy_net=copy.deepcopy(self.policy_net).to(dev),
            dynamics_residual=copy.deepcopy(self.dynamics_residual).to(dev),
            constraint=copy.deepcopy(self.constraint).to(dev))

    @property
    def state_dim(self) -> int:
        """n."""
        return int(self.obs_mean.shape[0])

    @property
    def action_dim(self) -> int:
        """m."""
        return int(self.action_low.shape[0])

    # -- the loop's pieces ---------------------------------------------------------------------------------
    def mean_action(self, obs: Tensor) -> Tensor:
        """π(o) before the action clamp (what gradient-based attacks differentiate, as in :mod:`attacks`)."""
        z = (obs - self.obs_mean) / self.obs_std
        if not math.isinf(self.obs_clip):
            z = z.clamp(-self.obs_clip, self.obs_clip)
        return self.policy_net(z)

    def action(self, obs: Tensor) -> Tensor:
        """clamp(π(o)): the deployed action for raw observations ``(B, n)``."""
        return torch.maximum(torch.minimum(self.mean_action(obs), self.action_high), self.action_low)

    def step(self, state: Tensor, action: Tensor) -> Tensor:
        """f̂(s, a) = s + R([s, a])."""
        return state + self.dynamics_residual(torch.cat([state, action], dim=-1))

    @property
    def psi(self) -> nn.Module:
        """ψ as the attacks take it: a module of ψ's input vector, ``(B,)``, whose ``input`` says what it reads
        (:func:`icrl.rl.transition.transition_cost`)."""
        return _Psi(self.constraint, self.constraint_input)

    def cost(self, state: Tensor, action: Tensor | None, next_state: Tensor) -> Tensor:
        """ψ's cost of transitions (s_t, a_t, s_{t+1}) per row, shape ``(B,)``."""
        return transition_cost(self.psi, state, action, next_state)

    def rollout(self, s0: Tensor, deltas: Tensor | None = None, disturbances: Tensor | None = None,
                horizon: int | None = None) -> tuple[Tensor, Tensor]:
        """Unroll the loop; differentiable in ``deltas`` and ``disturbances``.

        Args:
            s0: initial states ``(B, n)``.
            deltas: observation perturbations ``(B, T, n)`` (``None``: zero).
            disturbances: model-error disturbances w_t ``(B, T, n)`` (``None``: zero).
            horizon: T when both ``deltas`` and ``disturbances`` are ``None``.

        Returns:
            ``(states, costs)``: s_1..s_T of shape ``(B, T, n)`` and the T transitions' costs ψ(x_0)..ψ(x_{T−1})
            of shape ``(B, T)``.

        Raises:
            ValueError: if no horizon can be inferred, or the shapes disagree.
        """
        s = torch.as_tensor(s0, dtype=torch.float64)
        if s.ndim != 2 or s.shape[1] != self.state_dim:
            raise ValueError(f"s0 must have shape (B, {self.state_dim}), got {tuple(s.shape)}")
        given = deltas if deltas is not None else disturbances
        T = int(given.shape[1]) if given is not None else horizon
        if T is None or T < 1:
            raise ValueError("pass deltas, disturbances or a horizon >= 1")
        for name, x in (("deltas", deltas), ("disturbances", disturbances)):
            if x is not None and tuple(x.shape) != (s.shape[0], T, self.state_dim):
                raise ValueError(f"{name} must have shape {(s.shape[0], T, self.state_dim)}, got {tuple(x.shape)}")
        states, costs = [], []
        for t in range(T):
            obs = s if deltas is None else s + deltas[:, t]
            a = self.action(obs)
            s_next = self.step(s, a)
            if disturbances is not None:
                s_next = s_next + disturbances[:, t]
            costs.append(self.cost(s, a, s_next))
            s = s_next
            states.append(s)
        return torch.stack(states, 1), torch.stack(costs, 1)

    def nominal(self, s0: Tensor, horizon: int) -> tuple[Tensor, Tensor]:
        """The clean rollout (δ = 0, w = 0): ``(states, costs)`` as in :meth:`rollout`."""
        with torch.no_grad():
            return self.rollout(s0, horizon=horizon)

    def rise(self, s0: Tensor, deltas: Tensor, disturbances: Tensor | None = None) -> Tensor:
        """R(δ) = Σ_t ψ(x_t) − ψ(x_t^nom) per initial state, shape ``(B,)`` (differentiable in δ)."""
        _, nominal = self.nominal(s0, int(deltas.shape[1]))
        _, costs = self.rollout(s0, deltas, disturbances)
        return (costs - nominal).sum(1)

    def cost_sup(self) -> float:
        """sup_s ψ(s) ≤ 1: σ(Σ_j |w_j| + b) of ψ's output layer when the layer before it is bounded in [−1, 1]
        (tanh), since σ is increasing; 1 otherwise (e.g. after a ReLU)."""
        layers = list(self.constraint)
        if len(layers) >= 3 and isinstance(layers[-1], nn.Sigmoid) and isinstance(layers[-2], nn.Linear) \
                and isinstance(layers[-3], nn.Tanh):
            w, b = layers[-2].weight.detach(), layers[-2].bias.detach()
            return float(torch.sigmoid((w.abs().sum(1) + b).max()))
        return 1.0

    def trivial_cap(self, s0: Tensor, horizon: int) -> Tensor:
        """Σ_t (sup ψ − ψ(s_t^nom)): the largest rise any perturbation could cause; shape ``(B,)``."""
        _, nominal = self.nominal(s0, horizon)
        return (self.cost_sup() - nominal).sum(1)

