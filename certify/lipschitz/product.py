"""Product-of-norms upper bounds (the naive baseline every other bound must beat).

For ``f(x) = W_l φ(... φ(W_0 x)) + C x`` with 1-Lipschitz, coordinatewise φ (tanh, ReLU) each
Jacobian is ``W_l D_l W_{l-1} ... D_1 W_0 + C`` with diagonal ``D_k`` of entries in ``[0, 1]``, so
``‖D_k‖ ≤ 1`` in both ℓ2 and ℓ∞ operator norms, and by sub-multiplicativity and the triangle
inequality

* ℓ2: ``L₂ ≤ ‖C‖₂ + Π_k ‖W_k‖₂`` (spectral norms);
* ℓ∞: ``L∞ ≤ ‖C‖∞ + Π_k ‖W_k‖∞`` (max absolute row sums; for a scalar output the last factor is
  ``‖w_l‖₁``).

A trailing sigmoid contributes its slope bound ¼ (folded in by ``NetworkSpec.effective``). Each
computed norm is inflated by a few units of roundoff so the result stays an upper bound.
"""

from __future__ import annotations

import time

import numpy as np
from torch import nn

from certify.lipschitz._blas import blas_threads
from certify.lipschitz.network import NetworkSpec, extract_network
from certify.lipschitz.norms import operator_norm
from certify.lipschitz.result import LipschitzResult, check_norm

__all__ = ["product_bound", "layer_norms"]

_U = 2.0**-53


def layer_norms(spec: NetworkSpec, norm: str) -> list[float]:
    """Operator norms ``‖W_0‖, ..., ‖W_l‖`` (inflated for roundoff) in ``norm``."""
    check_norm(norm)
    out = []
    for w in spec.weights:
        inflate = 1.0 + 8.0 * max(w.shape) * _U
        out.append(float(operator_norm(w, norm)) * inflate)
    return out


def product_bound(net: nn.Module | NetworkSpec, *, norm: str = "l2", block: str = "full") -> LipschitzResult:
    """Product of layer operator norms (plus the skip's norm).

    Args:
        net: the network (``nn.Sequential`` or :class:`NetworkSpec`; restrict the inputs first for
            a partial constant).
        norm: ``"l2"`` (spectral norms) or ``"linf"`` (∞-operator norms).
        block: label of the input block, for the report.

    Returns:
        An upper bound, status ``"computed"``.
    """
    check_norm(norm)
    t0 = time.perf_counter()
    spec = extract_network(net).effective()
    with blas_threads(1):
        norms = layer_norms(spec, norm)
        value = float(np.prod(norms))
        skip_norm = 0.0
        if spec.skip is not None:
            skip_norm = float(operator_norm(spec.skip, norm)) * (1.0 + 8.0 * max(spec.skip.shape) * _U)
            value = (value + skip_norm) * (1.0 + 2 * _U)
    return LipschitzResult(
        value=value,
        norm=norm,  # type: ignore[arg-type]
        method="product",
        status="computed",
        kind="upper",
        solve_time=time.perf_counter() - t0,
        block=block,
        input_dim=spec.input_dim,
        output_dim=spec.output_dim,
        details={"layer_norms": norms, "skip_norm": skip_norm},
    )
