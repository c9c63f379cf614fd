"""Interval bound propagation and backward CROWN on a :class:`certify.propagation.graph.Graph`.

* :func:`ibp_bounds` — intervals node by node (Gowal et al. 2018): cheap, and loose where errors wrap.
* :func:`backward` — CROWN's backward pass (Zhang et al. 2018): starting from a linear function ``A x_j`` of
  one node, replace each activation by the relaxation line that bounds it on the side ``A``'s sign asks for
  (:mod:`certify.propagation.relax`), push ``A`` through affine maps and sums, and maximise the resulting
  affine function of the inputs over their ℓ∞ boxes in closed form: ``A c + |A| r``.
* :func:`crown_bounds` — every activation's pre-activation interval from its *own* backward pass, in
  topological order (each pass uses the intervals found before it), intersected with IBP's.
* :func:`upper_bound` — the bound of a scalar objective node, optionally with its relaxation slopes optimised
  by projected gradient steps (α-CROWN, Xu et al. 2021, here on the objective's slopes; the intermediate
  intervals stay CROWN's).  Every slope gives a sound bound, so the best iterate is kept.

Everything is float64 and batched: a graph holds ``B`` independent problems.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator, Sequence

import torch
from torch import Tensor

from certify.propagation.graph import Graph, Node, act_interval
from certify.propagation.relax import default_slopes, relax, relax_difference, slope_range

__all__ = ["Bounds", "ibp_bounds", "crown_bounds", "backward", "upper_bound", "StepPass", "stepwise_passes",
           "node_interval", "reaches_cap", "CapStop", "no_bound_if_not_finite"]


@dataclasses.dataclass
class LinearFunction:
    """``Σ_i A_i x_i + const`` over input nodes ``x_i``: ``coeffs[i]`` is ``(B, d, d_i)``, ``const`` ``(B, d)``."""

    coeffs: dict[int, Tensor]
    const: Tensor


@dataclasses.dataclass
class Bounds:
    """Intervals ``(l, u)`` of nodes, each ``(B, d)``; ``pre[j]`` is the interval of the input of act node ``j``."""

    lower: dict[int, Tensor]
    upper: dict[int, Tensor]
    relaxations: dict[int, tuple[Tensor, Tensor, Tensor, Tensor]] = dataclasses.field(default_factory=dict)
    linear: dict[int, tuple[LinearFunction, LinearFunction]] = dataclasses.field(default_factory=dict)
    refined: set[int] = dataclasses.field(default_factory=set)

    def pre(self, graph: Graph, j: int) -> tuple[Tensor, Tensor]:
        p = graph.nodes[j].parents[0]
        return self.lower[p], self.upper[p]


def ibp_bounds(graph: Graph) -> Bounds:
    """Interval bounds of every node by interval arithmetic."""
    lo: dict[int, Tensor] = {}
    up: dict[int, Tensor] = {}
    for j, node in enumerate(graph.nodes):
        if node.kind == "input":
            lo[j], up[j] = node.center - node.radius, node.center + node.radius
        elif node.kind == "linear":
            p = node.parents[0]
            mid, rad = 0.5 * (lo[p] + up[p]), 0.5 * (up[p] - lo[p])
            c = mid @ node.weight.T + node.bias
            r = rad @ node.weight.abs().T
            lo[j], up[j] = c - r, c + r
        elif node.kind == "add":
            lo[j] = sum((lo[p] for p in node.parents[1:]), lo[node.parents[0]])
            up[j] = sum((up[p] for p in node.parents[1:]), up[node.parents[0]])
        else:
            lo[j], up[j] = _act_interval(node, lo, up)
    return Bounds(lo, up)


def _act_interval(node: Node, lower: dict[int, Tensor], upper: dict[int, Tensor]) -> tuple[Tensor, Tensor]:
    """An act node's interval from its parents' intervals in ``lower``/``upper`` (:func:`act_interval`)."""
    p = node.parents[0]
    ref = (lower[node.parents[1]], upper[node.parents[1]]) if node.is_difference else None
    return act_interval(node, lower[p], upper[p], ref)


def _slopes_for(graph: Graph, j: int, bounds: Bounds, slopes: dict[int, tuple[Tensor, Tensor]] | None
                ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    node = graph.nodes[j]
    if slopes is None or j not in slopes:
        cached = bounds.relaxations.get(j)
        if cached is not None:
            return cached
    l, u = bounds.pre(graph, j)
    k_l, k_u = slopes[j] if slopes is not None and j in slopes else (None, None)
    k_l, b_l, k_u, b_u = relax(node.act, l, u, node.lo, node.hi, k_l, k_u)
    if slopes is None or j not in slopes:
        bounds.relaxations[j] = (k_l, b_l, k_u, b_u)  # an act node's interval is final once a pass has used it
    return k_l, b_l, k_u, b_u


def _difference_planes(graph: Graph, j: int, bounds: Bounds) -> tuple[Tensor, ...]:
    cached = bounds.relaxations.get(j)
    if cached is None:
        node = graph.nodes[j]
        x, r = node.parents
        cached = relax_difference(node.act, bounds.lower[x], bounds.upper[x], bounds.lower[r], bounds.upper[r],
                                  node.lo, node.hi)
        bounds.relaxations[j] = cached
    return cached


def backward(graph: Graph, start: int, coeffs: Tensor, bounds: Bounds,
             slopes: dict[int, tuple[Tensor, Tensor]] | None = None, stop: int | None = None,
             extra: dict[int, Tensor] | None = None) -> Tensor:
    """An upper bound of ``coeffs · x_start`` over the input boxes, per batch element and row.

    Args:
        graph: the graph.
        start: the node whose linear function is bounded.
        coeffs: ``A``, shape ``(B, k, d_start)`` (k functions at once; a lower bound of ``a · x`` is minus the
            upper bound of ``−a · x``).
        bounds: pre-activation intervals of every act node that ``start`` depends on.
        slopes: optional relaxation slopes ``(k_l, k_u)`` per act node (default CROWN's).
        stop: a cut: a node that every path from ``start`` to earlier non-input nodes passes through.  The
            pass substitutes the cut's own linear bounds (``bounds.linear``) if it has them, else treats it as
            an input in its interval, instead of going past it.
        extra: more terms of the bounded function, ``{node: A_node}`` with nodes before ``start`` and the same
            ``(B, k)`` leading shape: the bound is of ``coeffs · x_start + Σ A_node · x_node``, in one pass
            (so that cancellations between the terms are kept).

    Returns:
        ``(B, k)`` upper bounds, sound for every input in its box.
    """
    const, per_input = linear_upper(graph, start, coeffs, bounds, slopes, stop, extra)
    for i, a in per_input.items():
        node = graph.nodes[i]
        const = const + (a @ node.center.unsqueeze(-1)).squeeze(-1) + (a.abs() @ node.radius.unsqueeze(-1)).squeeze(-1)
    return const


def linear_upper(graph: Graph, start: int, coeffs: Tensor, bounds: Bounds,
                 slopes: dict[int, tuple[Tensor, Tensor]] | None = None, stop: int | None = None,
                 extra: dict[int, Tensor] | None = None) -> tuple[Tensor, dict[int, Tensor]]:
    """The backward pass itself: ``coeffs · x_start ≤ Σ_i A_i x_i + const`` over the inputs ``x_i``.

    Arguments as in :func:`backward`.  Returns ``(const, {input node: A_i})`` with ``const`` of shape
    ``(B, k)`` and ``A_i`` of shape ``(B, k, d_i)``.
    """
    pending: dict[int, Tensor] = {start: coeffs}
    for j, a in (extra or {}).items():
        if not 0 <= j < start:
            raise ValueError(f"extra terms must come before the start node {start}, got node {j}")
        pending[j] = pending[j] + a if j in pending else a
    const = torch.zeros(coeffs.shape[:2], dtype=torch.float64, device=coeffs.device)
    per_input: dict[int, Tensor] = {}

    def push(p: int, ap: Tensor) -> None:
        if graph.nodes[p].kind == "input":
            per_input[p] = per_input[p] + ap if p in per_input else ap
        else:
            pending[p] = pending[p] + ap if p in pending else ap

    for j in range(start, -1, -1):
        a = pending.pop(j, None)
        if a is None:
            continue
        node = graph.nodes[j]
        if node.kind == "input":  # only the start node itself can be an input here
            per_input[j] = per_input[j] + a if j in per_input else a
            continue
        if j == stop:
            pos = a.clamp(min=0.0)
            neg = a - pos
            if j in bounds.linear:
                up, low = bounds.linear[j]
                const = const + (pos @ up.const.unsqueeze(-1)).squeeze(-1) + (neg @ low.const.unsqueeze(-1)).squeeze(-1)
                for i in set(up.coeffs) | set(low.coeffs):
                    push(i, pos @ up.coeffs[i] + neg @ low.coeffs[i])
            else:
                const = const + (pos @ bounds.upper[j].unsqueeze(-1)).squeeze(-1) \
                    + (neg @ bounds.lower[j].unsqueeze(-1)).squeeze(-1)
            if pending:
                raise ValueError(f"node {stop} is not a cut of the graph below node {start}; pass another stop")
            break
        if node.kind == "linear":
            b = node.bias
            const = const + ((a @ b.unsqueeze(-1)).squeeze(-1) if b.ndim == 2 else a @ b)
            push(node.parents[0], a @ node.weight)
        elif node.kind == "add":
            for p in node.parents:
                push(p, a)
        elif node.is_difference:
            # σ(r + x) − σ(r) between two planes in (x, r), the sides chosen by A's sign as below
            k_l, c_l, b_l, k_u, c_u, b_u = _difference_planes(graph, j, bounds)
            pos = a.clamp(min=0.0)
            const = const + (a @ b_l.unsqueeze(-1)).squeeze(-1) + (pos @ (b_u - b_l).unsqueeze(-1)).squeeze(-1)
            push(node.parents[0], a * k_l.unsqueeze(1) + pos * (k_u - k_l).unsqueeze(1))
            a_r, r = a * c_l.unsqueeze(1) + pos * (c_u - c_l).unsqueeze(1), node.parents[1]
            if torch.equal(bounds.lower[r], bounds.upper[r]):   # a point reference: its term is a constant
                const = const + (a_r @ bounds.lower[r].unsqueeze(-1)).squeeze(-1)
            else:
                push(r, a_r)
        else:
            k_l, b_l, k_u, b_u = _slopes_for(graph, j, bounds, slopes)
            # positive coefficients take the upper line, negative ones the lower: A = A⁺ + A⁻ with
            # A⁺ k_u + A⁻ k_l = A k_l + A⁺ (k_u − k_l), and likewise for the intercepts
            pos = a.clamp(min=0.0)
            const = const + (a @ b_l.unsqueeze(-1)).squeeze(-1) + (pos @ (b_u - b_l).unsqueeze(-1)).squeeze(-1)
            push(node.parents[0], a * k_l.unsqueeze(1) + pos * (k_u - k_l).unsqueeze(1))
    return const, per_input


def _needs_bounds(graph: Graph) -> list[int]:
    """The nodes whose intervals a backward pass needs: the inputs of act nodes (both parents of a difference
    node), in topological order."""
    return sorted({p for n in graph.nodes if n.kind == "act" for p in n.parents})


def crown_bounds(graph: Graph, ibp: Bounds | None = None, cuts: tuple[int, ...] = (),
                 window: int | None = None, upto: int | None = None, bounds: Bounds | None = None) -> Bounds:
    """Intervals of every activation's input (and of the ``cuts``), each from its own backward pass.

    A node's interval is the tighter of CROWN's and IBP's (both are sound, so their intersection is).

    Args:
        graph: the graph.
        ibp: its IBP intervals (computed if not given).
        cuts: nodes that separate the graph into stages (for an unrolled loop: the states s_1 … s_T), in
            topological order.  Their intervals are computed too, and with ``window`` their linear bounds.
        window: with ``cuts``, every backward pass stops at the ``window``-th cut before its start and
            substitutes that cut's linear bounds in terms of the inputs (themselves computed the same way),
            so the cost grows linearly instead of quadratically with the number of stages, at some loss of
            tightness (the sides of earlier relaxations are chosen per coordinate of the cut, not per row).
            ``None``: every pass goes back to the inputs.
        upto: only the intervals of nodes up to this one (all by default): with ``bounds``, a caller can
            refine the graph stage by stage and stop when later stages are not worth their cost.
        bounds: the result of an earlier call to continue (extended in place and returned); its nodes
            already refined are not recomputed.
    """
    if bounds is None:
        ibp = ibp if ibp is not None else ibp_bounds(graph)
        bounds = Bounds(dict(ibp.lower), dict(ibp.upper))
    out = bounds
    cut_list = sorted(cuts)
    cut_set = set(cut_list)
    if window is not None and int(window) < 1:
        raise ValueError(f"window must be >= 1 (or None for full passes), got {window}")
    for j in sorted(set(_needs_bounds(graph)) | cut_set):
        node = graph.nodes[j]
        if upto is not None and j > upto:
            break
        if node.kind == "input" or j in out.refined:
            continue
        d, B = node.dim, graph.batch
        eye = torch.eye(d, dtype=torch.float64, device=graph.device)
        coeffs = torch.cat([eye, -eye]).expand(B, 2 * d, d)
        stop = None
        if window is not None:
            before = [c for c in cut_list if c < j]
            if len(before) >= int(window):
                stop = before[-int(window)]
        const, per_input = linear_upper(graph, j, coeffs, out, stop=stop)
        ub = const.clone()
        for i, a in per_input.items():
            inp = graph.nodes[i]
            ub = ub + (a @ inp.center.unsqueeze(-1)).squeeze(-1) + (a.abs() @ inp.radius.unsqueeze(-1)).squeeze(-1)
        hi, lo = ub[:, :d], -ub[:, d:]
        out.lower[j] = torch.maximum(out.lower[j], lo)
        out.upper[j] = torch.minimum(out.upper[j], hi)
        out.upper[j] = torch.maximum(out.upper[j], out.lower[j])  # guard against float noise on a point
        if window is not None and j in cut_set:
            out.linear[j] = (LinearFunction({i: a[:, :d] for i, a in per_input.items()}, const[:, :d]),
                             LinearFunction({i: -a[:, d:] for i, a in per_input.items()}, -const[:, d:]))
        out.refined.add(j)
    return out


def upper_bound(graph: Graph, objective: int, bounds: Bounds | None = None, alpha_steps: int = 0,
                alpha_lr: float = 0.2) -> tuple[Tensor, Tensor]:
    """A sound upper bound of the scalar node ``objective`` for each batch element.

    Args:
        graph: the graph; ``objective`` must have dimension 1.
        objective: the node bounded.
        bounds: intermediate intervals (default :func:`crown_bounds`).
        alpha_steps: projected Adam steps on the relaxation slopes (0: CROWN's slopes only).
        alpha_lr: their step size, in units of the slope range.

    Returns:
        ``(best, crown)``, each ``(B,)``: the best bound found, and CROWN's with its default slopes (both
        capped by the objective's interval in ``bounds``), so that a caller sees what the optimisation paid.
    """
    if graph.nodes[objective].dim != 1:
        raise ValueError(f"the objective must be a scalar node, node {objective} has dimension {graph.nodes[objective].dim}")
    bounds = bounds if bounds is not None else crown_bounds(graph)
    B = graph.batch
    ones = torch.ones(B, 1, 1, dtype=torch.float64, device=graph.device)
    with torch.no_grad():
        crown = backward(graph, objective, ones, bounds)[:, 0]
    if objective in bounds.upper:  # never looser than the interval the bounds already hold (IBP's, at least)
        crown = torch.minimum(crown, bounds.upper[objective][:, 0])
    best = crown.clone()
    if alpha_steps > 0:
        acts = [j for j in range(objective + 1) if graph.nodes[j].kind == "act" and not graph.nodes[j].is_difference]
        params: dict[int, tuple[Tensor, Tensor]] = {}
        ranges: dict[int, tuple[float, float]] = {}
        for j in acts:
            node = graph.nodes[j]
            l, u = bounds.pre(graph, j)
            k_l, k_u = default_slopes(node.act, l, u, node.lo, node.hi)
            lo_k, hi_k = slope_range(node.act)
            ranges[j] = (lo_k, hi_k)
            params[j] = (k_l.clone().requires_grad_(True), k_u.clone().requires_grad_(True))
        opt = torch.optim.Adam([p for pair in params.values() for p in pair], lr=alpha_lr * 0.25)
        for _ in range(int(alpha_steps)):
            ub = backward(graph, objective, ones, bounds, params)[:, 0]
            with torch.no_grad():
                best = torch.minimum(best, ub.detach())
            opt.zero_grad()
            ub.sum().backward()
            opt.step()
            with torch.no_grad():
                for j, (k_l, k_u) in params.items():
                    lo_k, hi_k = ranges[j]
                    k_l.clamp_(lo_k, hi_k)
                    k_u.clamp_(lo_k, hi_k)
        with torch.no_grad():
            best = torch.minimum(best, backward(graph, objective, ones, bounds, params)[:, 0])
    if not bool(torch.isfinite(best).all()):
        best = no_bound_if_not_finite(best)
    return best, crown


@dataclasses.dataclass(frozen=True)
class StepPass:
    """One pass of :func:`stepwise_passes`.

    Attributes:
        k: the number of steps whose terms the pass bounds (1 … T).
        upper: CROWN's upper bound of the sum of those terms, ``(B,)``.
        per_input: the pass's coefficient of every input node, ``(B, 1, d_i)`` (what each input carries).
        bounds: the intervals, refined up to the last term of step k.
    """

    k: int
    upper: Tensor
    per_input: dict[int, Tensor]
    bounds: Bounds


def stepwise_passes(graph: Graph, terms: Sequence[Sequence[int]], bounds: Bounds, cuts: tuple[int, ...] = ()
                    ) -> Iterator[StepPass]:
    """The step-by-step refinement of a sum of scalar terms: for k = 1, 2, …, refine the intervals up to the last
    term of step k (:func:`crown_bounds` with ``upto``), then bound the sum of the terms of steps 1 … k in one
    backward pass (so the cancellations between them are kept) and maximise it over the input boxes.

    The one home of the refinement behind :func:`certify.certificate.propagation_rise`, the branch and bound on
    the δ-box and the certificate of an initial set: each turns the k-th pass into its bound P_k and decides
    when to stop (the caller stops consuming the iterator).

    Args:
        graph: the graph.
        terms: per step, its scalar term nodes (e.g. ψ(x_t), or ψ(x_t) and −ψ(x_t^nom)), in topological order.
        bounds: the starting intervals (IBP's, or intervals already sound for this graph's boxes), extended in
            place.
        cuts: passed to :func:`crown_bounds` (their intervals are refined too).
    """
    ones = torch.ones(graph.batch, 1, 1, dtype=torch.float64, device=graph.device)
    done: list[int] = []
    for k, step in enumerate(terms, start=1):
        last = max(step)
        bounds = crown_bounds(graph, cuts=cuts, upto=last, bounds=bounds)
        const, per_input = linear_upper(graph, last, ones, bounds,
                                        extra={c: ones for c in done + [t for t in step if t != last]})
        ub = const[:, 0]
        for i, a in per_input.items():
            node = graph.nodes[i]
            ub = ub + (a @ node.center.unsqueeze(-1))[:, 0, 0] + (a.abs() @ node.radius.unsqueeze(-1))[:, 0, 0]
        done += list(step)
        yield StepPass(k, ub, per_input, bounds)


def node_interval(graph: Graph, bounds: Bounds, node: int) -> tuple[Tensor, Tensor]:
    """The interval of a scalar node, ``(B,)`` each: an activation's from its refined input (its own interval is
    only IBP's), any other node's as ``bounds`` hold it."""
    n = graph.nodes[node]
    if n.kind == "act":
        lo, hi = _act_interval(n, bounds.lower, bounds.upper)
        return lo[:, 0], hi[:, 0]
    return bounds.lower[node][:, 0], bounds.upper[node][:, 0]


def reaches_cap(graph: Graph, bounds: Bounds, node: int, floor: Tensor, cap: Tensor) -> bool:
    """Whether ψ's interval at ``node`` covers its whole range above ``floor`` (its upper end within 1 % of
    ``floor + cap``) for every batch element: the step-by-step refinement's sign that later steps cannot be
    bounded below their cap (``stop_at_cap``)."""
    return bool((node_interval(graph, bounds, node)[1] >= floor + 0.99 * cap).all())


class CapStop:
    """When the step-by-step refinement stops (``stop_at_cap``): after ``patience`` consecutive steps k < T whose ψ
    interval reaches its cap (:func:`reaches_cap`; the intervals only widen later, so later steps cannot be bounded
    below their cap in practice).  0: never.  The one home of that rule for every P_k loop."""

    def __init__(self, patience: int, horizon: int) -> None:
        self.patience, self.horizon, self.run = int(patience), int(horizon), 0

    def __call__(self, k: int, at_cap: bool) -> bool:
        """Record step k (``at_cap``: whether its interval reached the cap); whether to stop after it."""
        self.run = self.run + 1 if at_cap else 0
        return bool(self.patience) and self.run >= self.patience and k < self.horizon


def no_bound_if_not_finite(bound: Tensor) -> Tensor:
    """``bound`` with every entry that is not finite (NaN or −inf from a pass that overflowed) read as +inf: no
    bound, so that a minimum over bounds never picks it."""
    return torch.where(torch.isfinite(bound), bound, torch.full_like(bound, math.inf))
