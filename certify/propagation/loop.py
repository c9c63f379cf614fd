"""The closed loop of :mod:`certify.closed_loop`, unrolled over T steps into one bound-propagation graph.

Inputs: s_0 (a constant per batch element), δ_0 … δ_{T−1} ∈ B∞(ε) and, for the bridged certificate,
w_0 … w_{T−1} ∈ B∞(r).  Each step is, node by node,

    o_t = s_t + δ_t
    z_t = clamp((o_t − μ)/σ, −c, c)                  (the policy's normalisation and clip)
    a_t = clamp(MLP_π(z_t), a_low, a_high)            (the deployed action)
    s_{t+1} = s_t + R(W_s s_t + W_a a_t + b, …) + w_t (f̂'s residual form; its first layer split by input)
    c_t = ψ(x_t)                                      (Linear/Tanh …, Linear, Sigmoid)

where x_t is s_{t+1}, (s_t, a_t) or (s_t, s_{t+1}) as the loop's ``constraint_input`` says (ψ's first layer
split by input, as f̂'s is), and the objective node is Σ_t c_t: one scalar of the whole unrolled graph, so that a bound on it keeps
the cancellations across steps that per-step bounds added afterwards would lose.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from attacks.base import check_eps
from certify.closed_loop import ClosedLoop
from certify.propagation.graph import Graph

__all__ = ["unrolled_graph"]


def unrolled_graph(loop: ClosedLoop, s0: Tensor, eps: float, horizon: int,
                   disturbance: Tensor | float = 0.0, delta_boxes: tuple[Tensor, Tensor] | None = None
                   ) -> tuple[Graph, int, list[int]]:
    """The graph of Σ_{t=0..T−1} ψ(x_t) over the unrolled loop (x_t = s_{t+1} for a state ψ).

    Args:
        loop: the closed loop.
        s0: initial states ``(B, n)``; the graph lies on their device (the loop's must be the same).
        eps: the ℓ∞ radius of every δ_t (≥ 0).
        horizon: T ≥ 1.
        disturbance: the ℓ∞ radius of every w_t, a scalar or per coordinate ``(n,)`` (0: no w node).
        delta_boxes: optional ``(centers, radii)`` of shape ``(B, T, n)`` replacing the boxes ``0 ± ε`` of the
            δ_t (sub-boxes of them, for input splitting); ``eps`` is then only checked.

    Returns:
        ``(graph, objective, states)``: the objective node (``(B, 1)``) and the nodes of s_1 … s_T.
    """
    eps = check_eps(eps)
    if int(horizon) < 1:
        raise ValueError(f"horizon must be >= 1, got {horizon}")
    s0 = torch.as_tensor(s0, dtype=torch.float64)
    B, n = s0.shape
    g = Graph(B, s0.device)
    w_rad = torch.as_tensor(disturbance, dtype=torch.float64, device=s0.device)
    has_w = bool((w_rad > 0).any())
    first, rest = _split_first(loop.dynamics_residual)
    psi_first, psi_rest = _split_first(loop.constraint)
    inv_std = 1.0 / loop.obs_std
    zeros = torch.zeros(B, n, dtype=torch.float64, device=s0.device)
    s = g.input(s0, 0.0, name="s0")
    costs, states = [], []
    for t in range(int(horizon)):
        if delta_boxes is None:
            d = g.input(zeros, float(eps), name=f"delta{t}")
        else:
            d = g.input(delta_boxes[0][:, t], delta_boxes[1][:, t], name=f"delta{t}")
        o = g.add(s, d, name=f"obs{t}")
        z = g.linear(o, torch.diag(inv_std), -loop.obs_mean * inv_std, name=f"norm{t}")
        if not math.isinf(loop.obs_clip):
            z = g.act(z, "clamp", -loop.obs_clip, loop.obs_clip, name=f"clip{t}")
        a = g.sequential(z, loop.policy_net, name=f"pi{t}")
        a = g.act(a, "clamp", loop.action_low, loop.action_high, name=f"act{t}")
        h = g.add(g.linear(s, first.weight[:, :n].detach(), None, name=f"f{t}.s"),
                  g.linear(a, first.weight[:, n:].detach(), first.bias.detach(), name=f"f{t}.a"), name=f"f{t}.0")
        r = g.sequential(h, rest, name=f"f{t}")
        parts = [s, r]
        if has_w:
            parts.append(g.input(zeros, w_rad.expand(n) if w_rad.ndim == 0 else w_rad, name=f"w{t}"))
        s_next = g.add(*parts, name=f"s{t + 1}")
        states.append(s_next)
        if loop.constraint_input == "state":
            costs.append(g.sequential(s_next, loop.constraint, name=f"psi{t + 1}"))
        else:
            second = a if loop.constraint_input == "state_action" else s_next
            c0 = g.add(g.linear(s, psi_first.weight[:, :n].detach(), None, name=f"psi{t + 1}.s"),
                       g.linear(second, psi_first.weight[:, n:].detach(), psi_first.bias.detach(),
                                name=f"psi{t + 1}.x"), name=f"psi{t + 1}.0")
            costs.append(g.sequential(c0, psi_rest, name=f"psi{t + 1}"))
        s = s_next
    objective = g.add(*costs, name="sum_psi") if len(costs) > 1 else costs[0]
    return g, objective, states


def _split_first(module: nn.Module) -> tuple[nn.Linear, nn.Sequential]:
    layers = list(module)
    if not layers or not isinstance(layers[0], nn.Linear):
        raise TypeError("the dynamics residual and ψ must start with a Linear layer")
    return layers[0], nn.Sequential(*layers[1:])
