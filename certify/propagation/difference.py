"""Difference graphs: bounds on how much a graph's nodes change when some of its inputs move.

For a graph G and a choice of its inputs that *move*, :func:`difference_graph` returns a graph holding G itself
with the moving inputs at their centers (the reference x) and, beside every node j of G, a node for
Δ_j = G_j(x + Δx) − G_j(x), where each moving input moves anywhere in its box around its center:

* an input: Δx_i, free in ``0 ± radius`` (its box's radius if it moves, else 0);
* a linear node: ``Δ W^T`` (the bias cancels); a sum: the sum of the parents' differences;
* an activation σ with pre-activation r: its difference form σ(r + Δ_r) − σ(r), a node of two parents (the
  move and the reference; :meth:`certify.propagation.graph.Graph.difference`), relaxed by planes in both
  (:func:`certify.propagation.relax.relax_difference`).

Every bound that :mod:`certify.propagation.crown` proves on a Δ node holds for G_j(x + Δx) − G_j(x) for every
reference x (the inputs that do not move anywhere in their boxes) and every move at once: differential verification in the manner of ReluDiff
and NeuroDiff (Paulsen, Wang, Wang 2020; Paulsen, Wang, Wang, Wang 2020), here with CROWN's backward passes and
tanh, sigmoid and clamp.  Where G's boxes are wide and the moves small (a whole initial set under an
ε-perturbation), the mean-value planes' gaps grow with the product of the two widths, not with the square of
G's, which is what bounding the two trajectories apart pays.

The nodes are interleaved (G's node j, then its Δ node), so a refinement that stops at some node of one stage
(:func:`certify.propagation.crown.crown_bounds` with ``upto``) has refined both trajectories up to there.
"""

from __future__ import annotations

from collections.abc import Collection

import torch

from certify.propagation.graph import Graph

__all__ = ["difference_graph"]


def difference_graph(graph: Graph, moving: Collection[int]) -> tuple[Graph, list[int], list[int]]:
    """G with a difference node beside each of its nodes (module docstring).

    Args:
        graph: G, plain nodes only.
        moving: the input nodes of G that move in their boxes (in the reference they sit at their centers).

    Returns:
        ``(D, same, delta)``: the graph, and for each node j of G the indices in D of its copy and of its
        difference node.

    Raises:
        ValueError: for a moving node that is not an input, or a graph that already has difference nodes.
    """
    moving = set(moving)
    for i in moving:
        if not 0 <= i < len(graph) or graph.nodes[i].kind != "input":
            raise ValueError(f"node {i} is not an input of the graph; only inputs move")
    out = Graph(graph.batch, graph.device)
    same: list[int] = []
    delta: list[int] = []
    for j, node in enumerate(graph.nodes):
        name = node.name
        if node.is_difference:
            raise ValueError(f"node {j} ({name!r}) is already a difference node")
        if node.kind == "input":
            moves = j in moving
            same.append(out.input(node.center, 0.0 if moves else node.radius, name=name))
            zero = torch.zeros(graph.batch, node.dim, dtype=torch.float64, device=graph.device)
            delta.append(out.input(zero, node.radius if moves else 0.0, name=f"d.{name}"))
        elif node.kind == "linear":
            same.append(out.linear(same[node.parents[0]], node.weight, node.bias, name=name))
            delta.append(out.linear(delta[node.parents[0]], node.weight, None, name=f"d.{name}"))
        elif node.kind == "add":
            same.append(out.add(*(same[p] for p in node.parents), name=name))
            delta.append(out.add(*(delta[p] for p in node.parents), name=f"d.{name}"))
        else:
            p = node.parents[0]
            same.append(out.act(same[p], node.act, node.lo, node.hi, name=name))
            delta.append(out.difference(delta[p], same[p], node.act, node.lo, node.hi, name=f"d.{name}"))
    return out, same, delta
