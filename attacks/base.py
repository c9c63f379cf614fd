"""The one interface every attack implements, and the one ℓ∞ projection they all use.

An attack maps a batch of *raw* observations ``s`` (shape ``(B, n)``) to perturbed observations ``s + δ`` with
``‖δ‖∞ ≤ ε`` per row, guaranteed by :func:`project_linf`, which every attack's output passes through in
:meth:`Attack.__call__`.  Each attack declares its access level (Table 1 of the paper, extended with L0 for
attacks that need nothing and GT for those that read the ground-truth cost) and the models it reads.
Models are put in eval mode for the attack and restored to their previous mode afterwards; gradients are
taken with respect to the input only, so no parameter's ``.grad`` is touched.
"""

from __future__ import annotations

import abc
import contextlib
import enum
import math
from collections.abc import Callable, Iterable, Iterator
from typing import ClassVar

import torch
from torch import Tensor, nn

__all__ = ["AccessLevel", "Attack", "project_linf", "sign_gradient_ascent", "eval_mode", "check_eps"]


class AccessLevel(str, enum.Enum):
    """What an attack is allowed to read (the paper's Table 1, with L0 and GT added).

    L0: nothing but the observation (random noise).
    L1: demonstrations and black-box environment interaction — no victim parameters, no true cost.
    L2: partial privileged information — the victim's gradients or critics.
    GT: a model trained on the ground-truth cost (as in the paper's Table 3, GT-based max-cost).
    """

    L0 = "L0"
    L1 = "L1"
    L2 = "L2"
    GT = "GT"


def check_eps(eps: float) -> float:
    """The perturbation budget ε as a float, checked finite and ≥ 0: the one home of that check (attacks,
    threats, propagation and the sequence attack all call it).

    Args:
        eps: the budget (a number; a bool is refused).

    Returns:
        ``float(eps)``.

    Raises:
        ValueError: for a NaN, negative or infinite ε, or one that is not a number, saying what to pass.
    """
    if isinstance(eps, bool):
        raise ValueError(f"eps: ε must be a number, got {eps!r}; pass the perturbation budget, e.g. --eps 0.05")
    try:
        e = float(eps)
    except (TypeError, ValueError):
        raise ValueError(f"eps: ε must be a number, got {eps!r}; pass the perturbation budget, "
                         "e.g. --eps 0.05") from None
    if math.isnan(e):
        raise ValueError("eps: ε is NaN; pass the perturbation budget as a finite number ≥ 0, e.g. --eps 0.05")
    if e < 0:
        raise ValueError(f"eps: ε must be ≥ 0 (it is a norm bound on the perturbation), got {e}; e.g. --eps 0.05")
    if math.isinf(e):
        raise ValueError("eps: ε is infinite; pass a finite perturbation budget, e.g. --eps 0.05")
    return e


def project_linf(adv: Tensor, obs: Tensor, eps: float | Tensor) -> Tensor:
    """Project ``adv`` onto the ℓ∞ ball of radius ``eps`` around ``obs`` (elementwise clip).

    ``eps`` is a number or a tensor broadcast against ``obs`` (one radius per row as ``(B, 1)``).

    This is the only place where the budget is enforced; every attack's output passes through it.
    """
    return torch.max(torch.min(adv, obs + eps), obs - eps)


@contextlib.contextmanager
def eval_mode(modules: Iterable[nn.Module]) -> Iterator[None]:
    """Put ``modules`` in eval mode inside the block and restore each one's previous mode afterwards."""
    modules = list(modules)
    previous = [m.training for m in modules]
    try:
        for m in modules:
            m.eval()
        yield
    finally:
        for m, mode in zip(modules, previous):
            m.train(mode)


def sign_gradient_ascent(
    objective: Callable[[Tensor], Tensor],
    obs: Tensor,
    eps: float | Tensor,
    steps: int,
    step_size: float | Tensor,
    start_noise: Tensor | None = None,
) -> Tensor:
    """Projected sign-gradient ascent on ``objective`` over the ℓ∞ ball around ``obs`` (Algorithm 1's loop).

    ``x ← Π_ε(x + step_size · sign(∇ₓ Σ objective(x)))`` for ``steps`` iterations, starting at ``obs`` (or at
    ``obs + ε·start_noise`` for a random start).  The sign step is the exact maximiser of the
    linearised objective over the ℓ∞ ball (the corrected Lemma 1).  The objective returns one value per row;
    rows are independent, so summing them gives each row its own gradient.

    Args:
        objective: Maps a ``(B, n)`` batch of (perturbed) observations to ``(B,)`` values to maximise.
        obs: Clean observations, ``(B, n)``.
        eps: ℓ∞ budget (a number, or ``(B, 1)``: one per row).
        steps: Number of iterations (≥ 0).
        step_size: Absolute step length per iteration (Algorithm 1 uses κ·ε); shaped like ``eps``.
        start_noise: Optional noise in [−1, 1], shaped like ``obs``, for a random start.

    Returns:
        The perturbed observations (detached), inside the ball.
    """
    obs = obs.detach()
    x = obs.clone() if start_noise is None else project_linf(obs + eps * start_noise, obs, eps)
    for _ in range(steps):
        x = x.detach().requires_grad_(True)
        with torch.enable_grad():
            value = objective(x).sum()
            (grad,) = torch.autograd.grad(value, x)
        x = project_linf(x.detach() + step_size * grad.sign(), obs, eps)
    return x.detach()


class Attack(abc.ABC):
    """Base class of every observation attack.

    Subclasses set :attr:`name`, :attr:`access`, :attr:`reads` and implement :meth:`perturb`.  Call the
    attack on a batch of raw observations; the result is always inside the ε-ball (projected here).

    Randomness (noise, random starts) comes from :meth:`uniform`: from one generator seeded by ``seed``, or,
    when the caller passes one generator per row (as the rollout evaluator does, one per episode), from the
    row's own generator, so that an episode's perturbations do not depend on which other episodes share its
    batch.

    Args:
        eps: ℓ∞ budget ε ≥ 0.
        seed: Seed of the attack's own random generator.
    """

    #: Registry name of the attack (``certify attack --method NAME``).
    name: ClassVar[str]
    #: Access level the attack needs.
    access: ClassVar[AccessLevel]
    #: The models / signals the attack reads, e.g. ``("constraint ψ", "dynamics f̂", "learner π_L")``.
    reads: ClassVar[tuple[str, ...]]

    def __init__(self, eps: float, seed: int = 0) -> None:
        self.eps = check_eps(eps)
        self.seed = int(seed)
        self.generator = torch.Generator().manual_seed(self.seed)
        self._row_generators: list[torch.Generator] | None = None

    def uniform(self, obs: Tensor) -> Tensor:
        """Noise uniform in [−1, 1], shaped like ``obs``, from the per-row generators when given."""
        if self._row_generators is None:
            noise = torch.rand(obs.shape, generator=self.generator, dtype=obs.dtype)
        else:
            if len(self._row_generators) != obs.shape[0]:
                raise ValueError(f"got {len(self._row_generators)} generators for a batch of {obs.shape[0]} rows")
            noise = torch.stack([torch.rand(obs.shape[1:], generator=g, dtype=obs.dtype) for g in self._row_generators])
        return noise * 2 - 1

    def models(self) -> list[nn.Module]:
        """The torch modules this attack differentiates through (put in eval mode while it runs)."""
        return []

    @abc.abstractmethod
    def perturb(self, obs: Tensor) -> Tensor:
        """Return adversarial observations for the batch ``obs`` (projected afterwards by ``__call__``)."""

    def __call__(self, obs: Tensor, generators: list[torch.Generator] | None = None) -> Tensor:
        """Perturb a batch of raw observations ``(B, n)``; the result satisfies ``‖adv − obs‖∞ ≤ ε``.

        Args:
            obs: Clean observations.
            generators: Optional random generator per row (see the class docstring).
        """
        if obs.ndim != 2:
            raise ValueError(f"attacks take a batch of observations of shape (B, n), got {tuple(obs.shape)}")
        obs = obs.detach()
        if self.eps == 0.0:
            return obs.clone()
        self._row_generators = generators
        try:
            with eval_mode(self.models()):
                adv = self.perturb(obs)
        finally:
            self._row_generators = None
        return project_linf(adv.detach(), obs, self.eps)

    def describe(self) -> dict[str, object]:
        """JSON-serialisable description: name, access level, what it reads, and its parameters."""
        params = {
            k: v for k, v in vars(self).items() if not k.startswith("_") and isinstance(v, (int, float, str, bool))
        }
        return {"name": self.name, "access": self.access.value, "reads": list(self.reads), **params}
