"""Difference graphs: the planes of σ(r + x) − σ(r), the graph beside its copy, and the set bound built on them.

Layers: closed form (σ' ranges; a point reference gives the plain relaxation shifted by σ(r)); invariants (no
sampled (x, r) leaves the planes or the interval; no sampled input and move exceeds a CROWN bound of a
difference node); differential (the difference nodes' forward values are G(x + Δx) − G(x) to round-off; the set
bound over a box holds for the sampled rises from its states, and at a point it is the per-state bound's).
"""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torch import nn

from certify.app import store
from certify.bridge import initial_states
from certify.certificate import CertificateConfig, found_rise, propagation_rise
from certify.closed_loop import ClosedLoop
from certify.propagation.crown import crown_bounds
from certify.propagation.difference import difference_graph
from certify.propagation.graph import Graph, act_interval
from certify.propagation.relax import derivative_range, relax, relax_difference

ACTS = ["tanh", "sigmoid", "relu", "clamp"]
LO, HI = torch.tensor([-0.5], dtype=torch.float64), torch.tensor([1.0], dtype=torch.float64)


def _sigma(kind: str, x: torch.Tensor) -> torch.Tensor:
    return {"tanh": torch.tanh, "sigmoid": torch.sigmoid, "relu": torch.relu}.get(
        kind, lambda v: torch.maximum(torch.minimum(v, HI), LO))(x)


@pytest.mark.parametrize("kind, a, b, expected", [
    ("tanh", -1.0, 2.0, (1 - math.tanh(2.0) ** 2, 1.0)),                    # 0 inside: the top is σ'(0) = 1
    ("tanh", 0.5, 1.5, (1 - math.tanh(1.5) ** 2, 1 - math.tanh(0.5) ** 2)),  # right of 0: decreasing
    ("sigmoid", -3.0, -1.0, (0.25 / math.cosh(1.5) ** 2, 0.25 / math.cosh(0.5) ** 2)),
    ("clamp", -0.2, 0.8, (1.0, 1.0)),                                      # inside the linear part
    ("clamp", 0.5, 1.5, (0.0, 1.0)),                                       # crosses the upper limit
    ("clamp", 1.2, 3.0, (0.0, 0.0)),                                       # flat
    ("relu", -2.0, -1.0, (0.0, 0.0)),
])
def test_derivative_range_in_closed_form(kind: str, a: float, b: float, expected: tuple[float, float]) -> None:
    s_lo, s_hi = derivative_range(kind, torch.tensor([a], dtype=torch.float64), torch.tensor([b], dtype=torch.float64),
                                  LO, HI)
    assert (float(s_lo), float(s_hi)) == pytest.approx(expected, rel=1e-12, abs=1e-15)


@settings(max_examples=80, deadline=None)
@given(kind=st.sampled_from(ACTS), r0=st.floats(-5, 5), rw=st.floats(0, 4), x0=st.floats(-0.5, 0.2),
       xw=st.floats(0, 0.6), seed=st.integers(0, 2 ** 16))
def test_difference_planes_and_interval_hold_for_every_reference_and_move(kind: str, r0: float, rw: float, x0: float,
                                                                          xw: float, seed: int) -> None:
    """k_l x + c_l r + b_l ≤ σ(r + x) − σ(r) ≤ k_u x + c_u r + b_u, and the node's interval holds, on a dense sample
    of [l, u] × [r_l, r_u] (its corners included)."""
    gen = torch.Generator().manual_seed(seed)
    r_l, l = torch.tensor([r0], dtype=torch.float64), torch.tensor([x0], dtype=torch.float64)
    r_u, u = r_l + rw, l + xw
    k_l, c_l, b_l, k_u, c_u, b_u = relax_difference(kind, l, u, r_l, r_u, LO, HI)
    x = torch.cat([torch.stack([l, l, u, u])[:, 0], l + (u - l) * torch.rand(3000, generator=gen, dtype=torch.float64)])
    r = torch.cat([torch.stack([r_l, r_u, r_l, r_u])[:, 0], r_l + (r_u - r_l) * torch.rand(3000, generator=gen,
                                                                                         dtype=torch.float64)])
    d = _sigma(kind, r + x) - _sigma(kind, r)
    assert bool((k_l * x + c_l * r + b_l <= d + 1e-12).all())
    assert bool((k_u * x + c_u * r + b_u >= d - 1e-12).all())
    g = Graph(1)
    move, ref = g.input(torch.zeros(1, 1)), g.input(torch.zeros(1, 1))
    node = g.nodes[g.difference(move, ref, kind, LO, HI)]
    i_lo, i_hi = act_interval(node, l, u, (r_l, r_u))
    assert bool((i_lo <= d + 1e-12).all()) and bool((i_hi >= d - 1e-12).all())


def test_a_point_reference_gives_the_plain_relaxation_shifted_by_sigma_r() -> None:
    """With r fixed, σ(r + x) − σ(r) is σ on [r + l, r + u] shifted: the upper plane at the interval's middle is
    no higher than the plain relaxation's line there (the decoupled intercept is exact)."""
    r = torch.tensor([0.7], dtype=torch.float64)
    l, u = torch.tensor([-0.4], dtype=torch.float64), torch.tensor([0.3], dtype=torch.float64)
    k_l, c_l, b_l, k_u, c_u, b_u = relax_difference("tanh", l, u, r, r)
    pk_l, pb_l, pk_u, pb_u = relax("tanh", r + l, r + u)
    mid = 0.5 * (l + u)
    plain_up = pk_u * (r + mid) + pb_u - torch.tanh(r)
    plain_dn = pk_l * (r + mid) + pb_l - torch.tanh(r)
    assert float(k_u * mid + c_u * r + b_u) <= float(plain_up) + 1e-12
    assert float(k_l * mid + c_l * r + b_l) >= float(plain_dn) - 1e-12


def _mlp_graph(seed: int, width: int, radius: float, move: float) -> tuple[Graph, int, int]:
    torch.manual_seed(seed)
    net = nn.Sequential(nn.Linear(3, width), nn.Tanh(), nn.Linear(width, width), nn.Sigmoid(), nn.Linear(width, 2))
    g = Graph(2)
    x = g.input(torch.randn(2, 3, dtype=torch.float64), radius, name="x")
    d = g.input(torch.zeros(2, 3, dtype=torch.float64), move, name="delta")
    h = g.act(g.add(x, d), "clamp", -1.0, 1.0)
    return g, g.sequential(h, net.double(), name="net"), d


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2 ** 16), radius=st.floats(0.0, 1.0), move=st.floats(1e-4, 0.2))
def test_difference_nodes_compute_the_change_and_their_bounds_hold(seed: int, radius: float, move: float) -> None:
    """Differential: the Δ nodes' forward values are G(x + Δ) − G(x) (to 1e-12), node for node; invariant: CROWN's
    interval of every Δ node holds them, for inputs x anywhere in G's box and moves anywhere in theirs."""
    g, out, d = _mlp_graph(seed, 6, radius, move)
    graph, same, delta = difference_graph(g, {d})
    bounds = crown_bounds(graph, cuts=(delta[out],))
    gen = torch.Generator().manual_seed(seed)
    x_node = g.nodes[0]
    for _ in range(20):
        x = x_node.center + radius * (2 * torch.rand(2, 3, generator=gen, dtype=torch.float64) - 1)
        dx = move * (2 * torch.rand(2, 3, generator=gen, dtype=torch.float64) - 1)
        clean = g.evaluate({0: x, d: torch.zeros_like(dx)})
        moved = g.evaluate({0: x, d: dx})
        vals = graph.evaluate({same[0]: x, delta[d]: dx})
        for j in range(len(g)):
            assert torch.allclose(vals[delta[j]], moved[j] - clean[j], atol=1e-12, rtol=0)
        v = vals[delta[out]]
        assert bool((v >= bounds.lower[delta[out]] - 1e-10).all() and (v <= bounds.upper[delta[out]] + 1e-10).all())


def test_the_difference_bound_is_tighter_than_bounding_the_two_runs_apart() -> None:
    """On a wide box and a small move, the bound of the change of an output from the difference graph is below the
    bound from the two runs bounded apart (upper of G(x + Δ) minus lower of G(x)): the point of the construction."""
    g, out, d = _mlp_graph(3, 16, 0.5, 1e-3)
    graph, same, delta = difference_graph(g, {d})
    moved = Graph(2)
    xm = moved.input(g.nodes[0].center, 0.5)
    dm = moved.input(torch.zeros(2, 3, dtype=torch.float64), 1e-3)
    hm = moved.act(moved.add(xm, dm), "clamp", -1.0, 1.0)
    torch.manual_seed(3)
    net = nn.Sequential(nn.Linear(3, 16), nn.Tanh(), nn.Linear(16, 16), nn.Sigmoid(), nn.Linear(16, 2)).double()
    om = moved.sequential(hm, net)
    apart = crown_bounds(moved, cuts=(om,))
    together = crown_bounds(graph, cuts=(delta[out],))
    width_apart = float((apart.upper[om][:, 0] - apart.lower[om][:, 0]).max())    # ≥ the bound of the change
    assert float(together.upper[delta[out]][:, 0].max()) < 0.1 * width_apart


# -- the rise on the shipped loops ---------------------------------------------------------------------------------

def _loop(env: str) -> ClosedLoop:
    return ClosedLoop.from_models(*(store.load_role(env, r) for r in ("expert", "dynamics", "constraint")))


@pytest.mark.parametrize("env, eps, horizon, disturbance", [("ball_circle", 1e-3, 6, 0.0), ("ant_velocity", 3e-3, 4, 0.0),
                                                            ("ball_run", 1e-3, 1, 0.0), ("ball_circle", 1e-3, 3, 1e-3)])
def test_the_difference_propagation_holds_and_is_capped(env: str, eps: float, horizon: int, disturbance: float) -> None:
    """Invariant: found ≤ the difference-graph certificate ≤ the trivial cap, per state, with and without a
    disturbance (every sampled perturbation and disturbance sequence's rise lies below it), and T = 1 works."""
    loop = _loop(env)
    s0 = initial_states(env, range(3))
    config = CertificateConfig(threads=1, difference=True)
    bound = propagation_rise(loop, s0, eps, horizon, disturbance, config)[0]
    assert bool((bound <= loop.trivial_cap(s0, horizon) + 1e-9).all())
    assert bool((found_rise(loop, s0, eps, horizon, CertificateConfig(threads=1)) <= bound + 1e-12).all())
    gen = torch.Generator().manual_seed(0)
    B, n = s0.shape
    d = eps * (2 * torch.rand(64, B, horizon, n, generator=gen, dtype=torch.float64) - 1).sign()
    w = disturbance * (2 * torch.rand(64, B, horizon, n, generator=gen, dtype=torch.float64) - 1)
    for i in range(64):
        rise = loop.rise(s0, d[i], w[i] if disturbance > 0 else None)
        assert bool((rise <= bound + 1e-12).all())


def test_the_difference_propagation_refuses_what_it_does_not_combine_with() -> None:
    with pytest.raises(ValueError, match="no alpha_steps"):
        CertificateConfig(difference=True, alpha_steps=5)
    assert CertificateConfig(difference=True, split_budget=10.0).split_budget == 10.0   # its leaves so bounded
