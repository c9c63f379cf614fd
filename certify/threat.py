"""The threat: the perturbation budget of the observations, as one validated value.

An attacker adds ``δ`` with ``‖δ‖_norm ≤ ε`` to an observation in ``R^dim`` (the paper's threat model is
ℓ∞; docs/theory.md, "Notation and norms").  Every certificate is asked about a :class:`Threat`; the
Lipschitz lemmas (:mod:`certify.bounds`) turn it into the radius of the ε-ball in the norm of their
constants, and the closed-loop propagation (:mod:`certify.certificate`) bounds the ℓ∞ box it describes.
"""

from __future__ import annotations

import dataclasses

from attacks.base import check_eps
from certify.lipschitz.norms import perturbation_radius
from certify.lipschitz.result import NORMS, Norm

__all__ = ["Threat"]


@dataclasses.dataclass(frozen=True)
class Threat:
    """Observation perturbations ``‖δ‖_norm ≤ eps`` in ``R^dim`` (docs/theory.md, "Notation and norms").

    Attributes:
        norm: the perturbation's norm, ``"linf"`` (the paper's threat model) or ``"l2"``.
        eps: the budget ε, finite and ≥ 0.
        dim: the observation dimension ``n`` (the radius conversion ℓ∞ → ℓ2 costs ``√n``).

    Raises:
        ValueError: on construction, for an unknown norm, a bad ε (:func:`attacks.base.check_eps`) or a dimension that is
            not a positive integer; each message names the fix.
    """

    norm: Norm
    eps: float
    dim: int

    def __post_init__(self) -> None:
        if self.norm not in NORMS:
            raise ValueError(f"the threat norm must be one of {', '.join(NORMS)}, got {self.norm!r}; "
                             "the paper's threat model is 'linf'.")
        object.__setattr__(self, "eps", check_eps(self.eps))
        dim = self.dim
        if isinstance(dim, bool) or not isinstance(dim, int) and not (isinstance(dim, float) and dim.is_integer()):
            raise ValueError(f"the threat dimension must be a positive integer (the observation dimension), "
                             f"got {dim!r}.")
        if int(dim) < 1:
            raise ValueError(f"the threat dimension must be a positive integer (the observation dimension), "
                             f"got {dim}.")
        object.__setattr__(self, "dim", int(dim))

    def with_eps(self, eps: float) -> Threat:
        """The same norm and dimension with another budget."""
        return dataclasses.replace(self, eps=eps)

    def radius_factor(self, norm: str) -> float:
        """``r``: the radius, in ``norm``, of the ball of unit budget (``√dim`` for an ℓ∞ threat measured in ℓ2,
        else 1; :func:`certify.lipschitz.norms.perturbation_radius`)."""
        return perturbation_radius(1.0, threat_norm=self.norm, norm=norm, dim=self.dim)

    def to_dict(self) -> dict[str, object]:
        """JSON-friendly form."""
        return {"norm": self.norm, "eps": self.eps, "dim": self.dim}
