"""Branch and bound over the δ-box of the unrolled loop: input splitting, with each sub-box's intervals reused.

The bounded quantity is the rise's upper end, max over δ ∈ B of Σ_{t=1..k} ψ(s_t) plus the cap of the later
steps (the P_k of :func:`certify.certificate.propagation_rise`).  Branch and bound on the input domain
(Bunel et al. 2018; Wang et al. 2021 for the CROWN-bounded version, here without β, since only inputs are
split): a *leaf* is a sub-box of the product of the δ_t boxes, bounded by backward CROWN (Zhang et al. 2018)
with every intermediate interval from its own pass over that sub-box.  The leaves always cover the box, so the
largest leaf bound is a sound bound of the whole box; each round splits the worst leaves of every initial
state in halves along one δ coordinate and bounds the children, until the time budget is spent.

Two things make a split pay more than bounding the halves from scratch:

* **reuse**: a child's intervals start from its parent's (sound for the child, whose box lies inside the
  parent's) intersected with the child's IBP, and every CROWN interval is intersected with them; and a
  child's bound is at most its parent's.  So the intervals and bounds only tighten down the tree.
* **branching on influence**: the coordinate split is the one of largest first-order influence
  r_{t,i}·|∂R/∂δ_{t,i}| at the leaf's centre (r its radius), or optionally of largest |A_{t,i}|·r_{t,i}, A the
  linear coefficient of δ_{t,i} in the leaf's best CROWN pass; either optionally only among the earliest
  ``split_steps`` steps, whose intervals every later step inherits.  The influence measured best on both Ball-
  Circle and Ant-Velocity (``docs/certificates.md``): it mostly picks the first step's δ, where a split
  tightens every later interval.

Assumptions: ℓ∞ boxes per step (the threat model of :mod:`certify.threat`), no disturbance input (the model's
own loop), float64.  Splits are of the δ-box only, so every bound is sound for every split chosen.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from collections.abc import Callable

import torch
from torch import Tensor

from certify.closed_loop import ClosedLoop
from certify.propagation.crown import (Bounds, CapStop, ibp_bounds, no_bound_if_not_finite, node_interval, reaches_cap,
                                      stepwise_passes)
from certify.propagation.difference import difference_graph
from certify.propagation.loop import least_split, unrolled_graph

__all__ = ["BRANCHINGS", "LEAF_BOUNDS", "BranchResult", "DifferenceBound", "box_bounds", "difference_rise",
           "branch_and_bound_rise"]

Intervals = tuple[dict[int, Tensor], dict[int, Tensor]]


@dataclasses.dataclass
class BranchResult:
    """What :func:`branch_and_bound_rise` found, per initial state (each ``(B,)`` unless stated).

    Attributes:
        rise: the sound bound of max R(δ): the largest leaf bound (never above the root's).
        root: the bound of the unsplit box from the same code (the split's starting point).
        leaves: the number of leaves each state's box ended in.
        rounds: rounds of splitting done within the budget.
        seconds: wall time.
        owner, centers, radii, bounds: every leaf's state index ``(L,)``, sub-box ``(L, T, n)`` (centre and
            radius) and bound ``(L,)``: the leaves of state b tile its box, and each bound holds on its leaf.
    """

    rise: Tensor
    root: Tensor
    leaves: list[int]
    rounds: int
    seconds: float
    owner: Tensor
    centers: Tensor
    radii: Tensor
    bounds: Tensor


def _inherit(graph_ibp: Bounds, parent: tuple[dict[int, Tensor], dict[int, Tensor]] | None) -> Bounds:
    """The child's starting intervals: its IBP intersected with its parent's intervals (both sound for it)."""
    if parent is None:
        return Bounds(dict(graph_ibp.lower), dict(graph_ibp.upper))
    lo, up = {}, {}
    for j in graph_ibp.lower:
        lo[j] = torch.maximum(graph_ibp.lower[j], parent[0][j])
        up[j] = torch.maximum(torch.minimum(graph_ibp.upper[j], parent[1][j]), lo[j])
    return Bounds(lo, up)


def box_bounds(loop: ClosedLoop, s0: Tensor, eps: float, horizon: int, centers: Tensor, radii: Tensor,
               parent: tuple[dict[int, Tensor], dict[int, Tensor]] | None = None, stop_at_cap: int = 2
               ) -> tuple[Tensor, Tensor, tuple[dict[int, Tensor], dict[int, Tensor]]]:
    """min_k P_k of the rise over each sub-box ``centers ± radii`` (CROWN, intervals refined step by step).

    The P_k are those of :func:`certify.certificate.propagation_rise` (CROWN's bound of the first k steps'
    cost, minus their nominal cost, plus the cap of the others); each is sound for its sub-box.

    Args:
        loop: the closed loop.
        s0: the initial state of each sub-box ``(N, n)``.
        eps: the radius of the whole box (only checked; the sub-boxes are ``centers ± radii``).
        horizon: T.
        centers, radii: ``(N, T, n)``, inside ``[−ε, ε]``.
        parent: intervals sound for every sub-box (``(lower, upper)`` per node, ``(N, d)`` each), to start from.
        stop_at_cap: stop refining after this many consecutive steps whose ψ interval reaches 99 % of its cap
            for every sub-box (0: never), as in ``propagation_rise``.

    Returns:
        ``(bound (N,), score (N, T, n), (lower, upper))``: the bound; |A|·r of every δ coordinate in the pass
        that gave it (the branching score); and every node's interval, for the children to reuse.
    """
    T = int(horizon)
    graph, objective, states = unrolled_graph(loop, s0, eps, T, 0.0, delta_boxes=(centers, radii))
    costs = list(graph.nodes[objective].parents) if T > 1 else [objective]
    deltas = [j for j, nd in enumerate(graph.nodes) if nd.kind == "input" and nd.name.startswith("delta")]
    _, nominal = loop.nominal(s0, T)
    cap = loop.cost_sup() - nominal
    N, n = s0.shape
    best = cap.sum(1).clone()
    score = torch.zeros(N, T, n, dtype=torch.float64)
    stop = CapStop(stop_at_cap, T)
    for step in stepwise_passes(graph, [[c] for c in costs], _inherit(ibp_bounds(graph), parent), cuts=tuple(states)):
        k, bounds = step.k, step.bounds
        this = torch.zeros(N, T, n, dtype=torch.float64)
        for i, a in step.per_input.items():
            if i in deltas:
                this[:, deltas.index(i)] = a[:, 0].abs() * graph.nodes[i].radius
        ub = torch.minimum(step.upper, sum(bounds.upper[c][:, 0] for c in costs[:k]))
        p_k = ub - nominal[:, :k].sum(1) + cap[:, k:].sum(1)
        p_k = no_bound_if_not_finite(p_k)
        better = p_k < best
        best = torch.where(better, p_k, best)
        score = torch.where(better[:, None, None], this, score)
        if stop(k, reaches_cap(graph, bounds, costs[k - 1], nominal[:, k - 1], cap[:, k - 1])):
            break
    return best, score, (bounds.lower, bounds.upper)


@dataclasses.dataclass
class DifferenceBound:
    """What :func:`difference_rise` proves, per box (each ``(B,)`` unless stated).

    Attributes:
        rise: the sound bound of max R over the box (min_k P_k).
        cap: P_0, the trivial cap.
        influence: |A|·r of s_0's coefficient in the last pass ``(B, n)`` (zeros at a point).
        score: |A|·r of every δ coordinate in the pass that gave ``rise`` ``(B, T, n)`` (zeros where it is P_0).
        intervals: every node's interval in the difference graph, for sub-boxes to reuse (``parent``).
    """

    rise: Tensor
    cap: Tensor
    influence: Tensor
    score: Tensor
    intervals: Intervals


def difference_rise(loop: ClosedLoop, center: Tensor, radius: Tensor | float, eps: float, horizon: int,
                    disturbance: Tensor | float = 0.0, stop_at_cap: int = 2, give_up_above: float = math.inf,
                    delta_boxes: tuple[Tensor, Tensor] | None = None, parent: Intervals | None = None
                    ) -> DifferenceBound:
    """The bound of max R(s_0, δ, w) over the box ``center ± radius`` of initial states (a point for radius 0), from
    the loop's difference graph (:mod:`certify.propagation.difference`), on the current torch threads.

    The graph holds a reference loop and, beside every node, how far it moves when the δ_t move in their boxes
    (and the w_t in theirs).  The reference is the clean loop (δ = w = 0) from the s_0 box, so its terms
    Δψ_t = ψ(x_t) − ψ(x_t^nom) are the rise's own; step by step as
    :func:`certify.certificate.propagation_rise`, both are refined up to step k, and

        P_k = CROWN(Σ_{t≤k} Δψ_t) + Σ_{t>k} (sup ψ − min ψ(x_t^nom))

    is sound for every k (:func:`certify.propagation.loop.least_split`).  At a point the clean loop's intervals
    are its exact values (IBP of a point), so it gets no passes of its own and its terms in the planes are
    constants.

    With ``delta_boxes`` (sub-boxes ``c ± r`` of the δ-box, for branch and bound; s_0 a point) the reference is
    the loop perturbed by the centers c, and R(δ) = Σ_t [ψ(x_t(δ)) − ψ(x_t(c))] + Σ_t [ψ(x_t(c)) − ψ(x_t^nom)]:
    the first sum is the graph's, the second an exact rollout, added to the first k steps' part of P_k.  With
    ``parent`` (the intervals of a box containing every sub-box, from this function), a node's move from the
    child's reference lies in the parent's move minus how far the reference moved, G_j(c) − G_j(c_parent), which
    is exact; so the child starts from those intervals, intersected with its own IBP.

    Args:
        loop: the learned closed loop.
        center: the boxes' centers ``(B, n)``; radius: their ℓ∞ radii (scalar, ``(n,)`` or ``(B, n)``).
        eps: the ℓ∞ budget of every δ_t; horizon: T; disturbance: the ℓ∞ radius of every w_t (0: none).
        stop_at_cap: stop after this many consecutive steps at which Δψ's interval reaches its cap (0: never).
        give_up_above: stop once a step's bound exceeds this for every box (a search splits such a box anyway).
        delta_boxes: optional ``(centers, radii)`` ``(B, T, n)`` inside ``[−ε, ε]``: the δ sub-boxes (radius 0).
        parent: optional intervals sound for every box (with ``delta_boxes``), ``(lower, upper)`` per node.

    Returns:
        A :class:`DifferenceBound`.

    Raises:
        ValueError: for ``delta_boxes`` with an s_0 box of nonzero radius, or ``parent`` without ``delta_boxes``.
    """
    T = int(horizon)
    sup = loop.cost_sup()
    center = torch.as_tensor(center, dtype=torch.float64)
    if delta_boxes is not None and bool(torch.as_tensor(radius).any()):
        raise ValueError("δ sub-boxes are bounded from a point s_0 only (radius 0); split the s_0 box instead")
    if parent is not None and delta_boxes is None:
        raise ValueError("parent intervals are reused by δ sub-boxes only; pass delta_boxes too")
    plain, objective, _ = unrolled_graph(loop, center, eps, T, disturbance, delta_boxes=delta_boxes,
                                         s0_radius=radius)
    inputs = [j for j, nd in enumerate(plain.nodes) if nd.kind == "input" and j > 0]   # node 0 is s_0
    graph, same, delta = difference_graph(plain, inputs)
    psi = list(plain.nodes[objective].parents) if T > 1 else [objective]
    ibp = ibp_bounds(graph)
    bounds = _inherit_moves(ibp, parent, same, delta) if parent is not None else Bounds(dict(ibp.lower),
                                                                                         dict(ibp.upper))
    r0 = graph.nodes[same[0]].radius
    if not bool(r0.any()):
        bounds.refined.update(same)                           # a point: the reference's IBP is exact
    moves = [delta[j] for j in inputs if plain.nodes[j].name.startswith("delta")]    # δ_0 … δ_{T−1}
    B, n = center.shape
    offset = torch.zeros(B, T, dtype=torch.float64, device=center.device)
    if delta_boxes is not None:                               # Σ_t ψ(x_t(c)) − ψ(x_t^nom), exact
        _, nominal = loop.nominal(center, T)
        _, at_c = loop.rollout(center, delta_boxes[0])
        offset = (at_c - nominal).to(torch.float64)
    partial: list[Tensor] = []
    scores: list[Tensor] = []
    influence = torch.zeros_like(r0)
    stop = CapStop(stop_at_cap, T)
    for step in stepwise_passes(graph, [[delta[c]] for c in psi], bounds):
        k, bounds = step.k, step.bounds
        ub = torch.minimum(step.upper, sum(node_interval(graph, bounds, delta[c])[1] for c in psi[:k]))
        ub = ub + offset[:, :k].sum(1)
        partial.append(no_bound_if_not_finite(ub))
        if same[0] in step.per_input:
            influence = step.per_input[same[0]][:, 0].abs() * r0
        scores.append(torch.stack([step.per_input[m][:, 0].abs() * graph.nodes[m].radius if m in step.per_input
                                   else torch.zeros(B, n, dtype=torch.float64, device=center.device)
                                   for m in moves], 1))
        ref_lo = node_interval(graph, bounds, same[psi[k - 1]])[0]
        if stop(k, reaches_cap(graph, bounds, delta[psi[k - 1]], torch.zeros_like(ref_lo), sup - ref_lo)) \
                or bool((partial[-1] > give_up_above).all()):
            break
    reference_lo = torch.stack([node_interval(graph, bounds, same[c])[0] for c in psi], 1)   # (B, T)
    best, cap, pick = least_split(partial, sup - (reference_lo - offset))   # nominal: the reference less its move
    table = torch.stack([torch.zeros_like(scores[0])] + scores, 1)           # (B, K + 1, T, n); P_0 has none
    return DifferenceBound(best, cap, influence, table[torch.arange(B, device=pick.device), pick],
                           (bounds.lower, bounds.upper))


def _inherit_moves(ibp: Bounds, parent: Intervals, same: list[int], delta: list[int]) -> Bounds:
    """A δ sub-box's starting intervals in the difference graph (:func:`difference_rise`): the reference's own IBP,
    and each move's IBP intersected with the parent's move less the reference's shift G_j(c) − G_j(c_parent)."""
    lo, up = dict(ibp.lower), dict(ibp.upper)
    for s, d in zip(same, delta):
        shift_lo, shift_hi = ibp.lower[s] - parent[1][s], ibp.upper[s] - parent[0][s]
        lo[d] = torch.maximum(ibp.lower[d], parent[0][d] - shift_hi)
        up[d] = torch.maximum(torch.minimum(ibp.upper[d], parent[1][d] - shift_lo), lo[d])
    return Bounds(lo, up)


def _split(centers: Tensor, radii: Tensor, score: Tensor, split_steps: int | None) -> tuple[Tensor, Tensor]:
    """Each box ``(m, T, n)`` halved along its coordinate of largest score: ``(2m, T, n)`` (children adjacent)."""
    m, T, n = centers.shape
    s = score.clone()
    if split_steps is not None:
        s[:, int(split_steps):] = -1.0
    s = torch.where(radii > 0, s, torch.full_like(s, -2.0))
    idx = s.reshape(m, -1).argmax(1)
    c, r = centers.reshape(m, -1).repeat_interleave(2, 0), radii.reshape(m, -1).repeat_interleave(2, 0)
    rows = torch.arange(2 * m)
    col = idx.repeat_interleave(2)
    half = r[rows, col] / 2
    sign = torch.tensor([-1.0, 1.0], dtype=torch.float64).repeat(m)
    c[rows, col] = c[rows, col] + sign * half
    r[rows, col] = half
    return c.reshape(2 * m, T, n), r.reshape(2 * m, T, n)


def _difference_leaves(loop: ClosedLoop, s0: Tensor, eps: float, horizon: int, centers: Tensor, radii: Tensor,
                       parent: Intervals | None = None, stop_at_cap: int = 2) -> tuple[Tensor, Tensor, Intervals]:
    """:func:`difference_rise` of δ sub-boxes as a leaf bound with :func:`box_bounds`'s arguments and returns."""
    res = difference_rise(loop, s0, 0.0, eps, horizon, 0.0, stop_at_cap, delta_boxes=(centers, radii), parent=parent)
    return res.rise, res.score, res.intervals


#: How a leaf (a δ sub-box) is bounded: on the perturbed loop less the nominal, or on the loop's difference graph.
LEAF_BOUNDS: dict[str, Callable[..., tuple[Tensor, Tensor, Intervals]]] = {"plain": box_bounds,
                                                                          "difference": _difference_leaves}

#: How the coordinate to split is chosen (module docstring): first-order influence at the leaf's centre, or the
#: CROWN coefficient of the leaf's bound.
BRANCHINGS: tuple[str, ...] = ("gradient", "coefficient")


def branch_and_bound_rise(loop: ClosedLoop, s0: Tensor, eps: float, horizon: int, budget: float,
                          batch: int = 4, split_steps: int | None = None, stop_at_cap: int = 2,
                          max_rounds: int | None = None, branching: str = "gradient", leaf_bound: str = "plain"
                          ) -> BranchResult:
    """A sound bound of max_δ R(δ) per initial state by branch and bound on the δ-box (module docstring).

    Args:
        loop: the closed loop (no disturbance).
        s0: initial states ``(B, n)``.
        eps: the ℓ∞ budget of every δ_t.
        horizon: T.
        budget: seconds of splitting (after the root); a round that has started is finished, so the wall time
            can exceed it by one round.
        batch: sub-boxes bounded together per round (split among the states whose bound is not yet nil).
        split_steps: split only δ_0 … δ_{split_steps−1} (``None``: any step).
        stop_at_cap: as in :func:`box_bounds`.
        max_rounds: stop after this many rounds even within the budget (``None``: the budget alone), so that a
            run can be reproduced exactly.
        branching: ``"gradient"``: split the coordinate of largest r_{t,i}·|∂R/∂δ_{t,i}| at the leaf's centre
            (first-order influence); ``"coefficient"``: of largest |A_{t,i}|·r_{t,i} in the leaf's CROWN pass.
        leaf_bound: how a leaf is bounded (:data:`LEAF_BOUNDS`): ``"plain"``, :func:`box_bounds` on the perturbed
            loop; ``"difference"``, :func:`difference_rise` on the loop's difference graph around the leaf's
            centre.

    Returns:
        A :class:`BranchResult`; ``rise`` is sound (≥ max R(δ) over the box) for every budget.
    """
    if not (math.isfinite(float(budget)) and float(budget) >= 0):
        raise ValueError(f"the split budget must be a finite number of seconds >= 0, got {budget}; e.g. 60")
    if int(batch) < 2:
        raise ValueError(f"batch must be >= 2 (two children per split), got {batch}")
    if branching not in BRANCHINGS:
        raise ValueError(f"branching must be one of {', '.join(BRANCHINGS)}, got {branching!r}")
    if leaf_bound not in LEAF_BOUNDS:
        raise ValueError(f"leaf_bound must be one of {', '.join(LEAF_BOUNDS)}, got {leaf_bound!r}")
    if max_rounds is not None and int(max_rounds) < 0:
        raise ValueError(f"max_rounds must be >= 0 or None, got {max_rounds}")
    if split_steps is not None and not 1 <= int(split_steps) <= int(horizon):
        raise ValueError(f"split_steps must be in [1, T = {horizon}] or None, got {split_steps}")
    t0 = time.perf_counter()
    s0 = torch.as_tensor(s0, dtype=torch.float64)
    B, n = s0.shape
    T = int(horizon)
    with torch.no_grad():
        c0 = torch.zeros(B, T, n, dtype=torch.float64)
        r0 = torch.full((B, T, n), float(eps), dtype=torch.float64)
        leaf = functools.partial(LEAF_BOUNDS[leaf_bound], loop, eps=eps, horizon=T, stop_at_cap=stop_at_cap)
        bound, score, iv = leaf(s0, centers=c0, radii=r0, parent=None)
        root = bound.clone()
        # the leaves of every state, as flat tensors: owner state, box, bound, score, intervals
        owner = torch.arange(B)
        centers, radii = c0, r0
        rounds = 0
        while time.perf_counter() - t0 < float(budget) and (max_rounds is None or rounds < int(max_rounds)):
            worst = _worst_leaves(owner, bound, B, max(1, int(batch) // 2))
            if worst.numel() == 0:
                break
            sc = score[worst] if branching == "coefficient" else _gradient_score(loop, s0[owner[worst]],
                                                                                   centers[worst], radii[worst])
            kids_c, kids_r = _split(centers[worst], radii[worst], sc, split_steps)
            pick = worst.repeat_interleave(2)
            parent = ({j: v[pick] for j, v in iv[0].items()}, {j: v[pick] for j, v in iv[1].items()})
            kb, ks, kiv = leaf(s0[owner[pick]], centers=kids_c, radii=kids_r, parent=parent)
            kb = torch.minimum(kb, bound[pick])  # a parent's bound holds on its children's boxes
            keep = torch.ones(owner.numel(), dtype=torch.bool)
            keep[worst] = False
            owner = torch.cat([owner[keep], owner[pick]])
            centers, radii = torch.cat([centers[keep], kids_c]), torch.cat([radii[keep], kids_r])
            bound, score = torch.cat([bound[keep], kb]), torch.cat([score[keep], ks])
            iv = ({j: torch.cat([v[keep], kiv[0][j]]) for j, v in iv[0].items()},
                  {j: torch.cat([v[keep], kiv[1][j]]) for j, v in iv[1].items()})
            rounds += 1
        rise = torch.stack([bound[owner == b].max() for b in range(B)])
    leaves = [int((owner == b).sum()) for b in range(B)]
    return BranchResult(torch.minimum(rise, root), root, leaves, rounds, time.perf_counter() - t0, owner, centers,
                        radii, bound)


def _gradient_score(loop: ClosedLoop, s0: Tensor, centers: Tensor, radii: Tensor) -> Tensor:
    """r·|∂R/∂δ| at each box's centre, ``(m, T, n)``: the first-order influence of every δ coordinate."""
    with torch.enable_grad():
        d = centers.clone().requires_grad_(True)
        loop.rise(s0, d).sum().backward()
    return d.grad.abs() * radii


def _worst_leaves(owner: Tensor, bound: Tensor, states: int, total: int) -> Tensor:
    """Indices of the worst leaves, about ``total`` in all, shared among the states whose bound is above 0."""
    tops = []
    for b in range(states):
        mine = (owner == b).nonzero()[:, 0]
        if float(bound[mine].max()) > 0:
            tops.append(mine)
    if not tops:
        return torch.zeros(0, dtype=torch.long)
    per = max(1, total // len(tops))
    out = [m[bound[m].topk(min(per, m.numel())).indices] for m in tops]
    return torch.cat(out)
