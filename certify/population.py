"""Statements about the policy over the env's initial-state distribution, from certificates of sampled states.

N initial states s_0^1 … s_0^N are drawn independently from the env's reset distribution (``reset(seed=i)``).
A certificate B(s_0) of each (any certifier of :mod:`certify.certifier`) says that no admissible perturbation
sequence raises Σψ by more than B(s_0) on the learned loop.  With k of the N certificates ≤ C, the share
p = P_{s_0}(B(s_0) ≤ C) of the whole distribution is at least the one-sided Clopper–Pearson bound
(Clopper and Pearson 1934)

    L(k, N, β) = Beta⁻¹(β; k, N − k + 1)      (0 for k = 0),

with probability ≥ 1 − β over the draw of the states (:func:`clopper_pearson_lower`).  Since B(s_0) ≤ C implies
that the true worst rise from s_0 is ≤ C, L is also a lower bound of the share of initial states whose worst
rise on the learned loop is ≤ C.

The budget of a quantile q (:func:`population_budget`): the largest ε at which L ≥ q, i.e. at which at least
k_q = min{k : L(k, N, β) ≥ q} of the N certificates are ≤ C.  The statement "the share of initial states whose
worst rise at ε̂ is ≤ C is ≥ q, with probability ≥ 1 − β" holds for this data-dependent ε̂ too: the worst rise
of one state is non-decreasing in ε (nested boxes), so each state has a threshold ε_i above which its worst
rise exceeds C; k_q certified states at ε̂ put ε̂ below the k_q-th largest threshold, and the share of
thresholds above that order statistic is ≥ q with probability ≥ 1 − β by the same binomial tail that defines
L (the distribution-free bound of a quantile by an order statistic).  ``docs/certificates.md``, "Over the
initial-state distribution", states the assumption (independent draws) and what it does not cover.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy.stats import beta as beta_dist

from certify.certificate import check_target, geometric_bisection
from certify.certifier import Certifier
from certify.threat import Threat

__all__ = ["clopper_pearson_lower", "least_successes", "check_confidence", "PopulationStatement",
           "population_statement", "state_quantiles", "population_budget", "QUANTILES"]

#: The per-state quantiles a population entry reports of the certified and found rises.
QUANTILES: tuple[float, ...] = (0.5, 0.9, 0.95, 1.0)


def check_confidence(confidence: float) -> float:
    """A confidence level 1 − β in (0, 1), as a float.

    Raises:
        ValueError: otherwise, with an example.
    """
    c = float(confidence)
    if not (0.0 < c < 1.0):
        raise ValueError(f"the confidence 1 − β must be in (0, 1), got {confidence}; e.g. --confidence 0.95")
    return c


def _check_counts(successes: int, trials: int) -> tuple[int, int]:
    k, n = int(successes), int(trials)
    if k != successes or n != trials or n < 1 or not (0 <= k <= n):
        raise ValueError(f"need integers 0 <= successes <= trials, trials >= 1; got {successes} of {trials}")
    return k, n


def clopper_pearson_lower(successes: int, trials: int, confidence: float) -> float:
    """The one-sided Clopper–Pearson lower bound of a binomial proportion.

    The L with P(p ≥ L) ≥ ``confidence`` for every p: the β-quantile of Beta(k, N − k + 1), β = 1 − confidence,
    and 0 for k = 0.  For k = N it is β^(1/N) in closed form.

    Args:
        successes: k, the states whose certificate is ≤ C.
        trials: N, the states drawn.
        confidence: 1 − β.

    Raises:
        ValueError: for counts that are not 0 ≤ k ≤ N, N ≥ 1, or a confidence outside (0, 1).
    """
    k, n = _check_counts(successes, trials)
    b = 1.0 - check_confidence(confidence)
    if k == 0:
        return 0.0
    if k == n:
        return float(b ** (1.0 / n))
    return float(beta_dist.ppf(b, k, n - k + 1))


def least_successes(trials: int, quantile: float, confidence: float) -> int | None:
    """k_q = min{k : L(k, N, β) ≥ q}, the certified states a lower bound ≥ ``quantile`` needs (``None``: even
    k = N does not give it, which happens when β^(1/N) < q, i.e. N < ln β / ln q).

    Raises:
        ValueError: for N < 1, a quantile outside (0, 1) or a confidence outside (0, 1).
    """
    n = _check_counts(0, trials)[1]
    q = float(quantile)
    if not (0.0 < q < 1.0):
        raise ValueError(f"the quantile q must be in (0, 1), got {quantile}; e.g. --quantile 0.9")
    if clopper_pearson_lower(n, n, confidence) < q:
        return None
    lo, hi = 0, n  # L(lo) < q <= L(hi); L is increasing in k
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if clopper_pearson_lower(mid, n, confidence) >= q else (mid, hi)
    return hi


@dataclasses.dataclass(frozen=True)
class PopulationStatement:
    """The share of sampled initial states certified ≤ C and its lower bound over the distribution.

    Attributes:
        target: C.
        states: N.
        certified_states: k, the states whose certificate is ≤ C.
        certified_share: k / N.
        share_lower_bound: L(k, N, β) (:func:`clopper_pearson_lower`).
        confidence: 1 − β.
    """

    target: float
    states: int
    certified_states: int
    certified_share: float
    share_lower_bound: float
    confidence: float

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def population_statement(certified: Sequence[float] | np.ndarray, target: float,
                         confidence: float = 0.95) -> PopulationStatement:
    """The statement of per-state certificates ``certified`` (one per independently drawn state) at target C.

    Raises:
        ValueError: for no states, a NaN certificate, a bad target or confidence.
    """
    values = np.asarray(certified, dtype=np.float64).reshape(-1)
    if values.size == 0 or np.isnan(values).any():
        raise ValueError(f"need one certificate (a number, not NaN) per initial state, got {values.tolist()}")
    c = check_target(target)
    k = int((values <= c).sum())
    return PopulationStatement(c, int(values.size), k, k / values.size,
                               clopper_pearson_lower(k, int(values.size), confidence), check_confidence(confidence))


def state_quantiles(values: Sequence[float] | np.ndarray, quantiles: Sequence[float] = QUANTILES) -> dict[str, float]:
    """The empirical quantiles of per-state values (``"0.5"``, …, ``"1"``: the largest), NaNs left out."""
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    v = v[~np.isnan(v)]
    return {f"{q:g}": (float(np.quantile(v, q, method="higher")) if v.size else math.nan) for q in quantiles}


def _certified_count(certifier: Certifier, eps: float, horizon: int, target: float, states: int) -> int:
    answer = certifier.rise(Threat("linf", eps, certifier.dim), horizon)
    per = answer.per_state if answer.per_state is not None else (answer.rise,) * states
    if len(per) != states:
        raise ValueError(f"{certifier.name} answered for {len(per)} initial states, not the {states} asked about")
    return int(sum(v <= target for v in per))


def population_budget(certifier: Certifier, target: float, horizon: int, quantile: float, confidence: float,
                      states: int, start: float, eps_max: float = 10.0, rel_tol: float = 0.25) -> dict[str, Any]:
    """The largest ε (to ``rel_tol``) at which ``certifier``'s share lower bound at C stays ≥ ``quantile``.

    Bisection in log-ε on "at least k_q of the ``states`` certificates are ≤ C" (:func:`least_successes`),
    from ``start``, the certifier's budget for every state (ε*(C), at which all N, hence k_q, are certified).

    Returns:
        ``eps`` (``inf`` if ``start`` is; ``eps_max`` with ``reached_eps_max`` if still met there; 0 with a
        ``reason`` if N states cannot give the bound), ``needed_states`` k_q, the bracket and the evaluations.
    """
    need = least_successes(states, quantile, confidence)
    base = {"quantile": float(quantile), "confidence": float(confidence), "states": int(states), "needed_states": need}
    if need is None:
        n_min = math.ceil(math.log(1 - confidence) / math.log(quantile))
        return {**base, "eps": 0.0, "reason": f"{states} states cannot give a lower bound ≥ {quantile:g} at "
                                              f"confidence {confidence:g}; certify at least {n_min} (--episodes)"}
    if math.isinf(start):
        return {**base, "eps": math.inf, "reason": "the certificate is ≤ C for every state at every ε"}
    evals: list[dict[str, float]] = []

    def ok(eps: float) -> bool:
        count = _certified_count(certifier, eps, horizon, target, states)
        evals.append({"eps": eps, "certified_states": count})
        return count >= need

    lo, hi = float(start), math.inf
    if lo > 0:
        hi = 2 * lo
        while hi <= eps_max and ok(hi):
            lo, hi = hi, 2 * hi
    else:  # from the largest ε searched down, by quarters, to the first one met
        probe = eps_max
        while probe > 1e-9 and not ok(probe):
            hi, probe = probe, probe / 4
        if probe <= 1e-9:
            return {**base, "eps": 0.0, "bracket": [0.0, hi], "evaluations": evals}
        lo = probe
    if hi > eps_max:
        return {**base, "eps": lo, "reached_eps_max": True, "bracket": [lo, math.inf], "evaluations": evals}
    lo, hi = geometric_bisection(ok, lo, hi, rel_tol)
    return {**base, "eps": lo, "bracket": [lo, hi], "evaluations": evals}
