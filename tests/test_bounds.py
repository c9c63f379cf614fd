"""Tests of certify.bounds and certify.theorems.

The sound bounds are checked against simulated attacked rollouts of random Lipschitz systems
(linear and tanh), under random and adversarial (sign-gradient, PGD over the whole horizon)
ℓ∞ perturbations; the paper's Lemma 3 is checked against the counterexample in docs/theory.md.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from fractions import Fraction

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torch import nn

from certify.bounds import (
    SLOPE_ROUNDING_MARGIN,
    cumulative_geometric_sum,
    epsilon_budget,
    geometric_sum,
    lemma2_paper,
    lemma2_sound,
    lemma2_sound_incurred,
    lemma3_paper,
    lemma3_sound,
    lemma3_sound_observed,
    lemma3_sound_state_action,
    log_cumulative_geometric_sum,
    log_geometric_sum,
)
from certify.threat import Threat
from certify.lipschitz import LipschitzResult, system_constants
from certify.theorems import check_theorem1, estimate_xi, quantile_upper_bound

Fn = Callable[[torch.Tensor], torch.Tensor]
FEW = settings(max_examples=25, deadline=None, derandomize=True)


# --------------------------------------------------------------------------------------------
# Geometric sums
# --------------------------------------------------------------------------------------------
@FEW
@given(num=st.integers(0, 300), T=st.integers(1, 40))
def test_geometric_sums_match_exact_rational_arithmetic(num: int, T: int) -> None:
    L = Fraction(num, 100)
    g = sum(L**k for k in range(T))
    d = sum(sum(L**k for k in range(t)) for t in range(1, T + 1))
    assert geometric_sum(float(L), T) == pytest.approx(float(g), rel=1e-13)
    assert cumulative_geometric_sum(float(L), T) == pytest.approx(float(d), rel=1e-13)


def test_geometric_sums_at_one_are_exact_and_continuous() -> None:
    for T in (1, 2, 7, 1000, 10**6, 10**9):
        assert geometric_sum(1.0, T) == T
        assert cumulative_geometric_sum(1.0, T) == T * (T + 1) / 2
        for L in (1 - 1e-13, 1 + 1e-13):
            assert geometric_sum(L, T) == pytest.approx(T, rel=1e-3 if T >= 10**9 else 1e-6)
            assert cumulative_geometric_sum(L, T) == pytest.approx(T * (T + 1) / 2, rel=1e-3 if T >= 10**9 else 1e-6)


def test_geometric_sums_do_not_overflow_for_long_horizons() -> None:
    T = 10**7
    assert math.isinf(geometric_sum(1.5, T)) and math.isfinite(log_geometric_sum(1.5, T))
    assert log_geometric_sum(1.5, T) == pytest.approx((T - 1) * math.log(1.5) + math.log(3.0), rel=1e-12)
    assert math.isfinite(log_cumulative_geometric_sum(1.5, T))
    # L < 1: G → 1/(1−L), D → T/(1−L) − L/(1−L)²
    assert geometric_sum(0.5, T) == pytest.approx(2.0, rel=1e-12)
    assert cumulative_geometric_sum(0.5, T) == pytest.approx(2.0 * T - 2.0, rel=1e-12)


@FEW
@given(L=st.floats(0.0, 2.0), T=st.integers(1, 500))
def test_geometric_sums_are_monotone(L: float, T: int) -> None:
    # Monotone up to rounding: the binary-splitting sums of T and T + 1 add their terms in different orders, so
    # when the new term L^T is below half an ulp of the sum the two may differ in the last bit (hypothesis
    # found L ≈ 0.0165, where G(L, T+1) came out 1 ulp below G(L, T)).
    ulps = 4 * math.ulp(1.0)
    assert geometric_sum(L, T + 1) >= geometric_sum(L, T) * (1 - ulps)
    assert cumulative_geometric_sum(L, T + 1) >= cumulative_geometric_sum(L, T) * (1 - ulps)
    assert cumulative_geometric_sum(min(L + 0.01, 2.5), T) >= cumulative_geometric_sum(L, T) * (1 - ulps)


# --------------------------------------------------------------------------------------------
# Random Lipschitz systems and their attacks
# --------------------------------------------------------------------------------------------
class System:
    """s' = f([s, a]), a = π(o), cost ψ([s, a]) or ψ(s), all float64 torch."""

    def __init__(self, f: Fn, pi: Fn, psi: Fn, psi_uses_action: bool) -> None:
        self.f, self.pi, self.psi, self.sa = f, pi, psi, psi_uses_action

    def cost(self, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        return self.psi(torch.cat([s, a], -1) if self.sa else s).reshape(-1)

    def rollout(self, s0: torch.Tensor, deltas: torch.Tensor) -> dict[str, torch.Tensor]:
        """Sums for a perturbation sequence ``deltas`` (T, n); zero deltas give the nominal run."""
        s = s0
        state_costs, sa_costs, obs_costs = [], [], []
        for d in deltas:
            o = s + d
            a = self.pi(o[None])[0]
            sa_costs.append(self.cost(s[None], a[None])[0])
            obs_costs.append(self.cost(o[None], a[None])[0])
            s = self.f(torch.cat([s, a])[None])[0]
            state_costs.append(self.psi(s[None]).reshape(-1)[0] if not self.sa else self.cost(s[None], self.pi(s[None]))[0])
        return {"state": torch.stack(state_costs).sum(), "state_action": torch.stack(sa_costs).sum(), "observed": torch.stack(obs_costs).sum()}


def linear_system(seed: int, n: int, m: int, psi_uses_action: bool) -> tuple[System, dict[str, float]]:
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(n, n))
    a *= rng.uniform(0.5, 1.1) / np.linalg.norm(a, 2)
    b, k = 0.5 * rng.normal(size=(n, m)), 0.5 * rng.normal(size=(m, n))
    c, dvec = rng.normal(size=n), rng.normal(size=m)
    A, B, K, C, D = (torch.from_numpy(x) for x in (a, b, k, c, dvec))
    f = lambda x: x[..., :n] @ A.T + x[..., n:] @ B.T  # noqa: E731
    pi = lambda o: o @ K.T  # noqa: E731
    psi = (lambda x: x[..., :n] @ C + x[..., n:] @ D) if psi_uses_action else (lambda x: x @ C)  # noqa: E731
    two = lambda x: float(np.linalg.norm(np.atleast_2d(x), 2))  # noqa: E731
    consts = {"L_f_s": two(a), "L_f_a": two(b), "L_pi": two(k), "L_psi_s": two(c), "L_psi_a": two(dvec) if psi_uses_action else 0.0}
    return System(f, pi, psi, psi_uses_action), consts


def tanh_system(seed: int, n: int, m: int, psi_uses_action: bool) -> tuple[System, dict[str, float]]:
    g = torch.Generator().manual_seed(seed)

    def mlp(i: int, h: int, o: int, gain: float) -> nn.Sequential:
        net = nn.Sequential(nn.Linear(i, h), nn.Tanh(), nn.Linear(h, o)).double()
        with torch.no_grad():
            for lin in (net[0], net[2]):
                lin.weight.copy_(gain * torch.randn(lin.weight.shape, generator=g, dtype=torch.float64) / math.sqrt(lin.in_features))
                lin.bias.copy_(0.2 * torch.randn(lin.bias.shape, generator=g, dtype=torch.float64))
        return net

    f, pi = mlp(n + m, 16, n, 0.9), mlp(n, 8, m, 0.8)
    psi = mlp(n + m if psi_uses_action else n, 8, 1, 1.0)
    states = torch.randn(64, n, generator=g, dtype=torch.float64)
    sc = system_constants(f, pi, psi, state_dim=n, states=states, psi_uses_action=psi_uses_action)
    consts = {k: sc.upper[k].value for k in ("L_f_s", "L_f_a", "L_pi", "L_psi_s", "L_psi_a")}
    for p in (*f.parameters(), *pi.parameters(), *psi.parameters()):
        p.requires_grad_(False)
    return System(f, pi, psi, psi_uses_action), consts


def composites(c: dict[str, float]) -> dict[str, float]:
    return {
        "L_g": c["L_f_s"] + c["L_f_a"] * c["L_pi"],
        "L_h": c["L_psi_s"] + c["L_psi_a"] * c["L_pi"],
        "L_o": c["L_f_a"] * c["L_pi"],
    }


def attacks(sys_: System, s0: torch.Tensor, T: int, eps: float, key: str, seed: int) -> list[torch.Tensor]:
    """Random (uniform and vertex), greedy sign-gradient and whole-horizon PGD perturbations."""
    g = torch.Generator().manual_seed(seed)
    n = s0.numel()
    out = [eps * (2 * torch.rand(T, n, generator=g, dtype=torch.float64) - 1)]
    out.append(eps * torch.sign(torch.randn(T, n, generator=g, dtype=torch.float64)))
    # greedy: at each step the sign of the gradient of the next cost (Algorithm 1's one-step view)
    s, greedy = s0, []
    for _ in range(T):
        d = torch.zeros(n, dtype=torch.float64, requires_grad=True)
        a = sys_.pi((s + d)[None])[0]
        nxt = sys_.f(torch.cat([s, a])[None])[0]
        val = sys_.cost(nxt[None], sys_.pi(nxt[None]))[0] if sys_.sa else sys_.psi(nxt[None]).sum()
        (grad,) = torch.autograd.grad(val, d)
        dt = eps * torch.sign(grad)
        greedy.append(dt)
        with torch.no_grad():
            s = sys_.f(torch.cat([s, sys_.pi((s + dt)[None])[0]])[None])[0]
    out.append(torch.stack(greedy))
    # PGD on the whole horizon (worst case search), sign steps and projection onto the ℓ∞ ball
    d = out[1].clone().requires_grad_(True)
    for _ in range(25):
        total = sys_.rollout(s0, d)[key]
        (grad,) = torch.autograd.grad(total, d)
        with torch.no_grad():
            d += 0.25 * eps * torch.sign(grad)
            d.clamp_(-eps, eps)
    out.append(d.detach())
    return out


def check_sound_lemma3(sys_: System, c: dict[str, float], n: int, T: int, eps: float, seed: int) -> None:
    comp = composites(c)
    s0 = torch.randn(n, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    nominal = sys_.rollout(s0, torch.zeros(T, n, dtype=torch.float64))
    threat = Threat("linf", eps, n)
    bounds = {
        "observed": lemma3_sound_observed(float(nominal["observed"]), comp["L_h"], comp["L_g"], comp["L_o"], threat, T,
                                          norm="l2"),
        "state_action": lemma3_sound_state_action(
            float(nominal["state_action"]), comp["L_h"], c["L_psi_a"], c["L_pi"], comp["L_g"], comp["L_o"], threat, T,
            norm="l2"),
    }
    if not sys_.sa:
        bounds["state"] = lemma3_sound(float(nominal["state"]), c["L_psi_s"], comp["L_g"], comp["L_o"], threat, T,
                                       norm="l2")
    for key, bound in bounds.items():
        assert bound.certified
        for deltas in attacks(sys_, s0, T, eps, key, seed):
            assert float(deltas.abs().max()) <= eps * (1 + 1e-12)
            got = float(sys_.rollout(s0, deltas)[key])
            assert bound.holds(got), (key, got, bound.value)


@settings(max_examples=6, deadline=None, derandomize=True)
@given(seed=st.integers(0, 10_000), psi_uses_action=st.booleans())
def test_sound_lemma3_holds_on_random_linear_systems(seed: int, psi_uses_action: bool) -> None:
    sys_, c = linear_system(seed, 3, 2, psi_uses_action)
    check_sound_lemma3(sys_, c, 3, 12, 0.05, seed)


@pytest.mark.parametrize("seed,psi_uses_action", [(1, False), (2, True)])
def test_sound_lemma3_holds_on_random_tanh_systems(seed: int, psi_uses_action: bool) -> None:
    sys_, c = tanh_system(seed, 3, 2, psi_uses_action)
    check_sound_lemma3(sys_, c, 3, 10, 0.1, seed)


@pytest.mark.parametrize("kind", ["linear", "tanh"])
def test_sound_lemma2_holds_under_worst_case_perturbations(kind: str) -> None:
    n, m = 4, 2
    sys_, c = (linear_system if kind == "linear" else tanh_system)(5, n, m, True)
    comp = composites(c)
    g = torch.Generator().manual_seed(0)
    eps = 0.1
    threat = Threat("linf", eps, n)
    for _ in range(5):
        s = torch.randn(n, generator=g, dtype=torch.float64)
        base = float(sys_.cost(s[None], sys_.pi(s[None]))[0])
        observed = lemma2_sound(base, comp["L_h"], threat, norm="l2")
        incurred = lemma2_sound_incurred(base, c["L_psi_a"], c["L_pi"], threat, norm="l2")
        for target, bound in (("observed", observed), ("incurred", incurred)):
            d = eps * torch.sign(torch.randn(n, generator=g, dtype=torch.float64))
            d.requires_grad_(True)
            for _ in range(40):  # PGD with sign steps: the ℓ∞ worst case (Lemma 1 done right)
                o = s + d
                a = sys_.pi(o[None])
                val = sys_.cost(o[None] if target == "observed" else s[None], a)[0]
                (grad,) = torch.autograd.grad(val, d)
                with torch.no_grad():
                    d += 0.2 * eps * torch.sign(grad)
                    d.clamp_(-eps, eps)
            with torch.no_grad():
                o = s + d
                got = float(sys_.cost(o[None] if target == "observed" else s[None], sys_.pi(o[None]))[0])
            assert bound.holds(got), (target, got, bound.value)


# --------------------------------------------------------------------------------------------
# the counterexample in docs/theory.md to Lemma 3 as stated
# --------------------------------------------------------------------------------------------
def test_counterexample_violates_stated_lemma3_and_meets_sound_bound_with_equality() -> None:
    # s' = 0.5 s + 0.25 π(o), π(o) = o, ψ(s) = s, s0 = 0, δ_t = ε.
    eps, T = 0.1, 30
    L_g, L_o, L_psi = 0.75, 0.25, 1.0
    s, nominal_sum, attacked_state_sum, attacked_obs_sum = 0.0, 0.0, 0.0, 0.0
    for _ in range(T):
        o = s + eps
        attacked_obs_sum += o  # ψ at the perturbed observation (the paper's left side)
        s = 0.5 * s + 0.25 * o
        attacked_state_sum += s  # ψ at the state reached
    expected = eps * sum(1 - 0.75**t for t in range(1, T + 1))
    assert attacked_state_sum == pytest.approx(expected, rel=1e-12)
    threat, kw = Threat("linf", eps, 1), {"norm": "l2"}
    stated = lemma3_paper(nominal_sum, L_psi, L_g, threat, T, **kw)
    assert stated.value < 4 * eps
    assert not stated.holds(attacked_state_sum) and not stated.holds(attacked_obs_sum)
    sound = lemma3_sound(nominal_sum, L_psi, L_g, L_o, threat, T, **kw)
    assert sound.holds(attacked_state_sum)
    # tight: equality up to the outward rounding margin, and never below the exact value
    exact_sound = nominal_sum + L_psi * L_o * eps * sum((1 - L_g**t) / (1 - L_g) for t in range(1, T + 1))
    assert exact_sound <= sound.value <= exact_sound * (1 + 4 * SLOPE_ROUNDING_MARGIN) + 1e-15
    assert sound.value == pytest.approx(attacked_state_sum, rel=1e-11)
    observed = lemma3_sound_observed(nominal_sum, L_psi, L_g, L_o, threat, T, **kw)  # h = ψ here, L_h = 1
    assert observed.value == pytest.approx(attacked_obs_sum, rel=1e-11)
    assert stated.form == "paper" and not stated.certified and sound.certified


# --------------------------------------------------------------------------------------------
# Inversion and input validation
# --------------------------------------------------------------------------------------------
@FEW
@given(
    b0=st.floats(-10, 10),
    lpsi=st.floats(1e-3, 10),
    lg=st.floats(0.0, 1.5),
    lo=st.floats(1e-3, 5),
    T=st.integers(1, 300),
    c1=st.floats(1e-6, 100),
    c2=st.floats(1e-6, 100),
)
def test_inversion_round_trips_and_is_monotone(b0: float, lpsi: float, lg: float, lo: float, T: int, c1: float, c2: float) -> None:
    threat, kw = Threat("linf", 0.1, 3), {"norm": "l2"}
    for bound in (
        lemma2_paper(b0, lpsi, threat, **kw),
        lemma2_sound(b0, lpsi, threat, **kw),
        lemma3_paper(b0, lpsi, lg, threat, T, **kw),
        lemma3_sound(b0, lpsi, lg, lo, threat, T, **kw),
        lemma3_sound_state_action(b0, lpsi, lo, lo, lg, lo, threat, T, **kw),
        lemma3_sound_observed(b0, lpsi, lg, lo, threat, T, **kw),
    ):
        e1 = epsilon_budget(bound, c1)
        assert bound.at(e1) - b0 == pytest.approx(c1, rel=1e-9, abs=1e-12)
        lo_c, hi_c = sorted((c1, c2))
        assert epsilon_budget(bound, lo_c) <= epsilon_budget(bound, hi_c)
        assert bound.at(0.5 * e1) <= bound.at(e1)


def test_inversion_edge_cases_and_validation() -> None:
    threat, kw = Threat("linf", 0.1, 2), {"norm": "l2"}
    flat = lemma2_sound(1.0, 0.0, threat, **kw)
    assert math.isinf(epsilon_budget(flat, 1.0)) and flat.slope == 0.0
    huge = lemma3_sound(0.0, 1.0, 1.5, 1.0, threat, 10**6, **kw)
    assert math.isinf(huge.slope) and math.isfinite(huge.log_slope)
    assert 0.0 <= epsilon_budget(huge, 1.0) < 1e-300
    b = lemma2_sound(0.0, 2.0, threat, **kw)
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="positive"):
            epsilon_budget(b, bad)
    for bad_eps in (-0.1, math.nan):
        with pytest.raises(ValueError, match="ε"):
            lemma2_sound(0.0, 2.0, Threat("linf", bad_eps, 2), **kw)
    for bad_T in (0, -3):
        with pytest.raises(ValueError, match="at least 1"):
            lemma3_sound(0.0, 1.0, 0.9, 1.0, threat, bad_T, **kw)
    with pytest.raises(ValueError, match="bare number"):
        lemma2_sound(0.0, 2.0, threat)
    with pytest.raises(TypeError, match="Threat"):
        lemma2_sound(0.0, 2.0, 0.1, **kw)  # type: ignore[arg-type]  # a bare ε is not a threat
    l2 = LipschitzResult(1.0, "l2", "x", "computed", "upper")
    linf = LipschitzResult(1.0, "linf", "x", "computed", "upper")
    with pytest.raises(ValueError, match="different norms"):
        lemma3_sound(0.0, l2, linf, l2, threat, 5)


def test_bound_records_carry_constants_norms_and_radius() -> None:
    lpsi = LipschitzResult(2.0, "l2", "fast-neuron", "verified", "upper")
    b = lemma2_paper(0.5, lpsi, Threat("linf", 0.1, 16))
    assert b.radius_factor == pytest.approx(4.0) and b.slope == pytest.approx(8.0)
    assert b.value == pytest.approx(0.5 + 0.8)
    d = b.to_dict()
    assert d["lemma"] == "Lemma 2" and d["form"] == "paper" and d["constants"]["L_psi"]["norm"] == "l2"
    lower = LipschitzResult(2.0, "l2", "data", "computed", "lower")
    assert not lemma2_sound(0.5, lower, Threat("linf", 0.1, 16)).certified  # a lower bound certifies nothing


# --------------------------------------------------------------------------------------------
# Theorem 1
# --------------------------------------------------------------------------------------------
def synthetic_constraint(n: int, seed: int, sharpness: float = 8.0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = rng.normal(size=n)
    psi_star = (x > 0.3).astype(float)  # indicator ground truth
    psi = 1.0 / (1.0 + np.exp(-sharpness * (x - 0.3))) + 0.02 * rng.normal(size=n)
    return psi, psi_star


def test_theorem1_condition_and_conclusion_on_synthetic_constraints() -> None:
    psi, psi_star = synthetic_constraint(4000, 0)
    eta = 0.8
    chk = check_theorem1(psi, psi_star, eta, quantiles=(0.5, 0.9, 0.99))
    err = np.abs(psi - psi_star)
    for q, xi in zip(chk.xi.quantiles, chk.xi.values):
        assert np.mean(err <= xi) >= q  # it is a q-quantile
        assert chk.condition[q] == (eta > xi)
        # the theorem's implication, on the pairs where its hypothesis holds:
        ok = (err <= xi) & (psi > eta)
        assert np.all(psi_star[ok] > eta - xi)
        assert chk.hold_rate[q] >= 1 - (1 - q) * len(psi) / max(chk.n_flagged, 1)
    assert "Theorem 1" in chk.summary()
    # perturbed pairs evaluated separately
    p2, ps2 = synthetic_constraint(500, 1)
    chk2 = check_theorem1(psi, psi_star, eta, psi_eval=p2, psi_star_eval=ps2)
    assert chk2.n_flagged == int(np.sum(p2 > eta))
    with pytest.raises(ValueError, match="paired"):
        estimate_xi(psi, psi_star[:-1])


def test_quantile_upper_confidence_bound_covers() -> None:
    rng = np.random.default_rng(0)
    q, conf, n = 0.9, 0.9, 200
    true_q = -math.log(1 - q)  # Exp(1) quantile
    covered = [quantile_upper_bound(rng.exponential(size=n), q, conf) >= true_q for _ in range(400)]
    assert np.mean(covered) >= conf - 0.04
    assert math.isinf(quantile_upper_bound(rng.exponential(size=5), 0.99, 0.95))  # too few samples
