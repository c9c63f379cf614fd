"""The learned constraint ψ and its update by follow-the-regularised-leader (the paper's eq. 3).

ψ is an MLP with a sigmoid output, ψ(x) ∈ (0, 1), of one of three inputs x of a transition (s_t, a_t, s_{t+1})
(:data:`icrl.rl.transition.PSI_INPUTS`, built by :func:`icrl.rl.transition.constraint_input`, the one home of
that choice): ``"state"``, x = s_{t+1}, the state reached (the environments' costs are functions of it, the
default); ``"state_action"``, x = (s_t, a_t), the paper's ψ(s, a); ``"transition"``, x = (s_t, s_{t+1}), which
can express a cost of a displacement (Ant-Velocity's).  :func:`icrl.rl.transition.transition_cost` scores a
transition with any ψ.
Its input normalisation is stored in the module, so ψ is a function of raw observations and actions.

ψ may read only some observation coordinates (``features``): the attacker's prior on which quantities the
constraint concerns (the torso's velocity, the ball's position …), as Kim et al.'s code feeds its constraint
network a designated ``constraint_input``.  Without that prior (``features=None``) ψ sees the whole
observation; on the Ant envs it then learns "not the expert's gait" instead of the constraint (measured in
``certify icrl-report``; see the README).
:meth:`ConstraintNet.as_sequential` returns ψ itself as ``Linear/Tanh …, Linear, Sigmoid`` with the
normalisation folded into the first layer; the Lipschitz code treats the trailing sigmoid as an output
activation of slope ≤ 1/4.

The update (Kim et al. 2023/24, the paper's eq. 3):

    ψ ← argmax_ψ  Σ_j [ E_{π_Lj}[ψ] − E_{π_E}[ψ] ] − λ ‖θ‖²,

over *all* past learners j (follow-the-regularised-leader), with expectations taken as per-step means over
each learner's stored states and the expert demonstrations.  It is solved approximately by Adam ascent for a
fixed number of epochs, warm-started from the current ψ.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from icrl.rl.policy import build_mlp, robust_std
from icrl.rl.transition import check_input, input_size

__all__ = ["ConstraintNet", "check_features", "input_features",
           "ConstraintUpdateConfig", "LearnerBuffer", "update_constraint", "separation"]

def input_features(kind: str, state_features: tuple[int, ...] | None, obs_dim: int,
                   act_dim: int) -> tuple[int, ...] | None:
    """The indices of ψ's input vector that ψ reads, from the state coordinates it reads (``None``: all).

    ``"state"``: the state features; ``"state_action"``: those of s_t and every action coordinate;
    ``"transition"``: those of s_t and of s_{t+1}.
    """
    check_input(kind)
    if state_features is None:
        return None
    feats = tuple(check_features(state_features, obs_dim) or ())
    if kind == "state":
        return feats
    if kind == "state_action":
        return feats + tuple(range(obs_dim, obs_dim + act_dim))
    return feats + tuple(obs_dim + i for i in feats)


def check_features(features: tuple[int, ...] | None, obs_dim: int) -> tuple[int, ...] | None:
    """The sorted feature indices ψ reads, validated against ``obs_dim`` (``None``: the whole observation).

    Raises:
        ValueError: If an index is outside ``[0, obs_dim)`` or repeated, or none is given.
    """
    if features is None:
        return None
    features = tuple(int(i) for i in features)
    if not features or len(set(features)) != len(features) or not all(0 <= i < obs_dim for i in features):
        raise ValueError(f"features must be distinct indices in [0, {obs_dim}), got {list(features)}; "
                         "pass None to let ψ read the whole observation")
    return tuple(sorted(features))


class ConstraintNet(nn.Module):
    """ψ(x) = sigmoid(R((x − μ)/σ)) on raw inputs x (:func:`icrl.rl.transition.constraint_input`: s_{t+1}, [s_t, a_t] or [s_t, s_{t+1}]).

    Args:
        obs_dim: Observation size n.
        hidden: Hidden sizes of R.
        features: Indices of the input vector's coordinates ψ reads (sorted, distinct); ``None`` for all
            (:func:`input_features` builds them from state coordinates).
        input: What ψ reads of a transition, one of :data:`icrl.rl.transition.PSI_INPUTS`.
        act_dim: Action size m (needed for ``"state_action"``).

    Raises:
        ValueError: If a feature index is outside the input vector or repeated, or ``input`` is unknown.
    """

    def __init__(self, obs_dim: int, hidden: tuple[int, ...] = (64, 64),
                 features: tuple[int, ...] | None = None, input: str = "state", act_dim: int = 0) -> None:
        super().__init__()
        self.obs_dim, self.hidden = int(obs_dim), tuple(int(h) for h in hidden)
        self.input, self.act_dim = check_input(input), int(act_dim)
        if self.input == "state_action" and self.act_dim < 1:
            raise ValueError("a state_action ψ needs act_dim >= 1, the action size")
        self.in_dim = input_size(self.input, self.obs_dim, self.act_dim)
        self.features = check_features(features, self.in_dim)
        n_in = self.in_dim if self.features is None else len(self.features)
        self.net = build_mlp(n_in, 1, self.hidden, "tanh", out_gain=1.0)
        self.register_buffer("mean", torch.zeros(n_in))
        self.register_buffer("std", torch.ones(n_in))

    def architecture(self) -> dict[str, Any]:
        arch = {"kind": "constraint", "obs_dim": self.obs_dim, "hidden": list(self.hidden),
                "features": None if self.features is None else list(self.features)}
        if self.input != "state":  # a state ψ's card stays as it was before ψ had other inputs
            arch.update(input=self.input, act_dim=self.act_dim)
        return arch

    @classmethod
    def from_architecture(cls, arch: dict[str, Any]) -> ConstraintNet:
        feats = arch.get("features")
        return cls(int(arch["obs_dim"]), tuple(arch["hidden"]), None if feats is None else tuple(feats),
                   input=str(arch.get("input", "state")), act_dim=int(arch.get("act_dim", 0)))

    def _select(self, obs: Tensor | np.ndarray) -> Tensor | np.ndarray:
        return obs if self.features is None else obs[..., list(self.features)]

    def set_normalization(self, states: np.ndarray) -> None:
        """Set the input normalisation from input vectors (constant coordinates centred, not scaled:
        :func:`robust_std`)."""
        states = self._select(np.asarray(states))
        self.mean.copy_(torch.as_tensor(states.mean(0), dtype=self.mean.dtype))
        self.std.copy_(torch.as_tensor(robust_std(states.std(0)), dtype=self.std.dtype))

    def logits(self, obs: Tensor) -> Tensor:
        return self.net((self._select(obs) - self.mean) / self.std).squeeze(-1)

    def forward(self, obs: Tensor) -> Tensor:
        """ψ(x) ∈ (0, 1) per row of input vectors, shape ``(B,)``."""
        return torch.sigmoid(self.logits(obs))

    def as_sequential(self, dtype: torch.dtype = torch.float64) -> nn.Sequential:
        """ψ as ``Linear/Tanh …, Linear, Sigmoid`` on the whole input vector (a copy; output ``(B, 1)``).

        The normalisation is folded into the first layer, and so is the feature selection: the columns of
        unread coordinates are zero, which leaves every norm of that layer unchanged.
        """
        layers: list[nn.Module] = []
        first = True
        with torch.no_grad():
            for layer in self.net:
                if not isinstance(layer, nn.Linear):
                    layers.append(type(layer)())
                    continue
                w = layer.weight.detach().double().clone()
                b = layer.bias.detach().double().clone()
                if first:
                    b = b - w @ (self.mean.double() / self.std.double())
                    w_sel = w / self.std.double()
                    w = torch.zeros(w.shape[0], self.in_dim, dtype=torch.float64)
                    w[:, list(range(self.in_dim)) if self.features is None else list(self.features)] = w_sel
                    first = False
                lin = nn.Linear(w.shape[1], w.shape[0], dtype=dtype)
                lin.weight.copy_(w.to(dtype))
                lin.bias.copy_(b.to(dtype))
                layers.append(lin)
        return nn.Sequential(*layers, nn.Sigmoid())


@dataclasses.dataclass(frozen=True)
class ConstraintUpdateConfig:
    """The inner loop of ICRL.

    Attributes:
        epochs: Passes over the newest learner's states per update (the paper's inner epochs: 10, or 50 on
            Ant-Position).
        batch_size: States per minibatch from each side.
        lr: Adam learning rate.
        l2: λ of the L2 regulariser R(ψ).
        reg: What the L2 norm is taken of: ``"weights"``, R = λ‖θ‖² (weight decay), or ``"logits"``,
            R = λ·mean over the minibatch's states of ψ's pre-sigmoid output² -- it bounds the logits, so ψ
            stays graded (does not saturate to 0/1), and unlike weight decay it has no collapse to the
            constant ψ = ½ (where weight decay's gradient and the objective's both vanish).
        grad_penalty: μ of a smoothness penalty μ · mean over the minibatch's states of ‖∇_s logit ψ(s)‖₂²,
            the gradient taken in raw observation units (the ℓ2 geometry of the attacker's ε-ball; through the
            stored normalisation).  It asks ψ to change only as fast as separating the data needs, so ψ
            extrapolates smoothly off the narrow expert/learner manifold instead of as an arbitrary
            discriminator, and it bounds ψ's local slope, which enters every certified bound through L_ψ.
            0 disables it.
    """

    epochs: int = 10
    batch_size: int = 512
    lr: float = 1e-3
    l2: float = 1e-3
    reg: str = "weights"
    grad_penalty: float = 0.0

    def __post_init__(self) -> None:
        if int(self.epochs) < 1 or int(self.batch_size) < 1:
            raise ValueError("epochs and batch_size must be >= 1")
        if not (math.isfinite(self.grad_penalty) and self.grad_penalty >= 0):
            raise ValueError(f"grad_penalty must be a finite number >= 0, got {self.grad_penalty}")
        if not self.lr > 0 or self.l2 < 0:
            raise ValueError(f"need lr > 0 and l2 >= 0, got lr={self.lr}, l2={self.l2}")
        if self.reg not in ("weights", "logits"):
            raise ValueError(f"reg must be 'weights' or 'logits', got {self.reg!r}")


class LearnerBuffer:
    """ψ's inputs (:func:`icrl.rl.transition.constraint_input`) along every past learner π_L1 … π_Lk (FTRL keeps them all)."""

    def __init__(self) -> None:
        self._states: list[np.ndarray] = []

    def add(self, states: np.ndarray) -> None:
        """Store learner j's ψ inputs (a ``(N_j, d)`` array: its next states for a state ψ)."""
        if states.ndim != 2 or len(states) == 0:
            raise ValueError(f"learner states must be a non-empty (N, n) array, got shape {states.shape}")
        self._states.append(np.asarray(states, dtype=np.float32))

    def __len__(self) -> int:
        return len(self._states)

    def learners(self) -> list[np.ndarray]:
        """Each past learner's states, oldest first."""
        return list(self._states)


def separation(psi: ConstraintNet, learner_states: list[np.ndarray], expert_states: np.ndarray) -> float:
    """The FTRL objective without the regulariser: Σ_j (E_{π_Lj}[ψ] − E_{π_E}[ψ]), per-step means."""
    with torch.no_grad():
        expert = float(psi(torch.as_tensor(expert_states, dtype=torch.float32)).mean())
        return float(sum(float(psi(torch.as_tensor(s, dtype=torch.float32)).mean()) - expert for s in learner_states))


def update_constraint(
    psi: ConstraintNet,
    buffer: LearnerBuffer,
    expert_states: np.ndarray,
    config: ConstraintUpdateConfig,
    rng: np.random.Generator,
) -> dict[str, float]:
    """One FTRL step: ascend Σ_j (E_{π_Lj}[ψ] − E_{π_E}[ψ]) − λ‖θ‖² over all stored learners (eq. 3).

    Each minibatch draws ``batch_size`` expert states and ``batch_size`` states from every past learner; the
    learners' terms are averaged (the sum over j scaled by 1/k, which changes the step size only).  With
    ``config.grad_penalty`` > 0 the smoothness penalty is added (on the expert's and the newest learner's
    minibatch states).

    Returns:
        The separation before and after the update.
    """
    if len(buffer) == 0:
        raise ValueError("no learner data yet: add the current learner's states before updating ψ")
    learners = buffer.learners()
    before = separation(psi, learners, expert_states)
    opt = torch.optim.Adam(psi.net.parameters(), lr=config.lr)
    expert_t = torch.as_tensor(expert_states, dtype=torch.float32)
    learner_t = [torch.as_tensor(s) for s in learners]
    # An epoch is one pass over the newest learner's states (not over the expert's, which can be many times
    # larger): with 100 demonstration episodes a pass over the expert data is ~2000 steps, enough for ψ to
    # saturate into a 0/1 discriminator of "not exactly the expert" instead of learning the constraint.
    steps = max(1, math.ceil(len(learners[-1]) / config.batch_size))
    psi.train()
    for _ in range(config.epochs):
        for _ in range(steps):
            e_idx = torch.as_tensor(rng.integers(0, len(expert_t), config.batch_size))
            x_learners = [s[torch.as_tensor(rng.integers(0, len(s), config.batch_size))] for s in learner_t]
            x_expert = expert_t[e_idx]
            if config.grad_penalty > 0:
                x_expert = x_expert.clone().requires_grad_(True)
                x_learners[-1] = x_learners[-1].clone().requires_grad_(True)
            z_learners = [psi.logits(x) for x in x_learners]
            z_expert = psi.logits(x_expert)
            gain = torch.stack([torch.sigmoid(z).mean() for z in z_learners]).mean()
            objective = gain - torch.sigmoid(z_expert).mean()
            if config.reg == "weights":
                reg = sum((p**2).sum() for p in psi.net.parameters())
            else:
                reg = 0.5 * (torch.stack([(z**2).mean() for z in z_learners]).mean() + (z_expert**2).mean())
            loss = -objective + config.l2 * reg
            if config.grad_penalty > 0:
                grads = torch.autograd.grad(z_expert.sum() + z_learners[-1].sum(), [x_expert, x_learners[-1]],
                                            create_graph=True)
                loss = loss + config.grad_penalty * 0.5 * sum(g.square().sum(-1).mean() for g in grads)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
    psi.eval()
    return {"separation_before": before, "separation_after": separation(psi, learners, expert_states)}
