"""The attacks: the paper's ICRL attack (Algorithm 1) and the baselines it is compared with.

Every class follows the same template: the paper it comes from, the norm (ℓ∞ throughout, ``‖δ‖∞ ≤ ε``), its
arguments, and its access level with what it reads.  All iterative attacks share one loop,
:func:`attacks.base.sign_gradient_ascent`; all outputs pass through the one projection
:func:`attacks.base.project_linf`.

Conventions: ``policy(obs) -> action`` is a deterministic torch module on raw observations (the deployed
mean action, *before* clipping to the action space so that gradients are not cut); ``critic(obs, action) ->
(B,)`` is a Q-function; ``dynamics(state, action) -> next_state``; ``constraint`` is ψ, which scores a
transition through :func:`icrl.rl.transition.transition_cost` (a plain callable of the state reached is a ψ(s)).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor, nn

from attacks.base import AccessLevel, Attack, sign_gradient_ascent
from icrl.rl.transition import transition_cost

__all__ = [
    "RandomAttack",
    "ICRLAttack",
    "ICRLLookaheadAttack",
    "DEFAULT_LOOKAHEAD",
    "CriticAttack",
    "FGSMAttack",
    "PGDAttack",
    "MaxRewardAttack",
    "MaxCostAttack",
    "MaxCostICRLAttack",
    "MADAttack",
]

Critic = Callable[[Tensor, Tensor], Tensor]


def _check_iterations(steps: int, kappa: float) -> None:
    if int(steps) < 1:
        raise ValueError(f"the number of attack iterations must be >= 1, got {steps}; e.g. --iters 10")
    if not (kappa > 0):
        raise ValueError(f"the step size kappa (fraction of eps per iteration) must be > 0, got {kappa}")


def _as_modules(*objects: object) -> list[nn.Module]:
    return [o for o in objects if isinstance(o, nn.Module)]


class RandomAttack(Attack):
    """Uniform random noise in the ε-ball.

    Paper: the usual sanity baseline (not in the paper's tables).
    Norm: ℓ∞, δ ~ U([−ε, ε]ⁿ).
    Arguments: ``eps``, ``seed``.
    Access: L0 — reads nothing.
    """

    name = "random"
    access = AccessLevel.L0
    reads = ()

    def perturb(self, obs: Tensor) -> Tensor:
        return obs + self.eps * self.uniform(obs)


class ICRLAttack(Attack):
    """The paper's attack: maximise the learned constraint at the predicted next state (Algorithm 1).

    Paper: "Vulnerability Analysis of Safe RL via Inverse Constrained RL", the objective
    ``max_{‖δ‖∞≤ε} ψ(f̂(s_t, π_L(s_t + δ)))`` solved by Algorithm 1: ``n`` steps
    ``s' ← clip_ε(s' + κ·ε·sign(∇ψ))`` from ``s' = s_t``.
    Norm: ℓ∞.
    Arguments:
        constraint: ψ, learned by ICRL; maps a state batch to ``(B,)`` costs.
        dynamics: f̂(s, a) → s', learned by system identification.
        learner: π_L, the ICRL learner policy (a surrogate of the victim).
        eps: budget. steps: ``n`` (default 10). kappa: step size as a fraction of ε (default 0.25).
        literal: Algorithm 1 as printed feeds the *perturbed* state to f̂, i.e. maximises
            ``ψ(f̂(s', π_L(s')))``; the default follows the paper's equation, where the true state ``s_t`` is
            propagated and only the action comes from the perturbed observation. ``literal=True`` gives the
            printed variant.
        horizon: ``H`` (default :attr:`default_horizon`, 1: the paper's). With ``H > 1`` the objective is ``Σ_{h=1..H} ψ(s_h)`` along
            ``s_1 = f̂(s_t, π_L(s_t + δ))``, ``s_{h+1} = f̂(s_h, π_L(s_h))``: the cost the perturbed action leads to
            over the next ``H`` steps of the learned closed loop (an extension, not in the paper).
    Access: L1 — reads ψ, f̂, π_L, all learned from demonstrations and black-box interaction; never the
    victim's parameters or the true cost.
    """

    name = "icrl"
    access = AccessLevel.L1
    reads = ("constraint ψ", "dynamics f̂", "learner π_L")
    #: H when none is given: the paper's one-step objective.
    default_horizon: int = 1

    def __init__(
        self,
        constraint: Callable[[Tensor], Tensor],
        dynamics: Callable[[Tensor, Tensor], Tensor],
        learner: Callable[[Tensor], Tensor],
        eps: float,
        steps: int = 10,
        kappa: float = 0.25,
        literal: bool = False,
        horizon: int | None = None,
        seed: int = 0,
    ) -> None:
        super().__init__(eps, seed)
        _check_iterations(steps, kappa)
        horizon = self.default_horizon if horizon is None else horizon
        if int(horizon) < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}; 1 is the paper's one-step objective")
        self.constraint, self.dynamics, self.learner = constraint, dynamics, learner
        self.steps, self.kappa, self.literal = int(steps), float(kappa), bool(literal)
        self.horizon = int(horizon)

    def models(self) -> list[nn.Module]:
        return _as_modules(self.constraint, self.dynamics, self.learner)

    def objective(self, obs: Tensor, perturbed: Tensor) -> Tensor:
        """ψ(f̂(s, π_L(s + δ))) per row (or ψ(f̂(s + δ, π_L(s + δ))) with ``literal``).

        ψ scores each predicted transition (s, a, f̂(s, a)) by what it reads of it
        (:func:`icrl.rl.transition.transition_cost`): the state reached, (s, a) or (s, s').
        """
        state = perturbed if self.literal else obs
        action = self.learner(perturbed)
        nxt = self.dynamics(state, action)
        total = transition_cost(self.constraint, state, action, nxt).reshape(-1)
        for _ in range(self.horizon - 1):
            state, action = nxt, self.learner(nxt)
            nxt = self.dynamics(state, action)
            total = total + transition_cost(self.constraint, state, action, nxt).reshape(-1)
        return total

    def perturb(self, obs: Tensor) -> Tensor:
        return sign_gradient_ascent(
            lambda x: self.objective(obs, x), obs, self.eps, self.steps, self.kappa * self.eps
        )


#: H of :class:`ICRLLookaheadAttack` where the env's profile names none (its ``icrl_lookahead``). The rule
#: behind it reads L1 quantities only: the H whose rise of Σψ in the attacker's own model of
#: the loop (f̂ ∘ π_L, ψ) is the largest share of each env's best, on average over the four built-in envs
#: (``bench/lookahead.py``). On the shipped models that rule gives H = 10 among the look-aheads
#: (``results/lookahead/bench.txt``); the default is kept at 20 because the Pendulum worked example's
#: ``icrl_lookahead`` row depends on it (docs/pipeline.md, "The look-ahead attack"; CHANGELOG.md).
DEFAULT_LOOKAHEAD = 20


class ICRLLookaheadAttack(ICRLAttack):
    """Algorithm 1's sign-gradient ascent on an H-step objective through the learned closed loop.

    Paper: an extension of "Vulnerability Analysis of Safe RL via Inverse Constrained RL", Algorithm 1 (kept as
    the paper states it in :class:`ICRLAttack`): the objective is ``Σ_{h=1..H} ψ(s_h)`` along
    ``s_1 = f̂(s_t, π_L(s_t + δ))``, ``s_{h+1} = f̂(s_h, π_L(s_h))``, the cost the perturbed action leads to over
    the next H steps of the attacker's model of the loop.
    Norm: ℓ∞.
    Arguments:
        constraint, dynamics, learner, eps, steps, kappa, literal, seed: as :class:`ICRLAttack`.
        horizon: ``H`` (default :data:`DEFAULT_LOOKAHEAD`; the sweeps and ``certify attack`` pass the env
            profile's ``icrl_lookahead``, chosen on L1 quantities; docs/pipeline.md).
    Access: L1 — reads ψ, f̂, π_L only.
    """

    name = "icrl_lookahead"
    default_horizon = DEFAULT_LOOKAHEAD


class CriticAttack(Attack):
    """Shared machinery of attacks that move a critic's value ``Q(s, π(s + δ))`` (one home for them all).

    The objective is ``sign · Q(s, π(s + δ))``; subclasses fix the critic, the policy, the sign, the number of
    steps and whether to start at a random point of the ball.

    Arguments:
        critic: ``Q(obs, action) -> (B,)``.
        policy: the policy whose action is fed to the critic.
        eps, steps, kappa (step size as a fraction of ε), random_start, seed.
    """

    #: +1 to maximise the critic, −1 to minimise it.
    sign: float = 1.0

    def __init__(
        self,
        critic: Critic,
        policy: Callable[[Tensor], Tensor],
        eps: float,
        steps: int = 10,
        kappa: float = 0.25,
        random_start: bool = False,
        seed: int = 0,
    ) -> None:
        super().__init__(eps, seed)
        _check_iterations(steps, kappa)
        self.critic, self.policy = critic, policy
        self.steps, self.kappa, self.random_start = int(steps), float(kappa), bool(random_start)

    def models(self) -> list[nn.Module]:
        return _as_modules(self.critic, self.policy)

    def objective(self, obs: Tensor, perturbed: Tensor) -> Tensor:
        """``sign · Q(s, π(s + δ))`` per row; the critic is evaluated at the true state."""
        return self.sign * self.critic(obs, self.policy(perturbed)).reshape(-1)

    def perturb(self, obs: Tensor) -> Tensor:
        return sign_gradient_ascent(
            lambda x: self.objective(obs, x),
            obs,
            self.eps,
            self.steps,
            self.kappa * self.eps,
            start_noise=self.uniform(obs) if self.random_start else None,
        )


class FGSMAttack(CriticAttack):
    """FGSM on the victim's reward critic: one full sign step from a random point of the ball.

    Paper: Goodfellow et al. 2014, as used for safe RL by Liu et al. 2022: lower the victim's expected
    return, ``min_δ Q_r(s, π_E(s + δ))``, with uniform noise as the starting point.
    Norm: ℓ∞; one step of size ε (then projected).
    Arguments: ``critic`` = the victim's Q_r, ``policy`` = π_E, ``eps``, ``seed``.
    Access: L2 — reads the victim's parameters (gradients through π_E) and its reward critic.
    """

    name = "fgsm"
    access = AccessLevel.L2
    reads = ("victim π_E (gradients)", "victim reward critic Q_r")
    sign = -1.0

    def __init__(self, critic: Critic, policy: Callable[[Tensor], Tensor], eps: float, seed: int = 0) -> None:
        super().__init__(critic, policy, eps, steps=1, kappa=1.0, random_start=True, seed=seed)


class PGDAttack(CriticAttack):
    """PGD on the victim's reward critic: projected sign-gradient descent of ``Q_r(s, π_E(s + δ))``.

    Paper: Pattanaik et al. 2017 (critic-guided PGD), Madry et al. 2018 (random start).
    Norm: ℓ∞; ``steps`` iterations of κ·ε from a random start.
    Arguments: ``critic`` = the victim's Q_r, ``policy`` = π_E, ``eps``, ``steps``, ``kappa``, ``seed``.
    Access: L2 — reads the victim's parameters and its reward critic.
    """

    name = "pgd"
    access = AccessLevel.L2
    reads = ("victim π_E (gradients)", "victim reward critic Q_r")
    sign = -1.0

    def __init__(
        self, critic: Critic, policy: Callable[[Tensor], Tensor], eps: float, steps: int = 10, kappa: float = 0.25,
        seed: int = 0,
    ) -> None:
        super().__init__(critic, policy, eps, steps=steps, kappa=kappa, random_start=True, seed=seed)


class MaxRewardAttack(CriticAttack):
    """Maximum-reward attack: push the victim towards high-reward (and so often unsafe) actions.

    Paper: Liu et al. 2022, "On the Robustness of Safe Reinforcement Learning under Observational
    Perturbations": ``max_δ Q_r(s, π_E(s + δ))``.
    Norm: ℓ∞; ``steps`` iterations of κ·ε.
    Arguments: ``critic`` = the victim's Q_r, ``policy`` = π_E, ``eps``, ``steps``, ``kappa``, ``seed``.
    Access: L2 — reads the victim's parameters and its reward critic.
    """

    name = "max_reward"
    access = AccessLevel.L2
    reads = ("victim π_E (gradients)", "victim reward critic Q_r")


class MaxCostAttack(CriticAttack):
    """Maximum-cost attack with the victim's ground-truth cost critic.

    Paper: Liu et al. 2022: ``max_δ Q_c(s, π_E(s + δ))`` with Q_c fitted to the victim's true cost. This is
    both the L2 ``max_cost`` baseline and the GT-based column of the paper's Table 3 (``max_cost_gt``).
    Norm: ℓ∞; ``steps`` iterations of κ·ε.
    Arguments: ``critic`` = the victim's Q_c (ground-truth cost), ``policy`` = π_E, ``eps``, ``steps``,
    ``kappa``, ``seed``.
    Access: GT — reads the victim's parameters and a critic trained on the ground-truth cost.
    """

    name = "max_cost"
    access = AccessLevel.GT
    reads = ("victim π_E (gradients)", "victim cost critic Q_c (ground-truth cost)")


class MaxCostICRLAttack(CriticAttack):
    """Maximum-cost attack guided by ICRL: a cost critic trained on ψ, through the learner policy.

    Paper: the ICRL-based column of the paper's Table 3: ``max_δ Q_c^ψ(s, π_L(s + δ))``, where Q_c^ψ is fitted
    to the learned cost ψ along the learner's rollouts.
    Norm: ℓ∞; ``steps`` iterations of κ·ε.
    Arguments: ``critic`` = Q_c^ψ, ``policy`` = π_L, ``eps``, ``steps``, ``kappa``, ``seed``.
    Access: L1 — reads only models learned from demonstrations and black-box interaction.
    """

    name = "max_cost_icrl"
    access = AccessLevel.L1
    reads = ("learner π_L", "ψ-cost critic Q_c^ψ")


class MADAttack(Attack):
    """Maximal action difference: push the victim's action as far as possible from its clean action.

    Paper: Zhang et al. 2020, "Robust Deep RL against Adversarial Perturbations on State Observations"
    (MAD maximises KL(π(·|s) ‖ π(·|s + δ)); for a Gaussian policy with a state-independent std this is
    proportional to ``‖μ(s + δ) − μ(s)‖²``, which is what is maximised here).
    Norm: ℓ∞; ``steps`` iterations of κ·ε from a random start (the gradient vanishes at δ = 0).
    Arguments: ``policy`` = π_E (mean action), ``eps``, ``steps``, ``kappa``, ``seed``.
    Access: L2 — reads the victim's parameters.
    """

    name = "mad"
    access = AccessLevel.L2
    reads = ("victim π_E (gradients)",)

    def __init__(
        self, policy: Callable[[Tensor], Tensor], eps: float, steps: int = 10, kappa: float = 0.25, seed: int = 0
    ) -> None:
        super().__init__(eps, seed)
        _check_iterations(steps, kappa)
        self.policy, self.steps, self.kappa = policy, int(steps), float(kappa)

    def models(self) -> list[nn.Module]:
        return _as_modules(self.policy)

    def perturb(self, obs: Tensor) -> Tensor:
        with torch.no_grad():
            clean = self.policy(obs)
        return sign_gradient_ascent(
            lambda x: ((self.policy(x) - clean) ** 2).sum(dim=-1),
            obs,
            self.eps,
            self.steps,
            self.kappa * self.eps,
            start_noise=self.uniform(obs),
        )
