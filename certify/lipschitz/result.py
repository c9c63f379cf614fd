"""The result record shared by every Lipschitz method.

A :class:`LipschitzResult` is one number with everything needed to use it soundly: the norms it
is measured in, whether it is a lower or an upper bound, how it was obtained and whether it was
verified. Norm convention: ``"l2"`` means the ℓ2 → ℓ2 operator (for a scalar output, ℓ2 → |·|),
``"linf"`` means ℓ∞ → ℓ∞ (for a scalar output, ℓ∞ → |·|, i.e. ``sup ‖∇f‖₁``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

__all__ = ["Norm", "Kind", "Status", "LipschitzResult", "NORMS"]

Norm = Literal["l2", "linf"]
Kind = Literal["lower", "upper"]
Status = Literal["verified", "unverified", "computed"]
NORMS: tuple[str, ...] = ("l2", "linf")


def check_norm(norm: str) -> Norm:
    """Validate a norm name.

    Raises:
        ValueError: if ``norm`` is not ``"l2"`` or ``"linf"``.
    """
    if norm not in NORMS:
        raise ValueError(f"norm must be 'l2' or 'linf', got {norm!r}.")
    return norm  # type: ignore[return-value]


@dataclass(frozen=True)
class LipschitzResult:
    """One Lipschitz estimate.

    Attributes:
        value: the constant; ``math.inf`` for an upper bound that could not be verified (an
            unverified number is never reported as if it were a certificate).
        norm: ``"l2"`` or ``"linf"`` (see the module docstring).
        method: how it was computed, e.g. ``"fast-neuron"``, ``"product"``, ``"data"``.
        status: ``"verified"`` (an LMI certificate checked by float64 Cholesky), ``"computed"``
            (closed form, or the norm of an evaluated Jacobian), or ``"unverified"``.
        kind: ``"lower"`` or ``"upper"`` bound of the true constant.
        solve_time: wall-clock seconds.
        block: the input block it refers to (``"full"`` for all inputs).
        input_dim: dimension of that input block (needed for norm conversions).
        output_dim: output dimension.
        details: method-specific extras (multipliers, gaps, iteration counts, arg-max points).
    """

    value: float
    norm: Norm
    method: str
    status: Status
    kind: Kind
    solve_time: float = 0.0
    block: str = "full"
    input_dim: int | None = None
    output_dim: int | None = None
    details: Mapping[str, Any] = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        check_norm(self.norm)
        if self.kind not in ("lower", "upper"):
            raise ValueError(f"kind must be 'lower' or 'upper', got {self.kind!r}.")
        if self.status not in ("verified", "unverified", "computed"):
            raise ValueError(f"unknown status {self.status!r}.")
        if math.isnan(self.value) or self.value < 0:
            raise ValueError(f"a Lipschitz constant must be a non-negative number, got {self.value}.")

    @property
    def certified(self) -> bool:
        """True for a finite upper bound that is valid (closed form or verified certificate)."""
        return self.kind == "upper" and self.status != "unverified" and math.isfinite(self.value)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-friendly summary (without the bulky ``details``)."""
        return {
            "value": self.value,
            "norm": self.norm,
            "method": self.method,
            "status": self.status,
            "kind": self.kind,
            "solve_time": self.solve_time,
            "block": self.block,
            "input_dim": self.input_dim,
            "output_dim": self.output_dim,
        }
