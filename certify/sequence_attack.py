"""The worst case found on the learned closed loop: a sequence attack on all of δ_0 … δ_{T−1} at once.

Paper: none (the lower end of the certificates of :mod:`certify.certificate`); the objective is the quantity
those certify, ``R(δ) = Σ_{t=1..T} ψ(s_t) − ψ(s_t^nom)`` of :mod:`certify.closed_loop`.
Norm: ℓ∞, every ``‖δ_t‖∞ ≤ ε``, independently per step.
Method: sign-gradient ascent (PGD with sign steps, step size decaying from ``kappa·ε`` to a tenth of it),
projected after every step, from several starts run as one batch:

* ``zero``: δ = 0;
* ``greedy``: Algorithm 1's one-step perturbations along the attacked rollout (at each step the sign
  ascent on ψ(f̂(s_t, π(s_t + δ))), the paper's attack with the victim itself as the learner);
* ``corner``: a random corner of the box (every coordinate ±ε);
* ``uniform``: a uniform random point of the box.

The largest rise found over every iterate of every start is returned (each is a feasible δ, so each is a
valid lower bound on the worst case).
Access: white-box on the *learned* loop (f̂, ψ and the victim's policy) — the defender's question.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import torch
from torch import Tensor

from attacks.base import check_eps, project_linf
from attacks.methods import ICRLAttack
from certify.closed_loop import ClosedLoop

__all__ = ["SequenceAttackResult", "sequence_attack", "random_starts", "greedy_perturbations", "project"]


@dataclasses.dataclass(frozen=True)
class SequenceAttackResult:
    """The best perturbation sequence found per initial state.

    Attributes:
        rise: the largest R(δ) found, shape ``(B,)``.
        deltas: the δ that reached it, ``(B, T, n)``, every entry in ``[−ε, ε]``.
        best_start: the start it came from (``zero``, ``greedy``, ``corner`` or ``uniform``), per state.
        by_start: the best rise of each start kind, per state.
    """

    rise: Tensor
    deltas: Tensor
    best_start: tuple[str, ...]
    by_start: dict[str, Tensor]

    @classmethod
    def concat(cls, parts: Sequence[SequenceAttackResult]) -> SequenceAttackResult:
        """The results of consecutive chunks of initial states as one, in their order.

        Raises:
            ValueError: for no part.
        """
        if not parts:
            raise ValueError("concat needs at least one result")
        return cls(rise=torch.cat([p.rise for p in parts]), deltas=torch.cat([p.deltas for p in parts]),
                   best_start=tuple(name for p in parts for name in p.best_start),
                   by_start={k: torch.cat([p.by_start[k] for p in parts]) for k in parts[0].by_start})


def project(deltas: Tensor, eps: float) -> Tensor:
    """The ℓ∞ projection of perturbations, through the attacks' one projection :func:`attacks.base.project_linf`."""
    return project_linf(deltas, torch.zeros_like(deltas), eps)


def greedy_perturbations(loop: ClosedLoop, s0: Tensor, eps: float, horizon: int, steps: int = 10,
                         kappa: float = 0.25) -> Tensor:
    """Algorithm 1 along the attacked rollout of the loop, with the victim as the learner.

    At each step the paper's attack (:class:`attacks.methods.ICRLAttack` on ψ, f̂ and the victim's pre-clamp
    action) picks δ_t for the current state; the loop then steps with the clamped action.

    Returns:
        ``(B, T, n)`` perturbations (the sequence the one-step attack applies).
    """
    attack = ICRLAttack(loop.psi, loop.step, loop.mean_action, eps=eps, steps=steps, kappa=kappa)
    s = torch.as_tensor(s0, dtype=torch.float64)
    out = []
    for _ in range(int(horizon)):
        d = attack(s) - s
        out.append(d)
        with torch.no_grad():
            s = loop.step(s, loop.action(s + d))
    return torch.stack(out, 1)


def _start_names(restarts: int) -> list[str]:
    """The kinds of the ``restarts`` starts: ``zero``, ``greedy``, then ``corner`` and ``uniform`` in turn."""
    kinds = ["zero", "greedy", "corner", "uniform"]
    return [kinds[k] if k < 2 else kinds[2 + (k - 2) % 2] for k in range(int(restarts))]


def random_starts(shape: tuple[int, ...], eps: float, horizon: int, restarts: int, seed: int = 0) -> Tensor:
    """The random starts of :func:`sequence_attack` for ``shape = (B, n)`` initial states: ``(B, R, T, n)`` with
    R = max(0, restarts − 2), start r of the kind ``corner`` (every coordinate ±ε) or ``uniform``, in turn.

    They are drawn from one generator seeded by ``seed``, start after start, each for all B states at once,
    so a caller that splits the states into chunks and hands each chunk its rows gets the same starts per
    state as one attack on all of them (zeros for ε = 0, where nothing is drawn).
    """
    eps = check_eps(eps)
    B, n = (int(x) for x in shape)
    T = int(horizon)
    gen = torch.Generator().manual_seed(int(seed))
    out = []
    for name in _start_names(restarts)[2:]:
        if eps == 0:
            out.append(torch.zeros(B, T, n, dtype=torch.float64))
        elif name == "corner":
            out.append(eps * (torch.randint(0, 2, (B, T, n), generator=gen, dtype=torch.float64) * 2 - 1))
        else:
            out.append(eps * (torch.rand(B, T, n, generator=gen, dtype=torch.float64) * 2 - 1))
    return torch.stack(out, 1) if out else torch.zeros(B, 0, T, n, dtype=torch.float64)


def sequence_attack(loop: ClosedLoop, s0: Tensor, eps: float, horizon: int, iterations: int = 60,
                    restarts: int = 6, kappa: float = 0.25, seed: int = 0,
                    starts: Tensor | None = None) -> SequenceAttackResult:
    """Maximise R(δ_{0:T−1}) over the product of ℓ∞ balls (see the module docstring).

    Args:
        loop: the learned closed loop.
        s0: initial states ``(B, n)``.
        eps: the budget ε ≥ 0 of every δ_t.
        horizon: T ≥ 1.
        iterations: sign-gradient steps per start.
        restarts: number of starts, at least 1: ``zero``, ``greedy``, then alternately ``corner`` and
            ``uniform`` (seeded by ``seed``).
        kappa: the first step's size as a fraction of ε.
        seed: the one seed of the random starts.
        starts: the random starts ``(B, R, T, n)`` (:func:`random_starts`; ``None``: drawn from ``seed``), for
            a caller that attacks the states in chunks.

    Returns:
        The best sequence found per state.

    Raises:
        ValueError: for a negative or non-finite ε, or horizon/iterations/restarts < 1.
    """
    eps = check_eps(eps)
    if int(horizon) < 1 or int(iterations) < 1 or int(restarts) < 1:
        raise ValueError("horizon, iterations and restarts must all be >= 1")
    s0 = torch.as_tensor(s0, dtype=torch.float64)
    B, n = s0.shape
    T = int(horizon)
    names = _start_names(restarts)
    drawn = random_starts((B, n), eps, T, restarts, seed) if starts is None else starts
    if tuple(drawn.shape) != (B, max(0, len(names) - 2), T, n):
        raise ValueError(f"starts must have shape {(B, max(0, len(names) - 2), T, n)} (random_starts), got "
                         f"{tuple(drawn.shape)}")
    first = []
    for name in names:
        if name == "zero" or eps == 0:
            first.append(torch.zeros(B, T, n, dtype=torch.float64))
        elif name == "greedy":
            first.append(greedy_perturbations(loop, s0, eps, T, kappa=kappa))
        else:
            first.append(drawn[:, len(first) - 2].to(torch.float64))
    K = len(first)
    d = project(torch.cat(first, 0), eps)                       # (K·B, T, n), start-major
    s_rep = s0.repeat(K, 1)
    _, nominal = loop.nominal(s0, T)
    nominal_rep = nominal.sum(1).repeat(K)
    best = torch.full((K * B,), -float("inf"), dtype=torch.float64)
    best_d = d.clone()
    for it in range(int(iterations) + 1):
        d.requires_grad_(True)
        _, costs = loop.rollout(s_rep, d)
        rise = costs.sum(1) - nominal_rep
        with torch.no_grad():
            better = rise > best
            best = torch.where(better, rise.detach(), best)
            best_d[better] = d.detach()[better]
        if it == int(iterations) or eps == 0:
            break
        (grad,) = torch.autograd.grad(rise.sum(), d)
        step = kappa * eps * (1.0 - 0.9 * it / max(1, int(iterations) - 1))
        d = project(d.detach() + step * grad.sign(), eps)
    per = best.reshape(K, B)
    idx = per.argmax(0)
    rise = per.max(0).values
    deltas = best_d.reshape(K, B, T, n)[idx, torch.arange(B)]
    by_start: dict[str, Tensor] = {}
    for k, name in enumerate(names):
        by_start[name] = torch.maximum(by_start[name], per[k]) if name in by_start else per[k].clone()
    return SequenceAttackResult(rise=rise, deltas=deltas, best_start=tuple(names[int(i)] for i in idx),
                                by_start=by_start)
