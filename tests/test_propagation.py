"""Bound propagation: relaxations, IBP, CROWN, optimised slopes, and the unrolled closed loop.

Layers: closed form (affine graphs are bounded exactly), invariants (no sampled or attacked input exceeds a
bound; CROWN ≤ IBP; optimised slopes ≤ CROWN), differential (the graph's forward pass equals the closed
loop's rollout).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torch import nn

from certify.closed_loop import ClosedLoop
from certify.propagation.crown import backward, crown_bounds, ibp_bounds, upper_bound
from certify.propagation.graph import Graph
from certify.propagation.loop import unrolled_graph
from certify.propagation.relax import default_slopes, intercepts, relax, slope_range
from certify.sequence_attack import sequence_attack

ACTS = ["tanh", "sigmoid", "relu", "clamp"]


def _apply(kind: str, x: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor) -> torch.Tensor:
    return {"tanh": torch.tanh, "sigmoid": torch.sigmoid, "relu": torch.relu}.get(
        kind, lambda v: torch.maximum(torch.minimum(v, hi), lo))(x)


@settings(max_examples=60, deadline=None)
@given(kind=st.sampled_from(ACTS), a=st.floats(-6, 6), w=st.floats(0, 8), seed=st.integers(0, 2**16),
       free_slopes=st.booleans())
def test_relaxation_lines_sandwich_the_activation(kind: str, a: float, w: float, seed: int, free_slopes: bool) -> None:
    """k_l x + b_l ≤ σ(x) ≤ k_u x + b_u on a dense grid of [l, u], for CROWN's slopes and for arbitrary ones."""
    gen = torch.Generator().manual_seed(seed)
    l = torch.tensor([a], dtype=torch.float64)
    u = l + w
    lo, hi = torch.tensor([-0.5], dtype=torch.float64), torch.tensor([1.0], dtype=torch.float64)
    k_l = k_u = None
    if free_slopes:
        top = slope_range(kind)[1]
        k_l = torch.rand(1, generator=gen, dtype=torch.float64) * top * 1.2
        k_u = torch.rand(1, generator=gen, dtype=torch.float64) * top * 1.2
    kl, bl, ku, bu = relax(kind, l, u, lo, hi, k_l, k_u)
    x = torch.linspace(float(l), float(u), 2001, dtype=torch.float64)
    y = _apply(kind, x, lo, hi)
    assert bool((kl * x + bl <= y + 1e-12).all())
    assert bool((ku * x + bu >= y - 1e-12).all())


def test_intercepts_are_tight_for_a_tangent() -> None:
    """On a convex piece (tanh on [−3, −1]) the lower line of the midpoint's slope is the tangent: it touches."""
    l, u = torch.tensor([-3.0], dtype=torch.float64), torch.tensor([-1.0], dtype=torch.float64)
    k_l, _ = default_slopes("tanh", l, u)
    b_l, _ = intercepts("tanh", k_l, l, u)
    m = torch.tensor([-2.0], dtype=torch.float64)
    assert float(torch.tanh(m) - (k_l * m + b_l)) == pytest.approx(0.0, abs=1e-12)


def _random_graph(seed: int, dims: tuple[int, ...], act: str, eps: float) -> tuple[Graph, int, int]:
    gen = torch.Generator().manual_seed(seed)
    g = Graph(2)
    x = g.input(torch.randn(2, dims[0], generator=gen, dtype=torch.float64), eps)
    inp = x
    for k in range(len(dims) - 1):
        w = torch.randn(dims[k + 1], dims[k], generator=gen, dtype=torch.float64)
        x = g.linear(x, w, torch.randn(dims[k + 1], generator=gen, dtype=torch.float64) * 0.3)
        if k < len(dims) - 2:
            x = g.act(x, act, lo=-0.7, hi=0.6) if act == "clamp" else g.act(x, act)
    return g, inp, x


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**16), act=st.sampled_from(ACTS), eps=st.floats(0.01, 1.0),
       depth=st.integers(1, 3))
def test_no_sampled_input_exceeds_the_crown_bound(seed: int, act: str, eps: float, depth: int) -> None:
    g, inp, out = _random_graph(seed, (3,) + (5,) * depth + (1,), act, eps)
    bounds = crown_bounds(g)
    ub, _ = upper_bound(g, out, bounds)
    gen = torch.Generator().manual_seed(seed + 1)
    node = g.nodes[inp]
    for _ in range(20):
        corner = torch.randint(0, 2, node.center.shape, generator=gen).to(torch.float64) * 2 - 1
        uniform = torch.rand(node.center.shape, generator=gen, dtype=torch.float64) * 2 - 1
        for d in (corner, uniform):
            val = g.evaluate({inp: node.center + eps * d})[out][:, 0]
            assert bool((val <= ub + 1e-9).all())


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**16), act=st.sampled_from(ACTS), eps=st.floats(0.01, 1.0))
def test_crown_is_never_looser_than_ibp_and_alpha_never_looser_than_crown(seed: int, act: str, eps: float) -> None:
    g, _, out = _random_graph(seed, (3, 6, 6, 1), act, eps)
    ibp = ibp_bounds(g)
    bounds = crown_bounds(g, ibp)
    crown, _ = upper_bound(g, out, bounds)
    alpha, _ = upper_bound(g, out, bounds, alpha_steps=8)
    assert bool((crown <= ibp.upper[out][:, 0] + 1e-12).all())
    assert bool((alpha <= crown + 1e-12).all())
    for j in bounds.lower:  # the intermediate intervals are inside IBP's
        assert bool((bounds.lower[j] >= ibp.lower[j] - 1e-12).all() and (bounds.upper[j] <= ibp.upper[j] + 1e-12).all())


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**16), eps=st.floats(0.0, 2.0), n_in=st.integers(1, 5), n_hidden=st.integers(1, 5))
def test_the_bound_is_exact_on_affine_graphs(seed: int, eps: float, n_in: int, n_hidden: int) -> None:
    """With no activation the backward pass is the maximum of a linear function over a box: c·x₀ + ε‖c‖₁."""
    gen = torch.Generator().manual_seed(seed)
    g = Graph(1)
    x0 = torch.randn(1, n_in, generator=gen, dtype=torch.float64)
    x = g.input(x0, eps)
    w1 = torch.randn(n_hidden, n_in, generator=gen, dtype=torch.float64)
    w2 = torch.randn(1, n_hidden, generator=gen, dtype=torch.float64)
    h = g.linear(x, w1, torch.ones(n_hidden, dtype=torch.float64))
    y = g.linear(g.add(h, g.linear(h, torch.eye(n_hidden, dtype=torch.float64))), w2)
    c = (w2 @ (2 * w1))[0]
    exact = float(x0[0] @ c + 2 * w2.sum() + eps * c.abs().sum())
    ub = backward(g, y, torch.ones(1, 1, 1, dtype=torch.float64), crown_bounds(g))
    assert float(ub) == pytest.approx(exact, rel=1e-12, abs=1e-12)


def _tiny_loop(seed: int, n: int, m: int, act: type[nn.Module], psi_input: str = "state") -> ClosedLoop:
    torch.manual_seed(seed)

    def mlp(i: int, o: int, h: int = 8, out: list[nn.Module] | None = None) -> nn.Sequential:
        return nn.Sequential(nn.Linear(i, h), act(), nn.Linear(h, o), *(out or [])).double()

    dyn = mlp(n + m, n)
    with torch.no_grad():
        dyn[-1].weight.mul_(0.3)
    return ClosedLoop(obs_mean=torch.zeros(n, dtype=torch.float64), obs_std=torch.ones(n, dtype=torch.float64),
                      obs_clip=3.0, policy_net=mlp(n, m), action_low=-torch.ones(m, dtype=torch.float64),
                      action_high=torch.ones(m, dtype=torch.float64), dynamics_residual=dyn,
                      constraint=mlp({"state": n, "state_action": n + m, "transition": 2 * n}[psi_input], 1,
                                     out=[nn.Sigmoid()]),
                      constraint_input=psi_input)


@pytest.mark.parametrize("psi_input", ["state", "state_action", "transition"])
def test_the_graph_computes_the_closed_loop(psi_input: str) -> None:
    """Differential: the unrolled graph's forward pass equals ClosedLoop.rollout (random δ), to float64 rounding,
    whatever ψ reads of a transition."""
    loop = _tiny_loop(0, 4, 2, nn.Tanh, psi_input)
    s0 = torch.randn(3, 4, dtype=torch.float64)
    T, eps = 6, 0.3
    g, obj, states = unrolled_graph(loop, s0, eps, T)
    deltas = (torch.rand(3, T, 4, dtype=torch.float64) * 2 - 1) * eps
    inputs = {j: deltas[:, int(nd.name[5:])] for j, nd in enumerate(g.nodes) if nd.name.startswith("delta")}
    vals = g.evaluate(inputs)
    traj, costs = loop.rollout(s0, deltas)
    assert torch.allclose(vals[obj][:, 0], costs.sum(1), atol=1e-12)
    assert torch.allclose(vals[states[-1]], traj[:, -1], atol=1e-12)


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 2**16), n=st.integers(2, 6), act=st.sampled_from([nn.Tanh, nn.ReLU]),
       eps=st.floats(0.001, 0.3), horizon=st.integers(1, 5),
       psi_input=st.sampled_from(["state", "state_action", "transition"]))
def test_no_sampled_or_attacked_sequence_exceeds_the_loop_certificate(seed: int, n: int, act: type[nn.Module],
                                                                     eps: float, horizon: int, psi_input: str) -> None:
    """The certificate of the unrolled loop is above every rise that sampling or the sequence attack reaches."""
    loop = _tiny_loop(seed, n, 1, act, psi_input)
    s0 = torch.randn(2, n, dtype=torch.float64, generator=torch.Generator().manual_seed(seed))
    g, obj, states = unrolled_graph(loop, s0, eps, horizon)
    ub, _ = upper_bound(g, obj, crown_bounds(g, cuts=tuple(states)), alpha_steps=5)
    nominal = loop.nominal(s0, horizon)[1].sum(1)
    cert = ub - nominal
    found = sequence_attack(loop, s0, eps, horizon, iterations=15, restarts=4, seed=seed).rise
    assert bool((found <= cert + 1e-9).all()), (found, cert)
    gen = torch.Generator().manual_seed(seed + 7)
    for _ in range(10):
        d = eps * (torch.randint(0, 2, (2, horizon, n), generator=gen).to(torch.float64) * 2 - 1)
        assert bool((loop.rise(s0, d) <= cert + 1e-9).all())


def test_sequence_attack_stays_in_the_ball_and_beats_zero() -> None:
    loop = _tiny_loop(3, 4, 2, nn.Tanh)
    s0 = torch.randn(3, 4, dtype=torch.float64)
    res = sequence_attack(loop, s0, 0.1, 5, iterations=20, restarts=4)
    assert float(res.deltas.abs().max()) <= 0.1 + 1e-15
    assert torch.allclose(loop.rise(s0, res.deltas), res.rise, atol=1e-12)  # the reported rise is the δ's
    assert bool((res.rise >= res.by_start["zero"] - 1e-15).all())
    assert set(res.best_start) <= {"zero", "greedy", "corner", "uniform"}


def test_graph_refuses_bad_input_with_a_message() -> None:
    g = Graph(1)
    with pytest.raises(ValueError, match="radius"):
        g.input(torch.zeros(1, 2, dtype=torch.float64), -1.0)
    x = g.input(torch.zeros(1, 2, dtype=torch.float64), 0.1)
    with pytest.raises(ValueError, match="unknown activation"):
        g.act(x, "gelu")
    with pytest.raises(ValueError, match="clamp needs lo and hi"):
        g.act(x, "clamp")
    with pytest.raises(ValueError, match="weight"):
        g.linear(x, torch.zeros(3, 5))
    with pytest.raises(ValueError, match="eps"):
        unrolled_graph(_tiny_loop(0, 2, 1, nn.Tanh), torch.zeros(1, 2), math.nan, 3)


def test_certificate_is_tight_at_small_eps_on_a_tiny_loop() -> None:
    """In the small-ε regime the loop is nearly linear, and the certificate is within 10% of the worst found."""
    loop = _tiny_loop(5, 3, 1, nn.Tanh)
    s0 = torch.tensor(np.random.default_rng(0).normal(size=(2, 3)), dtype=torch.float64)
    eps, T = 1e-4, 5
    g, obj, states = unrolled_graph(loop, s0, eps, T)
    cert = upper_bound(g, obj, crown_bounds(g, cuts=tuple(states)))[0] - loop.nominal(s0, T)[1].sum(1)
    found = sequence_attack(loop, s0, eps, T, iterations=30).rise
    assert bool((cert >= found - 1e-12).all())
    assert bool((cert <= 1.1 * found + 1e-9).all()), (cert, found)


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**16), eps=st.floats(0.001, 0.5), horizon=st.integers(1, 5),
       act=st.sampled_from([nn.Tanh, nn.ReLU]))
def test_stepwise_propagation_is_the_best_split_of_the_horizon(seed: int, eps: float, horizon: int,
                                                              act: type[nn.Module]) -> None:
    """propagation_rise = min over k of [CROWN of the first k steps (their own unrolled graph) + the cap of the
    rest], computed independently here; it is ≤ the whole objective's CROWN bound and the cap, and ≥ attacks."""
    from certify.certificate import CertificateConfig, propagation_rise

    loop = _tiny_loop(seed, 3, 2, act)
    s0 = torch.randn(2, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(seed))
    _, nominal = loop.nominal(s0, horizon)
    cap = loop.cost_sup() - nominal
    expected = cap.sum(1)
    for k in range(1, horizon + 1):
        g, obj, states = unrolled_graph(loop, s0, eps, k)
        ub = upper_bound(g, obj, crown_bounds(g, cuts=tuple(states)))[1]
        expected = torch.minimum(expected, ub - nominal[:, :k].sum(1) + cap[:, k:].sum(1))
    got, crown_only, _ = propagation_rise(loop, s0, eps, horizon, 0.0, CertificateConfig(stop_at_cap=0))
    assert torch.allclose(got, expected, rtol=1e-9, atol=1e-9), (got, expected)
    assert torch.equal(got, crown_only)  # no slope optimisation by default
    early, _, _ = propagation_rise(loop, s0, eps, horizon, 0.0, CertificateConfig(stop_at_cap=1))
    assert bool((early >= got - 1e-12).all()) and bool((early <= cap.sum(1) + 1e-12).all())
    found = sequence_attack(loop, s0, eps, horizon, iterations=15, restarts=4, seed=seed).rise
    assert bool((found <= early + 1e-9).all()) and bool((found <= got + 1e-9).all())


def test_backward_with_extra_terms_bounds_their_sum_in_one_pass() -> None:
    """backward(start, extra=…) bounds coeffs·x_start + Σ A·x_node and is never looser than the terms apart."""
    loop = _tiny_loop(11, 3, 1, nn.Tanh)
    s0 = torch.randn(2, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    g, obj, states = unrolled_graph(loop, s0, 0.2, 3)
    costs = list(g.nodes[obj].parents)
    b = crown_bounds(g, cuts=tuple(states))
    ones = torch.ones(2, 1, 1, dtype=torch.float64)
    together = backward(g, costs[-1], ones, b, extra={c: ones for c in costs[:-1]})[:, 0]
    apart = sum(backward(g, c, ones, b)[:, 0] for c in costs)
    whole = backward(g, obj, ones, b)[:, 0]
    assert torch.allclose(together, whole, atol=1e-12)
    assert bool((together <= apart + 1e-12).all())
    with pytest.raises(ValueError, match="before the start node"):
        backward(g, costs[0], ones, b, extra={costs[1]: ones})


def test_the_cap_stop_waits_for_its_patience_in_a_row_and_never_stops_at_the_last_step() -> None:
    """CapStop (the ``stop_at_cap`` rule of every P_k loop): a run of ``patience`` steps at the cap stops, a step
    off the cap resets the run, step T never stops (nothing is left to save) and patience 0 never stops."""
    from certify.propagation.crown import CapStop
    stop = CapStop(2, 5)
    assert [stop(k, at) for k, at in [(1, True), (2, False), (3, True), (4, True)]] == [False, False, False, True]
    stop = CapStop(2, 3)
    assert [stop(k, True) for k in (1, 2, 3)] == [False, True, False]
    stop = CapStop(1, 3)
    assert [stop(k, at) for k, at in [(1, False), (2, False), (3, True)]] == [False, False, False]
    stop = CapStop(0, 3)
    assert not any(stop(k, True) for k in (1, 2, 3))
