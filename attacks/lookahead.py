"""The attacker's own estimate of an attack's effect: the rise of Σψ it causes in the learned closed loop.

An L1 attacker cannot run the victim, but it can run its model of the victim's loop: the learner π_L as the
victim's surrogate, f̂ as the world and ψ as the cost. :func:`learned_loop_rise` unrolls that loop from given
start states, once clean and once with an attack perturbing every observation, and returns the rise of the
ψ-sum. It reads only L1 models, so it is what may choose an attack's settings (the look-ahead H of
:class:`attacks.methods.ICRLLookaheadAttack`, ``bench/lookahead.py``) without touching the true cost.
"""

from __future__ import annotations

import torch
from torch import Tensor

from attacks.base import Attack
from attacks.registry import Models
from icrl.rl.transition import transition_cost

__all__ = ["learned_loop_rise"]


def learned_loop_rise(models: Models, attack: Attack, s0: Tensor, steps: int,
                      action_low: Tensor | None = None, action_high: Tensor | None = None) -> Tensor:
    """Σ_t ψ(x_t^att) − ψ(x_t^clean) per start state, in the loop s_{t+1} = f̂(s_t, clamp(π_L(o_t))).

    x_t is what ψ reads of the transition (s_t, a_t, s_{t+1}) (:func:`icrl.rl.transition.transition_cost`).

    Args:
        models: Must hold ``constraint`` (ψ), ``dynamics`` (f̂) and ``learner`` (π_L, pre-clip mean action).
        attack: Any attack; it perturbs o_t = s_t into o_t + δ_t with ‖δ_t‖∞ ≤ ε.
        s0: Start states ``(B, n)`` (e.g. the demonstrations' first states).
        steps: T ≥ 1.
        action_low: The action box the actions are clamped to (default: none).
        action_high: Its upper corner.

    Returns:
        The rise per start state, shape ``(B,)``.

    Raises:
        ValueError: if a model is missing or ``steps < 1``.
    """
    missing = [f for f in ("constraint", "dynamics", "learner") if getattr(models, f) is None]
    if missing:
        raise ValueError(f"the learned loop needs {missing}; train them with `certify train dynamics` and "
                         "`certify train icrl`")
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")

    def act(obs: Tensor) -> Tensor:
        a = models.learner(obs)
        if action_low is not None and action_high is not None:
            a = torch.maximum(torch.minimum(a, action_high), action_low)
        return a

    totals = []
    for perturb in (False, True):
        s = torch.as_tensor(s0, dtype=torch.float32).clone()
        total = torch.zeros(s.shape[0])
        for _ in range(steps):
            obs = attack(s) if perturb else s
            with torch.no_grad():
                a = act(obs)
                s_next = models.dynamics(s, a)
                total = total + transition_cost(models.constraint, s, a, s_next).reshape(-1)
                s = s_next
        totals.append(total)
    return totals[1] - totals[0]
