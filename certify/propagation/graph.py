"""The computational graph that linear bounds are propagated through.

A :class:`Graph` is a list of nodes in topological order (every node's parents come before it), each a
batch of vectors ``(B, d)``:

* ``input``: a free variable in the ℓ∞ box ``center ± radius`` (radius 0 makes it a constant);
* ``linear``: ``x W^T + b`` of one parent (``W`` shared by the batch, ``b`` of shape ``(d,)`` or ``(B, d)``);
* ``add``: the sum of its parents (same dimension);
* ``act``: an elementwise activation of one parent: ``tanh``, ``sigmoid``, ``relu`` or ``clamp`` (to
  ``[lo, hi]`` per coordinate, ``±inf`` allowed);  or, made by :meth:`Graph.difference`, its *difference
  form* of two parents ``(x, r)``: ``σ(r + x) − σ(r)``, how much the activation's output moves when its input
  ``r`` moves by ``x`` (the difference graphs of :mod:`certify.propagation.difference`).

That is enough for the project's MLPs with folded normalisation, the observation clip, the action clamp,
residual dynamics and a sigmoid cost, and for any unrolled composition of them.  Everything is float64.
"""

from __future__ import annotations

import dataclasses

import torch
from torch import Tensor, nn

from certify.propagation.relax import derivative_range

__all__ = ["Graph", "Node", "ACTIVATIONS", "activate", "act_interval"]

_ULPS = 8 * torch.finfo(torch.float64).eps

#: The elementwise activations the relaxations know (:mod:`certify.propagation.relax`).
ACTIVATIONS: tuple[str, ...] = ("tanh", "sigmoid", "relu", "clamp")


@dataclasses.dataclass(eq=False)
class Node:
    """One node of a :class:`Graph` (see the module docstring for the kinds)."""

    kind: str
    parents: tuple[int, ...]
    dim: int
    name: str = ""
    weight: Tensor | None = None
    bias: Tensor | None = None
    act: str | None = None
    lo: Tensor | None = None
    hi: Tensor | None = None
    center: Tensor | None = None
    radius: Tensor | None = None

    @property
    def is_difference(self) -> bool:
        """An ``act`` node in difference form (:meth:`Graph.difference`): parents ``(x, r)``."""
        return self.kind == "act" and len(self.parents) == 2


class Graph:
    """A batch of computational graphs sharing their structure and weights (see the module docstring).

    Args:
        batch: B, the number of independent problems (e.g. initial states) bounded together.
        device: the torch device of every tensor of the graph (its inputs, weights and bounds).
    """

    def __init__(self, batch: int, device: torch.device | str = "cpu") -> None:
        if int(batch) < 1:
            raise ValueError(f"batch must be >= 1, got {batch}")
        self.batch = int(batch)
        self.device = torch.device(device)
        self.nodes: list[Node] = []

    def __len__(self) -> int:
        return len(self.nodes)

    def _append(self, node: Node) -> int:
        for p in node.parents:
            if not 0 <= p < len(self.nodes):
                raise ValueError(f"parent {p} of node {node.name!r} does not exist yet (nodes are added in order)")
        self.nodes.append(node)
        return len(self.nodes) - 1

    def _vec(self, x: Tensor | float, dim: int, what: str, batched: bool) -> Tensor:
        t = torch.as_tensor(x, dtype=torch.float64, device=self.device)
        shape = (self.batch, dim) if batched else (dim,)
        if t.ndim == 0:
            t = t.expand(*shape)
        if batched and t.ndim == 1:
            t = t.expand(self.batch, dim)
        if tuple(t.shape) != shape:
            raise ValueError(f"{what} must have shape {shape} (or broadcast to it), got {tuple(t.shape)}")
        return t.contiguous()

    # -- building ------------------------------------------------------------------------------------------
    def input(self, center: Tensor, radius: Tensor | float = 0.0, name: str = "") -> int:
        """A free variable in ``center ± radius`` (ℓ∞ box); ``center`` is ``(B, d)``, ``radius`` ≥ 0."""
        center = torch.as_tensor(center, dtype=torch.float64)
        if center.ndim != 2 or center.shape[0] != self.batch:
            raise ValueError(f"input center must have shape ({self.batch}, d), got {tuple(center.shape)}")
        d = int(center.shape[1])
        radius_t = self._vec(radius, d, "radius", batched=True)
        if bool((radius_t < 0).any()) or not bool(torch.isfinite(radius_t).all()):
            raise ValueError("an input's radius must be finite and >= 0")
        return self._append(Node("input", (), d, name, center=center, radius=radius_t))

    def linear(self, x: int, weight: Tensor, bias: Tensor | None = None, name: str = "") -> int:
        """``x W^T + b``."""
        w = torch.as_tensor(weight, dtype=torch.float64)
        if w.ndim != 2 or w.shape[1] != self.nodes[x].dim:
            raise ValueError(f"weight of {name!r} must have shape (out, {self.nodes[x].dim}), got {tuple(w.shape)}")
        out = int(w.shape[0])
        b = torch.zeros(out, dtype=torch.float64, device=self.device) if bias is None else \
            torch.as_tensor(bias, dtype=torch.float64)
        if tuple(b.shape) not in ((out,), (self.batch, out)):
            raise ValueError(f"bias of {name!r} must have shape ({out},) or ({self.batch}, {out}), got {tuple(b.shape)}")
        return self._append(Node("linear", (x,), out, name, weight=w.contiguous(), bias=b.contiguous()))

    def add(self, *xs: int, name: str = "") -> int:
        """The sum of ``xs`` (all of one dimension)."""
        if len(xs) < 1:
            raise ValueError("add needs at least one parent")
        dims = {self.nodes[x].dim for x in xs}
        if len(dims) != 1:
            raise ValueError(f"add {name!r}: parents have dimensions {sorted(dims)}, they must agree")
        return self._append(Node("add", tuple(xs), dims.pop(), name))

    def act(self, x: int, kind: str, lo: Tensor | float | None = None, hi: Tensor | float | None = None,
            name: str = "") -> int:
        """Elementwise ``kind`` of ``x``; ``clamp`` takes ``lo`` and ``hi`` (per coordinate or scalar)."""
        if kind not in ACTIVATIONS:
            raise ValueError(f"unknown activation {kind!r}; choose from {', '.join(ACTIVATIONS)}")
        d = self.nodes[x].dim
        lo_t = hi_t = None
        if kind == "clamp":
            if lo is None or hi is None:
                raise ValueError("clamp needs lo and hi (use ±inf for an open side)")
            lo_t, hi_t = self._vec(lo, d, "lo", False), self._vec(hi, d, "hi", False)
            if bool((lo_t > hi_t).any()):
                raise ValueError("clamp needs lo <= hi in every coordinate")
        return self._append(Node("act", (x,), d, name, act=kind, lo=lo_t, hi=hi_t))

    def difference(self, x: int, r: int, kind: str, lo: Tensor | float | None = None,
                   hi: Tensor | float | None = None, name: str = "") -> int:
        """Elementwise ``σ(r + x) − σ(r)`` of nodes ``x`` (the move) and ``r`` (the reference), σ = ``kind``.

        Relaxed by :func:`certify.propagation.relax.relax_difference` over the intervals of both parents.
        """
        if self.nodes[x].dim != self.nodes[r].dim:
            raise ValueError(f"difference {name!r}: the move has dimension {self.nodes[x].dim} and the reference "
                             f"{self.nodes[r].dim}; they must agree")
        j = self.act(x, kind, lo, hi, name)
        self.nodes[j].parents = (x, r)
        return j

    def sequential(self, x: int, module: nn.Module, name: str = "") -> int:
        """Append an ``nn.Sequential`` of Linear / Tanh / ReLU / Sigmoid layers applied to node ``x``."""
        kinds = {nn.Tanh: "tanh", nn.ReLU: "relu", nn.Sigmoid: "sigmoid"}
        for i, layer in enumerate(module):
            if isinstance(layer, nn.Linear):
                b = layer.bias.detach() if layer.bias is not None else None
                x = self.linear(x, layer.weight.detach(), b, name=f"{name}.{i}")
            elif type(layer) in kinds:
                x = self.act(x, kinds[type(layer)], name=f"{name}.{i}")
            elif isinstance(layer, nn.Identity):
                continue
            else:
                raise TypeError(f"layer {i} of {name!r} is {type(layer).__name__}; bound propagation supports "
                                "Linear, Tanh, ReLU, Sigmoid (fold normalisations into the Linear layers)")
        return x

    # -- evaluation ----------------------------------------------------------------------------------------
    def evaluate(self, values: dict[int, Tensor] | None = None, upto: int | None = None) -> list[Tensor]:
        """Exact forward evaluation; ``values`` gives each input's value (default its center).

        Returns every node's value ``(B, d)`` up to node ``upto`` (default all).
        """
        values = values or {}
        out: list[Tensor] = []
        last = len(self.nodes) if upto is None else upto + 1
        for j, node in enumerate(self.nodes[:last]):
            if node.kind == "input":
                v = values.get(j, node.center)
            elif node.kind == "linear":
                v = out[node.parents[0]] @ node.weight.T + node.bias
            elif node.kind == "add":
                v = out[node.parents[0]]
                for p in node.parents[1:]:
                    v = v + out[p]
            elif node.is_difference:
                x, r = out[node.parents[0]], out[node.parents[1]]
                v = activate(node, r + x) - activate(node, r)
            else:
                v = activate(node, out[node.parents[0]])
            out.append(v)
        return out


def activate(node: Node, x: Tensor) -> Tensor:
    """The activation σ of an ``act`` node applied to ``x`` (of a difference node: σ itself, not the difference)."""
    if node.act == "tanh":
        return torch.tanh(x)
    if node.act == "sigmoid":
        return torch.sigmoid(x)
    if node.act == "relu":
        return torch.relu(x)
    return torch.maximum(torch.minimum(x, node.hi), node.lo)


def act_interval(node: Node, l: Tensor, u: Tensor, ref: tuple[Tensor, Tensor] | None = None) -> tuple[Tensor, Tensor]:
    """The interval of an ``act`` node's output when its input lies in ``[l, u]`` (and a difference node's
    reference in ``ref``).

    A plain activation is non-decreasing, so its ends are σ(l) and σ(u).  A difference node's output is
    σ'(ξ)·x for some ξ in the hull of ``ref`` and ``ref + [l, u]`` (mean value theorem; for clamp and ReLU the
    same holds with σ' ∈ [0, 1]), so with ``[s_lo, s_hi]`` the range of σ' on that hull its ends are
    ``min(s_lo l, s_hi l)`` and ``max(s_lo u, s_hi u)``.
    """
    if not node.is_difference:
        return activate(node, l), activate(node, u)
    if ref is None:
        raise ValueError(f"the difference node {node.name!r} needs its reference's interval")
    s_lo, s_hi = derivative_range(node.act, ref[0] + torch.clamp(l, max=0.0), ref[1] + torch.clamp(u, min=0.0),
                                  node.lo, node.hi)
    margin = _ULPS * (1.0 + torch.maximum(l.abs(), u.abs()))
    return torch.minimum(s_lo * l, s_hi * l) - margin, torch.maximum(s_lo * u, s_hi * u) + margin
