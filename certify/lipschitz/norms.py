"""Operator norms and the sound conversions between ℓ2 and ℓ∞ constants.

Conventions (see :mod:`certify.lipschitz.result`): ``"l2"`` is ℓ2 → ℓ2, ``"linf"`` is ℓ∞ → ℓ∞.
For ``x ∈ R^n``: ``‖x‖∞ ≤ ‖x‖₂ ≤ √n ‖x‖∞``. Hence for ``f: R^n → R^m``

* ``L_∞ ≤ √n · L_2``   since ``‖Δf‖∞ ≤ ‖Δf‖₂ ≤ L_2 ‖Δx‖₂ ≤ L_2 √n ‖Δx‖∞``;
* ``L_2 ≤ √m · L_∞``   since ``‖Δf‖₂ ≤ √m ‖Δf‖∞ ≤ √m L_∞ ‖Δx‖∞ ≤ √m L_∞ ‖Δx‖₂``.

For a scalar function (m = 1) the second reads ``L_2 ≤ L_∞`` (``‖∇f‖₂ ≤ ‖∇f‖₁``) and the first is
docs/theory.md's ``sup ‖∇f‖₁ ≤ √n sup ‖∇f‖₂``.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from certify.lipschitz.result import LipschitzResult, check_norm

__all__ = ["operator_norm", "convert_constant", "convert_result", "perturbation_radius"]


def operator_norm(j: np.ndarray | torch.Tensor, norm: str) -> np.ndarray | torch.Tensor:
    """Operator norm of a matrix (or a batch ``(..., m, n)`` of matrices).

    Args:
        j: the matrix/matrices (numpy or torch; torch stays differentiable).
        norm: ``"l2"`` (largest singular value) or ``"linf"`` (max absolute row sum; for a
            single row this is ``‖∇f‖₁``).

    Returns:
        The norm(s), same library as the input.
    """
    check_norm(norm)
    if isinstance(j, torch.Tensor):
        if norm == "l2":
            if j.shape[-2] == 1 or j.shape[-1] == 1:
                return torch.linalg.vector_norm(j, dim=(-2, -1))
            return torch.linalg.matrix_norm(j, ord=2)
        return j.abs().sum(dim=-1).amax(dim=-1)
    j = np.asarray(j, dtype=np.float64)
    if norm == "l2":
        if j.shape[-2] == 1 or j.shape[-1] == 1:
            return np.sqrt(np.sum(j * j, axis=(-2, -1)))
        return np.linalg.norm(j, ord=2, axis=(-2, -1))
    return np.abs(j).sum(axis=-1).max(axis=-1)


def convert_constant(value: float, *, from_norm: str, to_norm: str, n_in: int, n_out: int) -> float:
    """Soundly convert an upper bound on a Lipschitz constant between ℓ2 and ℓ∞.

    Args:
        value: an upper bound in ``from_norm``.
        from_norm: ``"l2"`` or ``"linf"``.
        to_norm: ``"l2"`` or ``"linf"``.
        n_in: input dimension (of the block the constant refers to).
        n_out: output dimension.

    Returns:
        An upper bound in ``to_norm`` (``√n_in · value`` for ℓ2 → ℓ∞, ``√n_out · value`` for
        ℓ∞ → ℓ2; see the module docstring).
    """
    check_norm(from_norm)
    check_norm(to_norm)
    if n_in < 1 or n_out < 1:
        raise ValueError(f"dimensions must be positive, got n_in={n_in}, n_out={n_out}.")
    if from_norm == to_norm:
        return float(value)
    if from_norm == "l2":
        return float(value) * math.sqrt(n_in)
    return float(value) * math.sqrt(n_out)


def convert_result(result: LipschitzResult, to_norm: str) -> LipschitzResult:
    """Convert an upper-bound :class:`LipschitzResult` to another norm (see :func:`convert_constant`).

    Raises:
        ValueError: for lower bounds (the conversions only hold for upper bounds in this
            direction) or when the result lacks its dimensions.
    """
    check_norm(to_norm)
    if result.norm == to_norm:
        return result
    if result.kind != "upper":
        raise ValueError("only upper bounds can be converted between norms this way.")
    if result.input_dim is None or result.output_dim is None:
        raise ValueError("the result does not record its input/output dimensions; cannot convert.")
    value = convert_constant(
        result.value, from_norm=result.norm, to_norm=to_norm, n_in=result.input_dim, n_out=result.output_dim
    )
    return LipschitzResult(
        value=value,
        norm=to_norm,  # type: ignore[arg-type]
        method=f"{result.method}+convert({result.norm}->{to_norm})",
        status=result.status,
        kind="upper",
        solve_time=result.solve_time,
        block=result.block,
        input_dim=result.input_dim,
        output_dim=result.output_dim,
        details=result.details,
    )


def perturbation_radius(eps: float, *, threat_norm: str, norm: str, dim: int) -> float:
    """Radius, in ``norm``, of the ball ``{δ : ‖δ‖_threat ≤ eps}`` in ``R^dim``.

    ℓ∞ threat with ℓ2 constants: ``√dim · eps``; ℓ2 threat with ℓ∞ constants: ``eps``
    (``‖δ‖∞ ≤ ‖δ‖₂``); equal norms: ``eps``.
    """
    check_norm(threat_norm)
    check_norm(norm)
    if dim < 1:
        raise ValueError(f"the observation dimension must be positive, got {dim}.")
    if threat_norm == "linf" and norm == "l2":
        return float(eps) * math.sqrt(dim)
    return float(eps)
