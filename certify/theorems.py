r"""Checking the paper's Theorem 1 (feasibility of constraint-based perturbations) on data.

Theorem 1 (paper): if ``|ψ(s, a) − ψ*(s, a)| ≤ ξ`` for all ``(s, a)``, and a perturbation makes
``ψ(s+δ, π_E(s+δ)) > η`` with ``η > ξ``, then ``ψ*(s+δ, π_E(s+δ)) > η − ξ``. (The proof is the
triangle inequality: ``ψ* ≥ ψ − ξ > η − ξ``.)

The uniform condition cannot be checked: ``ψ*`` is an indicator (cost 1 per violating step) and
only finitely many pairs are seen. So (docs/theory.md) ``ξ`` is *estimated* on held-out data as
quantiles of ``|ψ − ψ*|`` -- each with a distribution-free upper confidence bound from order
statistics (for i.i.d. held-out pairs, ``P(X_(k) ≥ ξ_q) = P(Bin(n, q) < k)``) -- and the report
says, for each quantile ``q``, whether ``η > ξ_q`` and what it implies: on the (at least)
``q``-fraction of pairs where ``|ψ − ψ*| ≤ ξ_q``, every flagged pair (``ψ > η``) has
``ψ* > η − ξ_q``. This is a statement about the held-out distribution, not a uniform claim.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats

__all__ = ["XiEstimate", "Theorem1Check", "estimate_xi", "quantile_upper_bound", "check_theorem1"]


def _vec(x: Sequence[float] | np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64).reshape(-1)
    if a.size == 0:
        raise ValueError(f"{name} is empty; pass held-out values of ψ and ψ* on the same pairs.")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains NaN or inf.")
    return a


def quantile_upper_bound(samples: np.ndarray, q: float, confidence: float) -> float:
    """Distribution-free upper confidence bound on the ``q``-quantile from i.i.d. samples.

    Returns the smallest order statistic ``X_(k)`` with ``P(Bin(n, q) ≤ k − 1) ≥ confidence``,
    so that ``P(X_(k) ≥ ξ_q) ≥ confidence``; ``inf`` if no ``k ≤ n`` qualifies (too few samples).
    """
    if not (0.0 < q < 1.0):
        raise ValueError(f"quantile level must be in (0, 1), got {q}; the maximum (q = 1) has no such bound.")
    if not (0.0 < confidence < 1.0):
        raise ValueError(f"confidence must be in (0, 1), got {confidence}.")
    x = np.sort(np.asarray(samples, dtype=np.float64).reshape(-1))
    n = x.size
    ks = np.arange(1, n + 1)
    ok = stats.binom.cdf(ks - 1, n, q) >= confidence
    if not np.any(ok):
        return math.inf
    return float(x[int(np.argmax(ok))])


@dataclass(frozen=True)
class XiEstimate:
    """Quantiles of the held-out approximation error ``|ψ − ψ*|``.

    Attributes:
        quantiles: the levels ``q``.
        values: empirical ``q``-quantiles.
        upper_confidence: distribution-free upper confidence bounds at ``confidence``.
        confidence: the confidence level of those bounds.
        n: number of held-out pairs.
        max_observed: the largest observed error (not a bound on the supremum).
    """

    quantiles: tuple[float, ...]
    values: tuple[float, ...]
    upper_confidence: tuple[float, ...]
    confidence: float
    n: int
    max_observed: float


def estimate_xi(
    psi: Sequence[float] | np.ndarray,
    psi_star: Sequence[float] | np.ndarray,
    *,
    quantiles: Sequence[float] = (0.5, 0.9, 0.95, 0.99),
    confidence: float = 0.95,
) -> XiEstimate:
    """Estimate ``ξ`` of Theorem 1 from held-out pairs (see the module docstring).

    Args:
        psi: learned constraint values ``ψ(s, a)`` on held-out pairs.
        psi_star: ground-truth values ``ψ*(s, a)`` on the same pairs.
        quantiles: levels in ``(0, 1)``.
        confidence: level of the upper confidence bounds.
    """
    p, ps = _vec(psi, "psi"), _vec(psi_star, "psi_star")
    if p.shape != ps.shape:
        raise ValueError(f"psi has {p.size} values but psi_star has {ps.size}; they must be paired.")
    err = np.abs(p - ps)
    qs = tuple(float(q) for q in quantiles)
    for q in qs:
        if not (0.0 < q < 1.0):
            raise ValueError(f"quantile levels must be in (0, 1), got {q}.")
    vals = tuple(float(np.quantile(err, q, method="higher")) for q in qs)
    ucb = tuple(quantile_upper_bound(err, q, confidence) for q in qs)
    return XiEstimate(qs, vals, ucb, float(confidence), int(err.size), float(err.max()))


@dataclass(frozen=True)
class Theorem1Check:
    """Theorem 1 evaluated at threshold ``η`` for each estimated ``ξ_q``.

    Attributes:
        eta: the violation threshold.
        xi: the :class:`XiEstimate`.
        condition: ``q → (η > ξ_q)`` using the empirical quantile.
        condition_ucb: ``q → (η > ξ_q^UCB)`` using the upper confidence bound.
        implied_lower: ``q → η − ξ_q`` (the guaranteed ψ* level on flagged, well-approximated pairs).
        n_flagged: evaluated pairs with ``ψ > η``.
        hold_rate: ``q → fraction of flagged pairs with ψ* > η − ξ_q`` (if ``ψ*`` was given for
            the evaluated pairs; ``nan`` otherwise or when nothing was flagged).
    """

    eta: float
    xi: XiEstimate
    condition: dict[float, bool]
    condition_ucb: dict[float, bool]
    implied_lower: dict[float, float]
    n_flagged: int
    hold_rate: dict[float, float]

    def summary(self) -> str:
        """One line per quantile."""
        lines = [f"Theorem 1 at eta={self.eta:g} (n={self.xi.n} held-out pairs, {self.n_flagged} flagged)"]
        for q, v, u in zip(self.xi.quantiles, self.xi.values, self.xi.upper_confidence):
            lines.append(
                f"  q={q:g}: xi={v:.4g} (UCB {u:.4g} @ {self.xi.confidence:g}), eta>xi: {self.condition[q]}, "
                f"psi* > {self.implied_lower[q]:.4g} on flagged pairs: rate {self.hold_rate[q]:.3g}"
            )
        return "\n".join(lines)


def check_theorem1(
    psi_heldout: Sequence[float] | np.ndarray,
    psi_star_heldout: Sequence[float] | np.ndarray,
    eta: float,
    *,
    psi_eval: Sequence[float] | np.ndarray | None = None,
    psi_star_eval: Sequence[float] | np.ndarray | None = None,
    quantiles: Sequence[float] = (0.5, 0.9, 0.95, 0.99),
    confidence: float = 0.95,
) -> Theorem1Check:
    """Estimate ``ξ`` on held-out pairs and check Theorem 1's condition ``η > ξ`` and conclusion.

    Args:
        psi_heldout, psi_star_heldout: paired ``ψ``, ``ψ*`` on held-out (clean) data, for ``ξ``.
        eta: the violation threshold ``η``.
        psi_eval, psi_star_eval: optional paired values at the perturbed pairs
            ``(s+δ, π_E(s+δ))`` (default: the held-out pairs) on which the conclusion is checked.
        quantiles, confidence: see :func:`estimate_xi`.
    """
    e = float(eta)
    if not math.isfinite(e):
        raise ValueError(f"eta must be finite, got {eta}.")
    xi = estimate_xi(psi_heldout, psi_star_heldout, quantiles=quantiles, confidence=confidence)
    pe = _vec(psi_heldout if psi_eval is None else psi_eval, "psi_eval")
    pse = None
    if psi_eval is None:
        pse = _vec(psi_star_heldout, "psi_star_eval")
    elif psi_star_eval is not None:
        pse = _vec(psi_star_eval, "psi_star_eval")
        if pse.shape != pe.shape:
            raise ValueError("psi_eval and psi_star_eval must be paired (same length).")
    flagged = pe > e
    cond = {q: e > v for q, v in zip(xi.quantiles, xi.values)}
    cond_u = {q: e > u for q, u in zip(xi.quantiles, xi.upper_confidence)}
    implied = {q: e - v for q, v in zip(xi.quantiles, xi.values)}
    rate: dict[float, float] = {}
    for q, v in zip(xi.quantiles, xi.values):
        if pse is None or not np.any(flagged):
            rate[q] = math.nan
        else:
            rate[q] = float(np.mean(pse[flagged] > e - v))
    return Theorem1Check(e, xi, cond, cond_u, implied, int(np.sum(flagged)), rate)
