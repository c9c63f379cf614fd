"""How well the learned constraint ψ approximates the true one ψ*: Theorem 1's ξ, estimated on data.

Theorem 1 (Feasibility of constraint-based perturbations) assumes |ψ(s, a) − ψ*(s, a)| ≤ ξ *everywhere*, and
concludes that a perturbation raising ψ above a threshold η > ξ causes a true violation.  ψ* is an
indicator (cost 1 on a violating step), so no finite sample certifies a uniform ξ; what can be measured is
the distribution of |ψ − ψ*| on held-out states.  Its quantiles are reported as estimates of ξ at each
coverage level — never as a uniform bound.
"""

from __future__ import annotations

import numpy as np

__all__ = ["XI_LEVELS", "xi_quantiles"]

#: Coverage levels at which ξ is estimated.
XI_LEVELS: tuple[float, ...] = (0.5, 0.9, 0.95, 0.99, 1.0)


def xi_quantiles(psi: np.ndarray, psi_star: np.ndarray, levels: tuple[float, ...] = XI_LEVELS) -> dict[str, float]:
    """Quantiles of |ψ − ψ*| over paired samples: ``{"xi_q50": …, "xi_q90": …, …, "xi_max": …}``.

    Args:
        psi: Learned constraint values, shape ``(N,)``.
        psi_star: True constraint values (0/1 indicator), shape ``(N,)``.
        levels: Quantile levels in (0, 1]; 1 gives the sample maximum, reported as ``xi_max``.

    Raises:
        ValueError: on mismatched shapes, no samples, or a level outside (0, 1].
    """
    psi = np.asarray(psi, dtype=np.float64).reshape(-1)
    psi_star = np.asarray(psi_star, dtype=np.float64).reshape(-1)
    if psi.shape != psi_star.shape or psi.size == 0:
        raise ValueError(f"need equally many (> 0) ψ and ψ* values, got {psi.size} and {psi_star.size}")
    err = np.abs(psi - psi_star)
    out: dict[str, float] = {}
    for q in levels:
        if not 0 < q <= 1:
            raise ValueError(f"quantile levels must be in (0, 1], got {q}")
        key = "xi_max" if q == 1 else f"xi_q{round(100 * q):d}"
        out[key] = float(np.quantile(err, q))
    return out
