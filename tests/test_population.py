"""The statement over the initial-state distribution: the Clopper–Pearson bound by its definition, the share of
certified states, the population budget against its closed form, and ``certify bound --target-cost`` /
``certify budget --quantile`` end to end."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import binom, binomtest

from certify.app.cli import cli
from certify.app.plots import plot_certificates
from certify.certifier import CertifiedBudget, CertifiedRise
from certify.population import (clopper_pearson_lower, least_successes, population_budget, population_statement,
                                state_quantiles)
from certify.threat import Threat

counts = st.integers(1, 300).flatmap(lambda n: st.tuples(st.integers(0, n), st.just(n)))
confidences = st.floats(0.5, 0.999)


@pytest.mark.parametrize("n", [1, 8, 64, 1000])
@pytest.mark.parametrize("confidence", [0.9, 0.95, 0.99])
def test_all_successes_give_beta_to_the_one_over_n(n: int, confidence: float) -> None:
    assert clopper_pearson_lower(n, n, confidence) == pytest.approx((1 - confidence) ** (1 / n), rel=1e-12)
    assert clopper_pearson_lower(0, n, confidence) == 0.0


@settings(max_examples=60, deadline=None)
@given(counts, confidences)
def test_it_is_scipys_exact_one_sided_interval(kn: tuple[int, int], confidence: float) -> None:
    k, n = kn
    low = binomtest(k, n, alternative="greater").proportion_ci(confidence_level=confidence, method="exact").low
    assert clopper_pearson_lower(k, n, confidence) == pytest.approx(low, abs=1e-9)


@settings(max_examples=60, deadline=None)
@given(counts, confidences)
def test_it_is_the_p_at_which_k_or_more_successes_have_probability_beta(kn: tuple[int, int],
                                                                       confidence: float) -> None:
    """The definition: L solves P_L(X ≥ k) = β (k ≥ 1), and is monotone in k and at most the share."""
    k, n = kn
    low = clopper_pearson_lower(k, n, confidence)
    assert 0.0 <= low <= k / n
    if k >= 1:
        assert binom.sf(k - 1, n, low) == pytest.approx(1 - confidence, abs=1e-7)
    if k < n:
        assert clopper_pearson_lower(k + 1, n, confidence) > low


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 400), st.floats(0.05, 0.99), confidences)
def test_least_successes_is_the_least_k_whose_bound_reaches_q(n: int, q: float, confidence: float) -> None:
    k = least_successes(n, q, confidence)
    if k is None:
        assert clopper_pearson_lower(n, n, confidence) < q
    else:
        assert clopper_pearson_lower(k, n, confidence) >= q
        assert k == 0 or clopper_pearson_lower(k - 1, n, confidence) < q


def test_a_statement_counts_the_states_at_or_below_the_target() -> None:
    s = population_statement([0.1, 0.5, 0.5, 2.0], 0.5, 0.9)
    assert (s.states, s.certified_states, s.certified_share) == (4, 3, 0.75)
    assert s.share_lower_bound == pytest.approx(clopper_pearson_lower(3, 4, 0.9))
    assert state_quantiles([3.0, 1.0, 2.0, 4.0]) == {"0.5": 3.0, "0.9": 4.0, "0.95": 4.0, "1": 4.0}


@pytest.mark.parametrize("bad", [dict(certified=[], target=1.0), dict(certified=[math.nan], target=1.0),
                                 dict(certified=[1.0], target=0.0), dict(certified=[1.0], target=1.0, confidence=1.0)])
def test_a_statement_refuses_what_it_cannot_count(bad: dict) -> None:
    with pytest.raises(ValueError):
        population_statement(**bad)


class LinearStates:
    """A certifier whose certificate of state i is a_i·ε: the population budget is C / a_(k), k = k_q."""

    name, dim = "linear", 3

    def __init__(self, slopes: list[float]) -> None:
        self.slopes = slopes

    def rise(self, threat: Threat, horizon: int) -> CertifiedRise:
        per = tuple(a * threat.eps for a in self.slopes)
        return CertifiedRise(self.name, threat, horizon, max(per), True, per)

    def budget(self, target: float, horizon: int, norm: str = "linf") -> CertifiedBudget:
        return CertifiedBudget(self.name, target, horizon, norm, target / max(self.slopes))


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(0.1, 1e4), min_size=30, max_size=80), st.floats(0.3, 0.9))
def test_the_population_budget_is_c_over_the_kth_smallest_slope(slopes: list[float], q: float) -> None:
    cert, target, confidence = LinearStates(slopes), 0.5, 0.9
    k = least_successes(len(slopes), q, confidence)
    r = population_budget(cert, target, 5, q, confidence, len(slopes), cert.budget(target, 5).eps_star, rel_tol=0.1)
    if k is None:
        assert r["eps"] == 0.0 and "reason" in r
        return
    exact = target / sorted(slopes)[k - 1]
    assert exact / 1.1 <= r["eps"] * (1 + 1e-12) and r["eps"] <= exact * (1 + 1e-12)  # met, and to rel_tol
    assert sum(a * r["eps"] <= target for a in slopes) >= k


def test_too_few_states_cannot_state_a_high_quantile() -> None:
    r = population_budget(LinearStates([1.0] * 8), 0.5, 5, 0.9, 0.95, 8, 0.5)
    assert r["eps"] == 0.0 and "at least 29" in r["reason"]  # 0.05^(1/N) ≥ 0.9 needs N ≥ 29


def test_the_plot_draws_the_cdf_across_states(tmp_path: Path) -> None:
    rows = [{"method": m, "eps": 0.01, "horizon": 2, "certified_rise": 0.3, "observed_rise_model": 0.1,
             "trivial_cap": 1.0} for m in ("propagation", "trivial")]
    pop = [{"method": "propagation", "eps": 0.01, "horizon": 2, "target": 0.2,
            "per_state": {"certified": [0.0, 0.1, 0.3], "found": [0.0, 0.05, 0.1]}}]
    path = plot_certificates({"env": "toy", "horizons": [2], "certificates": rows, "population": pop},
                             tmp_path / "p.png")
    assert path.read_bytes().startswith(b"\x89PNG") and path.stat().st_size > 2000


TINY = ["--env", "ball_circle", "--episodes", "4", "--upper-bound", "product"]


def _run(args: list[str]) -> dict:
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


@pytest.mark.slow
def test_bound_states_the_share_over_the_initial_distribution() -> None:
    r = _run(["bound", *TINY, "--eps", "0.001,0.01", "--horizon", "2", "--target-cost", "0.003",
              "--confidence", "0.9", "--no-answer", "--json"])
    pop = r["population"]
    episodic = {c["method"] for c in r["certificates"] if c["horizon"] == 2}
    assert {(p["method"], p["eps"]) for p in pop} == {(m, e) for m in episodic for e in (0.001, 0.01)}
    for p in pop:
        row = next(c for c in r["certificates"] if (c["method"], c["eps"], c["horizon"]) ==
                   (p["method"], p["eps"], p["horizon"]))
        per = np.asarray(p["per_state"]["certified"])
        assert p["states"] == 4 and p["confidence"] == 0.9 and p["target"] == 0.003
        assert p["certified_states"] == int((per <= 0.003).sum())
        assert p["share_lower_bound"] == pytest.approx(clopper_pearson_lower(p["certified_states"], 4, 0.9))
        assert max(per) == pytest.approx(row["certified_rise"])  # the row's rise is its worst state
        assert p["quantiles"]["certified"]["1"] == pytest.approx(row["certified_rise"])
        assert all(f <= c + 1e-9 for f, c in zip(p["per_state"]["found"], per))  # sound on f̂, per state
    prop = {p["eps"]: p for p in pop if p["method"] == "propagation"}
    assert prop[0.001]["certified_states"] == 4 and prop[0.01]["certified_states"] < 4


@pytest.mark.slow
def test_budget_quantile_is_at_least_the_all_states_budget() -> None:
    r = _run(["budget", *TINY, "--target-cost", "0.003", "--horizon", "2", "--quantile", "0.2", "--json"])
    pb = r["population_budget"]["propagation"]
    assert pb["needed_states"] == least_successes(4, 0.2, 0.95) and pb["eps"] >= r["eps_star"]["propagation"]
    assert all(e["certified_states"] >= pb["needed_states"] for e in pb["evaluations"] if e["eps"] <= pb["eps"])
    assert r["population_budget"]["trivial"]["eps"] == 0.0 or r["population_budget"]["trivial"]["eps_infinite"]
