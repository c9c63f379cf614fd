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

__all__ = ["unrolled_graph", "least_split"]


def unrolled_graph(loop: ClosedLoop, s0: Tensor, eps: float, horizon: int,
                   disturbance: Tensor | float = 0.0, delta_boxes: tuple[Tensor, Tensor] | None = None,
                   s0_radius: Tensor | float = 0.0, nominal: bool = False) -> tuple[Graph, int, list[int]]:
    """The graph of Σ_{t=0..T−1} ψ(x_t) over the unrolled loop (x_t = s_{t+1} for a state ψ).

    Args:
        loop: the closed loop.
        s0: initial states ``(B, n)``: the centers of the initial boxes; the graph lies on their device (the
            loop's must be the same).
        eps: the ℓ∞ radius of every δ_t (≥ 0).
        horizon: T ≥ 1.
        disturbance: the ℓ∞ radius of every w_t, a scalar or per coordinate ``(n,)`` (0: no w node).
        delta_boxes: optional ``(centers, radii)`` of shape ``(B, T, n)`` replacing the boxes ``0 ± ε`` of the
            δ_t (sub-boxes of them, for input splitting); ``eps`` is then only checked.
        s0_radius: the ℓ∞ radius of s_0 around ``s0`` (a scalar, ``(n,)`` or ``(B, n)``; 0: a point), for a
            certificate of a whole initial set (:mod:`certify.initial_set`).
        nominal: also unroll the clean loop (δ = 0, w = 0) from the same s_0 node, step by step after the
            perturbed one, and make the objective Σ_t ψ(x_t) − ψ(x_t^nom): the rise itself, one scalar, so
            that a bound on it keeps what the two trajectories share through s_0.

    Returns:
        ``(graph, objective, states)``: the objective node (``(B, 1)``) and the nodes of s_1 … s_T.  With
        ``nominal``, the objective's parents alternate ψ(x_t) and −ψ(x_t^nom), t = 1 … T.
    """
    eps = check_eps(eps)
    if int(horizon) < 1:
        raise ValueError(f"horizon must be >= 1, got {horizon}")
    s0 = torch.as_tensor(s0, dtype=torch.float64)
    B, n = s0.shape
    g = Graph(B, s0.device)
    w_rad = torch.as_tensor(disturbance, dtype=torch.float64, device=s0.device)
    has_w = bool((w_rad > 0).any())
    zeros = torch.zeros(B, n, dtype=torch.float64, device=s0.device)
    s = g.input(s0, s0_radius, name="s0")
    s_nom = s
    costs, states = [], []
    for t in range(int(horizon)):
        if delta_boxes is None:
            d = g.input(zeros, float(eps), name=f"delta{t}")
        else:
            d = g.input(delta_boxes[0][:, t], delta_boxes[1][:, t], name=f"delta{t}")
        w = (w_rad.expand(n) if w_rad.ndim == 0 else w_rad) if has_w else None
        s, c = _step(g, loop, s, d, w, f"{t}")
        states.append(s)
        costs.append(c)
        if nominal:
            s_nom, c_nom = _step(g, loop, s_nom, None, None, f"{t}.nom")
            costs.append(g.linear(c_nom, -torch.ones(1, 1, dtype=torch.float64, device=s0.device),
                                   name=f"minus_psi{t + 1}.nom"))
    objective = g.add(*costs, name="sum_psi") if len(costs) > 1 else costs[0]
    return g, objective, states


def least_split(partial: list[Tensor], room: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """``(min_k P_k, P_0, argmin_k P_k)``: the rise's bound split after every k, P_k = ``partial[k−1]`` +
    Σ_{t>k} room_t, where ``partial[k−1]`` bounds the first k steps' rise and ``room`` ``(B, T)`` is
    sup ψ − min ψ(x_t^nom) (P_0: the cap; ``partial`` may stop before T); the first k of the least, per row."""
    later = room.flip(1).cumsum(1).flip(1)                    # Σ_{t≥j} room_t, j = 0 … T−1
    cap = later[:, 0]
    p = [cap] + [q + (later[:, k] if k < room.shape[1] else torch.zeros_like(cap)) for k, q in enumerate(partial, 1)]
    best, pick = torch.stack(p, 1).min(1)
    return best, cap, pick


def _step(g: Graph, loop: ClosedLoop, s: int, d: int | None, w: Tensor | None, tag: str) -> tuple[int, int]:
    """One step of the loop appended to ``g`` from state node ``s``: observation s + δ (just s without ``d``),
    the policy's normalisation, clip and action clamp, f̂'s residual step (plus a disturbance input w_t of
    radius ``w``, ``(n,)``) and ψ of the transition.

    Returns:
        ``(s_next, cost)``: the nodes of s_{t+1} and of ψ(x_t).
    """
    n = loop.state_dim
    first, rest = _split_first(loop.dynamics_residual)
    psi_first, psi_rest = _split_first(loop.constraint)
    inv_std = 1.0 / loop.obs_std
    o = s if d is None else g.add(s, d, name=f"obs{tag}")
    z = g.linear(o, torch.diag(inv_std), -loop.obs_mean * inv_std, name=f"norm{tag}")
    if not math.isinf(loop.obs_clip):
        z = g.act(z, "clamp", -loop.obs_clip, loop.obs_clip, name=f"clip{tag}")
    a = g.sequential(z, loop.policy_net, name=f"pi{tag}")
    a = g.act(a, "clamp", loop.action_low, loop.action_high, name=f"act{tag}")
    h = g.add(g.linear(s, first.weight[:, :n].detach(), None, name=f"f{tag}.s"),
              g.linear(a, first.weight[:, n:].detach(), first.bias.detach(), name=f"f{tag}.a"), name=f"f{tag}.0")
    r = g.sequential(h, rest, name=f"f{tag}")
    parts = [s, r]
    if w is not None:
        parts.append(g.input(torch.zeros(g.batch, n, dtype=torch.float64, device=g.device), w, name=f"w{tag}"))
    s_next = g.add(*parts, name=f"s{tag}+1")
    if loop.constraint_input == "state":
        return s_next, g.sequential(s_next, loop.constraint, name=f"psi{tag}+1")
    second = a if loop.constraint_input == "state_action" else s_next
    c0 = g.add(g.linear(s, psi_first.weight[:, :n].detach(), None, name=f"psi{tag}+1.s"),
               g.linear(second, psi_first.weight[:, n:].detach(), psi_first.bias.detach(), name=f"psi{tag}+1.x"),
               name=f"psi{tag}+1.0")
    return s_next, g.sequential(c0, psi_rest, name=f"psi{tag}+1")


def _split_first(module: nn.Module) -> tuple[nn.Linear, nn.Sequential]:
    layers = list(module)
    if not layers or not isinstance(layers[0], nn.Linear):
        raise TypeError("the dynamics residual and ψ must start with a Linear layer")
    return layers[0], nn.Sequential(*layers[1:])
