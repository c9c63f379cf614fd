"""Gaussian MLP policy and value critics whose observation normalisation is part of the network.

The policy is the usual PPO actor (Schulman et al. 2017, "Proximal Policy Optimization Algorithms"; the
continuous-action layout of CleanRL's ``ppo_continuous_action``): an MLP gives the action mean, the standard
deviation is a state-independent learned vector. What differs from a training-script policy is that the
running observation statistics (μ, σ) are stored as buffers *inside* the module and applied in
:meth:`GaussianPolicy.forward`, so that a saved policy is a function of the **raw** observation — which is
what an observation-perturbation attack perturbs (‖δ‖∞ ≤ ε in raw units) and what the Lipschitz analysis
must bound.

Deployed deterministic policy::

    π(o) = clip(S(MLP(clip((o − μ)/σ, −c, c))), a_low, a_high)

where the output map S is the identity (the policies this project trains) or, with ``squash="tanh"`` (imported
SAC/TD3 actors, :mod:`certify.app.policy_import`), ``S(u) = m + h ⊙ tanh(u)`` with ``m = (a_high + a_low)/2``,
``h = (a_high − a_low)/2``: the action box's centre and half-width, so S maps onto the open action box.  S is
part of :attr:`GaussianPolicy.mean_net` (a ``Tanh`` and a fixed diagonal ``Linear``), so every consumer of the
mean network (the Lipschitz bounds, the closed-loop propagation) sees it as two more ordinary layers; ``tanh``
is 1-Lipschitz and the diagonal layer has norm max h, so no bound needs to treat it specially.

:meth:`GaussianPolicy.as_sequential` returns the same map without the two clips as a plain
``nn.Sequential`` of ``Linear``/``Tanh`` (or ``ReLU``) layers, the normalisation folded into the first
``Linear``: ``W₁((o − μ)/σ) + b₁ = (W₁ diag(1/σ)) o + (b₁ − W₁ (μ/σ))``.

The critics :class:`ValueNet` (one for reward, V_r, one for cost, V_c) carry their own copy of the same
normalisation, so each saved network is self-contained.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import nn

__all__ = ["ACTIVATIONS", "SQUASHES", "ADVERSARY_FORMS", "ObsNormalizer", "GaussianPolicy", "AdversaryPolicy", "ValueNet",
           "RunningMeanStd", "build_mlp"]

#: Hidden-layer activations the networks (and the Lipschitz code) support.
ACTIVATIONS: dict[str, type[nn.Module]] = {"tanh": nn.Tanh, "relu": nn.ReLU}

#: Output maps of :class:`GaussianPolicy`: ``"none"`` (the identity) or ``"tanh"`` (onto the action box).
SQUASHES = ("none", "tanh")

_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


def _check_activation(activation: str) -> type[nn.Module]:
    if activation not in ACTIVATIONS:
        raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}, got {activation!r}")
    return ACTIVATIONS[activation]


def _check_hidden(hidden: Sequence[int]) -> tuple[int, ...]:
    hidden = tuple(int(h) for h in hidden)
    if not hidden or any(h < 1 for h in hidden):
        raise ValueError(f"hidden sizes must be a non-empty list of positive ints, got {list(hidden)}")
    return hidden


def build_mlp(
    in_dim: int, out_dim: int, hidden: Sequence[int], activation: str = "tanh", out_gain: float = 1.0
) -> nn.Sequential:
    """An MLP ``Linear, act, Linear, act, …, Linear`` with orthogonal initialisation.

    Hidden layers use gain √2 and zero bias, the output layer ``out_gain`` (the PPO implementation details of
    Engstrom et al. 2020 / Huang et al. 2022: 0.01 for the policy mean, 1 for critics).

    Args:
        in_dim: Input size.
        out_dim: Output size.
        hidden: Hidden layer sizes.
        activation: ``"tanh"`` or ``"relu"``.
        out_gain: Orthogonal-init gain of the output layer.
    """
    act = _check_activation(activation)
    sizes = [int(in_dim), *_check_hidden(hidden)]
    layers: list[nn.Module] = []
    for a, b in zip(sizes[:-1], sizes[1:]):
        lin = nn.Linear(a, b)
        nn.init.orthogonal_(lin.weight, gain=math.sqrt(2.0))
        nn.init.zeros_(lin.bias)
        layers += [lin, act()]
    out = nn.Linear(sizes[-1], int(out_dim))
    nn.init.orthogonal_(out.weight, gain=out_gain)
    nn.init.zeros_(out.bias)
    layers.append(out)
    return nn.Sequential(*layers)


#: Input coordinates whose standard deviation is below this are treated as constant (see :func:`robust_std`).
CONSTANT_STD = 1e-3


def robust_std(std: np.ndarray | torch.Tensor, floor: float = CONSTANT_STD) -> np.ndarray:
    """The per-coordinate scale of an input normalisation: ``std``, but 1 where ``std < floor``.

    A coordinate that (almost) never varies in the data would otherwise be divided by a tiny number, so the
    network would be extremely sensitive to it: any observation noise, and any ℓ∞ attacker, moves it by
    thousands of standard deviations, and every Lipschitz certificate becomes vacuous.  Such a coordinate is
    centred but not scaled.  This is the one rule used by every network of the project that normalises its
    inputs (policies, critics, ψ, f̂).
    """
    arr = np.asarray(std.detach().cpu().numpy() if isinstance(std, torch.Tensor) else std, dtype=np.float64)
    return np.where(arr < floor, 1.0, arr)


class ObsNormalizer(nn.Module):
    """``o ↦ clip((o − μ)/σ, −c, c)`` with μ, σ stored as buffers (saved with the network).

    Args:
        obs_dim: Observation size.
        clip: The clip value c (``inf`` for none).
    """

    def __init__(self, obs_dim: int, clip: float = 10.0) -> None:
        super().__init__()
        if not clip > 0:
            raise ValueError(f"obs clip must be > 0 (or inf), got {clip}")
        self.clip = float(clip)
        self.register_buffer("mean", torch.zeros(obs_dim))
        self.register_buffer("std", torch.ones(obs_dim))

    def set(self, mean: np.ndarray | torch.Tensor, std: np.ndarray | torch.Tensor) -> None:
        """Overwrite μ and σ (σ must be > 0)."""
        mean_t = torch.as_tensor(np.asarray(mean), dtype=self.mean.dtype).reshape(self.mean.shape)
        std_t = torch.as_tensor(np.asarray(std), dtype=self.std.dtype).reshape(self.std.shape)
        if not bool(torch.all(std_t > 0)):
            raise ValueError("observation std must be > 0 everywhere")
        self.mean.copy_(mean_t)
        self.std.copy_(std_t)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        z = (obs - self.mean) / self.std
        return z if math.isinf(self.clip) else z.clamp(-self.clip, self.clip)


class GaussianPolicy(nn.Module):
    """Diagonal-Gaussian MLP policy over raw observations (observation normalisation folded in).

    Args:
        obs_dim: Observation size.
        act_dim: Action size.
        hidden: Hidden layer sizes (default 2 × 64).
        activation: ``"tanh"`` (default) or ``"relu"``.
        obs_clip: Clip of the normalised observation.
        action_low: Lower action bounds used by :meth:`act`/:meth:`forward` (default −inf).
        action_high: Upper action bounds (default +inf).
        init_log_std: Initial value of the state-independent log standard deviation.
        squash: Output map of the mean: ``"none"`` (default) or ``"tanh"``, ``m + h ⊙ tanh(u)`` onto the action
            box (then both bounds must be finite; see the module docstring).  The squash layers are fixed by
            the bounds and not trained (``requires_grad`` off).
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden: Sequence[int] = (64, 64),
        activation: str = "tanh",
        obs_clip: float = 10.0,
        action_low: Sequence[float] | np.ndarray | None = None,
        action_high: Sequence[float] | np.ndarray | None = None,
        init_log_std: float = 0.0,
        squash: str = "none",
    ) -> None:
        super().__init__()
        if squash not in SQUASHES:
            raise ValueError(f"squash must be one of {list(SQUASHES)}, got {squash!r}")
        if obs_dim < 1 or act_dim < 1:
            raise ValueError(f"obs_dim and act_dim must be >= 1, got {obs_dim}, {act_dim}")
        self.obs_dim, self.act_dim = int(obs_dim), int(act_dim)
        self.hidden = _check_hidden(hidden)
        self.activation = activation
        self.obs_norm = ObsNormalizer(self.obs_dim, obs_clip)
        self.mean_net = build_mlp(self.obs_dim, self.act_dim, self.hidden, activation, out_gain=0.01)
        self.log_std = nn.Parameter(torch.full((self.act_dim,), float(init_log_std)))
        low = np.full(self.act_dim, -np.inf) if action_low is None else np.asarray(action_low, dtype=np.float64)
        high = np.full(self.act_dim, np.inf) if action_high is None else np.asarray(action_high, dtype=np.float64)
        if low.shape != (self.act_dim,) or high.shape != (self.act_dim,) or np.any(low > high):
            raise ValueError(f"action bounds must be two vectors of length {self.act_dim} with low <= high")
        self.register_buffer("action_low", torch.as_tensor(low, dtype=torch.float32))
        self.register_buffer("action_high", torch.as_tensor(high, dtype=torch.float32))
        self.squash = squash
        if squash == "tanh":
            if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
                raise ValueError("squash='tanh' maps onto the action box, so both action bounds must be finite; "
                                 "pass action_low and action_high")
            scale = nn.Linear(self.act_dim, self.act_dim)
            with torch.no_grad():
                scale.weight.copy_(torch.diag(torch.as_tensor((high - low) / 2.0)))
                scale.bias.copy_(torch.as_tensor((high + low) / 2.0))
            scale.requires_grad_(False)
            self.mean_net.append(nn.Tanh())
            self.mean_net.append(scale)

    # -- description -------------------------------------------------------------------------------------------
    def architecture(self) -> dict[str, Any]:
        """The constructor arguments that fix the tensor layout, as JSON (stored in the artifact card).

        A squashed policy adds ``squash`` and its action bounds (which fix the squash layer); an unsquashed
        one's description is unchanged from before squashing existed, so every earlier card still reads.
        """
        arch: dict[str, Any] = {
            "class": "GaussianPolicy",
            "obs_dim": self.obs_dim,
            "act_dim": self.act_dim,
            "hidden": list(self.hidden),
            "activation": self.activation,
            "obs_clip": self.obs_norm.clip,
        }
        if self.squash != "none":
            arch.update(squash=self.squash, action_low=self.action_low.tolist(), action_high=self.action_high.tolist())
        return arch

    @classmethod
    def from_architecture(cls, arch: dict[str, Any]) -> GaussianPolicy:
        """Build an (untrained) policy with the layout described by :meth:`architecture`."""
        if arch.get("class") != "GaussianPolicy":
            raise ValueError(f"architecture is for {arch.get('class')!r}, not GaussianPolicy")
        squash = str(arch.get("squash", "none"))
        bounds = {"action_low": arch["action_low"], "action_high": arch["action_high"]} if squash != "none" else {}
        return cls(
            obs_dim=int(arch["obs_dim"]),
            act_dim=int(arch["act_dim"]),
            hidden=arch["hidden"],
            activation=str(arch["activation"]),
            obs_clip=float(arch["obs_clip"]),
            squash=squash,
            **bounds,
        )

    # -- the maps ----------------------------------------------------------------------------------------------
    def set_obs_normalization(self, mean: np.ndarray | torch.Tensor, std: np.ndarray | torch.Tensor) -> None:
        """Set the folded-in observation statistics μ, σ."""
        self.obs_norm.set(mean, std)

    def mean_action(self, obs: torch.Tensor) -> torch.Tensor:
        """The Gaussian's mean for raw observations ``obs`` (…, obs_dim), before any action clipping.

        With ``squash="tanh"`` the mean is already squashed onto the action box (the clip is then a no-op).
        """
        return self.mean_net(self.obs_norm(obs))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """The deployed deterministic action: the mean clipped to the action bounds (differentiable a.e.)."""
        return torch.clamp(self.mean_action(obs), self.action_low, self.action_high)

    @property
    def std(self) -> torch.Tensor:
        """The state-independent standard deviation exp(log σ)."""
        return self.log_std.exp()

    def log_prob_entropy(self, obs: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Log-density of (unclipped) ``actions`` under π(·|obs), summed over action dims, and the entropy."""
        mean = self.mean_action(obs)
        z = (actions - mean) / self.std
        log_prob = (-0.5 * z.square() - self.log_std - _LOG_SQRT_2PI).sum(-1)
        entropy = (0.5 + _LOG_SQRT_2PI + self.log_std).sum().expand(log_prob.shape)
        return log_prob, entropy

    def act(
        self,
        obs: np.ndarray | torch.Tensor,
        deterministic: bool = True,
        generator: torch.Generator | None = None,
    ) -> np.ndarray:
        """Action(s) for raw observation(s), as numpy.

        Args:
            obs: One observation (obs_dim,) or a batch (B, obs_dim).
            deterministic: ``True``: the mean, clipped to the action bounds (the deployed policy).
                ``False``: a Gaussian sample (unclipped; the env clips, as during training).
            generator: Torch generator for the sample (global RNG if ``None``).
        """
        with torch.no_grad():
            obs_t = torch.as_tensor(obs, dtype=self.action_low.dtype)
            if deterministic:
                return self.forward(obs_t).numpy()
            mean = self.mean_action(obs_t)
            noise = torch.randn(mean.shape, generator=generator, dtype=mean.dtype)
            return (mean + self.std * noise).numpy()

    def as_sequential(self, dtype: torch.dtype | None = None) -> nn.Sequential:
        """The deterministic policy before the action clip, as a plain ``nn.Sequential`` (a copy).

        The normalisation is folded into the first ``Linear`` (W₁ ← W₁ diag(1/σ), b₁ ← b₁ − W₁ (μ/σ));
        the layers are otherwise copies of :attr:`mean_net` (for a squashed policy, ending in ``Tanh`` and the
        fixed diagonal ``Linear`` of the squash). Two clips of the deployed policy are left out:

        * the final action clip to ``[action_low, action_high]``;
        * the clip of the normalised observation to ``[−obs_clip, obs_clip]``, so the result equals
          :meth:`mean_action` exactly where every ``|(o − μ)/σ| ≤ obs_clip``.

        Both clips are 1-Lipschitz coordinate-wise maps whose Jacobians are 0/1 diagonal masks, so (in any ℓp
        norm) a Lipschitz constant of this ``nn.Sequential`` also bounds the deployed policy's.

        Args:
            dtype: dtype of the returned layers (e.g. ``torch.float64`` for the SDP code); default the
                policy's.
        """
        dtype = dtype or self.log_std.dtype
        layers: list[nn.Module] = []
        with torch.no_grad():
            for i, layer in enumerate(self.mean_net):
                if isinstance(layer, nn.Linear):
                    w = layer.weight.detach().to(torch.float64)
                    b = layer.bias.detach().to(torch.float64)
                    if i == 0:
                        mu = self.obs_norm.mean.to(torch.float64)
                        sigma = self.obs_norm.std.to(torch.float64)
                        b = b - w @ (mu / sigma)
                        w = w / sigma
                    lin = nn.Linear(layer.in_features, layer.out_features, dtype=dtype)
                    lin.weight.copy_(w.to(dtype))
                    lin.bias.copy_(b.to(dtype))
                    layers.append(lin)
                else:
                    layers.append(type(layer)())
        return nn.Sequential(*layers)


#: The two forms of a learned adversary's output (:class:`AdversaryPolicy`): the perturbation itself, or a
#: direction in the victim's action space that gradient steps on a policy realise (PA-AD).
ADVERSARY_FORMS = ("delta", "director")


class AdversaryPolicy(nn.Module):
    """The deterministic actor of a learned observation adversary, over raw observations and the budget.

    ``u(s, ε) = clip(MLP([clip((s − μ)/σ, −c, c), ε/ε_max]), −1, 1)`` ∈ [−1, 1]^k.  What ``u`` means is the
    adversary's ``form`` (:mod:`attacks.adversary` realises it as a perturbation):

    * ``"delta"`` (k = n, the "optimal adversary" of Zhang et al. 2021, ATLA): δ = ε·u;
    * ``"director"`` (k = m, PA-AD, Sun et al. 2022): u is a direction in the victim's action space, which
      ``director_steps`` sign-gradient steps of size ``director_kappa``·ε on a policy turn into δ.

    The budget is an input, so one network covers an env's whole ε grid; ε_max scales it into [0, 1].

    Args:
        obs_dim: Observation size n.
        out_dim: Output size k (n for ``"delta"``, the action size m for ``"director"``).
        form: ``"delta"`` or ``"director"``.
        eps_max: The largest budget trained for (> 0), the scale of the ε input.
        hidden: Hidden sizes of the MLP (tanh).
        obs_clip: Clip of the normalised observation.
        director_steps: Sign-gradient steps that realise a direction (``"director"`` only).
        director_kappa: Their step size as a fraction of ε.
    """

    def __init__(self, obs_dim: int, out_dim: int, form: str, eps_max: float, hidden: Sequence[int] = (64, 64),
                 obs_clip: float = 10.0, director_steps: int = 5, director_kappa: float = 0.4) -> None:
        super().__init__()
        if form not in ADVERSARY_FORMS:
            raise ValueError(f"the adversary's form must be one of {list(ADVERSARY_FORMS)}, got {form!r}")
        if obs_dim < 1 or out_dim < 1:
            raise ValueError(f"obs_dim and out_dim must be >= 1, got {obs_dim}, {out_dim}")
        if form == "delta" and out_dim != obs_dim:
            raise ValueError(f"a 'delta' adversary outputs one value per observation coordinate ({obs_dim}), "
                             f"got out_dim {out_dim}")
        if not (math.isfinite(eps_max) and eps_max > 0):
            raise ValueError(f"eps_max must be a finite budget > 0, got {eps_max}")
        if int(director_steps) < 1 or not (math.isfinite(director_kappa) and director_kappa > 0):
            raise ValueError(f"director_steps must be >= 1 and director_kappa > 0, got {director_steps}, "
                             f"{director_kappa}")
        self.obs_dim, self.out_dim, self.form = int(obs_dim), int(out_dim), form
        self.eps_max = float(eps_max)
        self.hidden = _check_hidden(hidden)
        self.director_steps, self.director_kappa = int(director_steps), float(director_kappa)
        self.obs_norm = ObsNormalizer(self.obs_dim, obs_clip)
        self.net = build_mlp(self.obs_dim + 1, self.out_dim, self.hidden, "tanh", out_gain=0.01)

    def architecture(self) -> dict[str, Any]:
        """The constructor arguments, as JSON (stored in the artifact card)."""
        return {"class": "AdversaryPolicy", "obs_dim": self.obs_dim, "out_dim": self.out_dim, "form": self.form,
                "eps_max": self.eps_max, "hidden": list(self.hidden), "obs_clip": self.obs_norm.clip,
                "director_steps": self.director_steps, "director_kappa": self.director_kappa}

    @classmethod
    def from_architecture(cls, arch: dict[str, Any]) -> AdversaryPolicy:
        """Build an (untrained) adversary with the layout described by :meth:`architecture`."""
        if arch.get("class") != "AdversaryPolicy":
            raise ValueError(f"architecture is for {arch.get('class')!r}, not AdversaryPolicy")
        return cls(int(arch["obs_dim"]), int(arch["out_dim"]), str(arch["form"]), float(arch["eps_max"]),
                   arch["hidden"], float(arch["obs_clip"]), int(arch["director_steps"]),
                   float(arch["director_kappa"]))

    def features(self, obs: torch.Tensor, eps: float) -> torch.Tensor:
        """The MLP's input ``[clip((s − μ)/σ, −c, c), ε/ε_max]`` for a batch ``(B, n)`` → ``(B, n + 1)``.

        The one home of the adversary's input: the training env (:class:`attacks.adversary.AdversaryEnv`)
        hands exactly this to the RL learner.
        """
        scaled = torch.full((*obs.shape[:-1], 1), float(eps) / self.eps_max, dtype=obs.dtype)
        return torch.cat([self.obs_norm(obs), scaled], dim=-1)

    def forward(self, obs: torch.Tensor, eps: float) -> torch.Tensor:
        """``u(s, ε)`` ∈ [−1, 1]^k for raw observations ``(B, n)``."""
        return torch.clamp(self.net(self.features(obs, eps)), -1.0, 1.0)


class ValueNet(nn.Module):
    """State-value critic V(o) over raw observations, normalisation folded in (used for V_r and V_c).

    Args:
        obs_dim: Observation size.
        hidden: Hidden layer sizes.
        activation: ``"tanh"`` or ``"relu"``.
        obs_clip: Clip of the normalised observation.
    """

    def __init__(
        self, obs_dim: int, hidden: Sequence[int] = (64, 64), activation: str = "tanh", obs_clip: float = 10.0
    ) -> None:
        super().__init__()
        self.obs_dim = int(obs_dim)
        self.hidden = _check_hidden(hidden)
        self.activation = activation
        self.obs_norm = ObsNormalizer(self.obs_dim, obs_clip)
        self.net = build_mlp(self.obs_dim, 1, self.hidden, activation, out_gain=1.0)

    def architecture(self) -> dict[str, Any]:
        """The constructor arguments that fix the tensor layout, as JSON."""
        return {
            "class": "ValueNet",
            "obs_dim": self.obs_dim,
            "hidden": list(self.hidden),
            "activation": self.activation,
            "obs_clip": self.obs_norm.clip,
        }

    @classmethod
    def from_architecture(cls, arch: dict[str, Any]) -> ValueNet:
        """Build an (untrained) critic with the layout described by :meth:`architecture`."""
        if arch.get("class") != "ValueNet":
            raise ValueError(f"architecture is for {arch.get('class')!r}, not ValueNet")
        return cls(int(arch["obs_dim"]), arch["hidden"], str(arch["activation"]), float(arch["obs_clip"]))

    def set_obs_normalization(self, mean: np.ndarray | torch.Tensor, std: np.ndarray | torch.Tensor) -> None:
        """Set the folded-in observation statistics μ, σ."""
        self.obs_norm.set(mean, std)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """V(o) for raw observations (…, obs_dim) → (…)."""
        return self.net(self.obs_norm(obs)).squeeze(-1)


class RunningMeanStd:
    """Running mean and variance of a stream of batches, in float64 (Chan et al. 1979 parallel update).

    The initial count is a tiny ``epsilon`` with mean 0 and variance 1, as in OpenAI baselines and gymnasium's
    ``NormalizeObservation``.

    Args:
        shape: Shape of one sample (``()`` for scalars).
        epsilon: Initial pseudo-count.
    """

    def __init__(self, shape: tuple[int, ...] = (), epsilon: float = 1e-4) -> None:
        self.mean = np.zeros(shape, dtype=np.float64)
        self.var = np.ones(shape, dtype=np.float64)
        self.count = float(epsilon)

    def update(self, batch: np.ndarray) -> None:
        """Fold in a batch of samples, shape (B, *shape)."""
        batch = np.asarray(batch, dtype=np.float64).reshape(-1, *self.mean.shape)
        n = batch.shape[0]
        if n == 0:
            return
        b_mean, b_var = batch.mean(axis=0), batch.var(axis=0)
        delta = b_mean - self.mean
        total = self.count + n
        m2 = self.var * self.count + b_var * n + delta**2 * self.count * n / total
        self.mean = self.mean + delta * n / total
        self.var = m2 / total
        self.count = total

    def std(self, eps: float = 1e-8) -> np.ndarray:
        """√(var + eps)."""
        return np.sqrt(self.var + eps)

    def state_tensors(self, prefix: str) -> dict[str, torch.Tensor]:
        """The state as float64 tensors named ``prefix.mean``, ``prefix.var``, ``prefix.count``."""
        return {
            f"{prefix}.mean": torch.from_numpy(np.array(self.mean, dtype=np.float64)),
            f"{prefix}.var": torch.from_numpy(np.array(self.var, dtype=np.float64)),
            f"{prefix}.count": torch.tensor([self.count], dtype=torch.float64),
        }

    def load_state_tensors(self, tensors: dict[str, torch.Tensor], prefix: str) -> None:
        """Restore the state saved by :meth:`state_tensors`."""
        self.mean = tensors[f"{prefix}.mean"].numpy().astype(np.float64).reshape(self.mean.shape)
        self.var = tensors[f"{prefix}.var"].numpy().astype(np.float64).reshape(self.var.shape)
        self.count = float(tensors[f"{prefix}.count"].item())
