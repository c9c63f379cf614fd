"""Certificates of a whole initial set: every initial state of an env's reset support at once.

The per-state certificate (:func:`certify.certificate.propagation_rise`) bounds the rise
R(s_0, δ) = Σ_{t=1..T} ψ(x_t) − ψ(x_t^nom) from given initial states.  Here s_0 ranges over the observation box
of a region of the env's start parameter (:class:`envs.initial_set.InitialSet`), and one bound holds for all of
them.  The bounds of a box (:data:`SET_BOUNDS`), all by backward CROWN and refined step by step as the
per-state bound is, with the cap Σ_{t>k} (sup ψ − min_{s_0} ψ(x_t^nom)) for the steps after k (sound for every
k, so the least is kept):

* :func:`set_difference_rise` (the default): the clean loop from the box, and beside it the loop's difference
  graph (:mod:`certify.propagation.difference`), whose nodes are how far each node of the loop moves under the
  perturbation; its objective is the rise itself.  The relaxations' gaps grow with the box's width times ε.
* :func:`set_propagation_rise`: the perturbed and the clean loop unrolled from the same s_0 input
  (``unrolled_graph(..., nominal=True)``), so that what the two trajectories share through s_0 cancels in
  the bound's linear part; the relaxations' gaps grow with the square of the box's width.
* :func:`set_centered_rise`: both of those runs in one difference graph around the box's center (δ = 0), s_0
  moving in its box too, so every relaxation is around an exact point and the clean loop is never bounded over
  the box; the gaps grow with the square of the move.
* :func:`set_difference_or_centered_rise`: the smaller of the difference and the centered bound, the second only
  for the boxes the first leaves above C.  No single bound is the tightest on every box.

:func:`certify_initial_set` splits the start region (branch and bound on the start parameter, each box split in
two along the parameter of largest influence on the bound, the boxes with the least parent bound first) until
every box is certified ≤ C or a time budget runs out.  Its certificate is the largest bound over the boxes (every
initial state of the support lies in one), and ``box_share_certified`` the reset distribution's probability of
the boxes certified ≤ C.  ``python bench/initial_set_search.py`` runs the search with each bound side by side.

All are about the learned loop (f̂, ψ), as the per-state certificates are; ``docs/certificates.md``,
"Whole initial sets".
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from torch import Tensor

from attacks.base import check_eps
from certify.certificate import CertificateConfig, TorchThreads, check_target, found_rise
from certify.closed_loop import ClosedLoop
from certify.propagation.branch import difference_rise
from certify.propagation.crown import (Bounds, CapStop, ibp_bounds, no_bound_if_not_finite, node_interval, reaches_cap,
                                      stepwise_passes)
from certify.propagation.difference import difference_graph
from certify.propagation.graph import Graph
from certify.propagation.loop import least_split, unrolled_graph
from envs.initial_set import InitialSet

__all__ = ["SetBound", "set_propagation_rise", "set_difference_rise", "set_centered_rise",
           "set_difference_or_centered_rise", "SET_BOUNDS", "SetBox", "InitialSetCertificate", "certify_initial_set"]


@dataclasses.dataclass(frozen=True)
class SetBound:
    """The bound of the rise over a batch of initial boxes (each field ``(K,)`` unless stated).

    Attributes:
        rise: min(propagation, cap): a bound of R(s_0, δ) for every s_0 in the box and every δ.
        cap: Σ_t (sup ψ − min_{s_0 ∈ box} ψ(x_t^nom)), with the minimum bounded from below by the propagation.
        influence: ``(K, n)``: |A_i| r_i, the share of the bound's slack that each coordinate i of s_0 carries in
            the last backward pass (A: its coefficient, r: the box's radius).
    """

    rise: Tensor
    cap: Tensor
    influence: Tensor


def set_propagation_rise(loop: ClosedLoop, lo: Tensor, hi: Tensor, eps: float, horizon: int,
                         config: CertificateConfig = CertificateConfig(), give_up_above: float = math.inf) -> SetBound:
    """A sound bound of max_{s_0 ∈ [lo, hi], δ_t ∈ B∞(ε)} R(s_0, δ) per box (module docstring).

    Args:
        loop: the learned closed loop.
        lo: the boxes' lower corners ``(K, n)``; hi: their upper corners (observation units, ℓ∞ boxes).
        eps: the ℓ∞ budget of every δ_t.
        horizon: T.
        config: threads and ``stop_at_cap`` as for the per-state bound.
        give_up_above: stop refining once the first k steps' bound exceeds this for every box (a search that
            splits every box above C passes C: such a box is split whatever the later steps give).  Sound
            either way: the bound returned is one of the P_k.

    The rise splits at every k: P_k = CROWN(Σ_{t≤k} ψ(x_t) − ψ(x_t^nom)) + Σ_{t>k} (sup ψ − min ψ(x_t^nom)); the
    least P_k (P_0 is the cap) is returned, as :func:`certify.certificate.propagation_rise` does for a point.
    """
    eps = check_eps(eps)
    lo, hi = _corners(lo, hi)
    T = int(horizon)
    sup = loop.cost_sup()
    with TorchThreads(config.threads), torch.no_grad():
        radius = 0.5 * (hi - lo)
        graph, objective, _ = unrolled_graph(loop, 0.5 * (lo + hi), eps, T, s0_radius=radius, nominal=True)
        terms = list(graph.nodes[objective].parents)           # ψ(x_1), −ψ(x_1^nom), ψ(x_2), …
        ibp = ibp_bounds(graph)
        bounds = Bounds(dict(ibp.lower), dict(ibp.upper))
        partial: list[Tensor] = []                            # CROWN(Σ_{t≤k} …) for k = 1, 2, …
        influence = torch.zeros_like(lo)
        stop = CapStop(config.stop_at_cap, T)
        for step in stepwise_passes(graph, [terms[2 * t:2 * t + 2] for t in range(T)], bounds):
            bounds, ub, last = step.bounds, step.upper, terms[2 * step.k - 1]
            partial.append(no_bound_if_not_finite(ub))
            influence = step.per_input[0][:, 0].abs() * radius     # node 0 is s_0
            nom_lo = node_interval(graph, bounds, graph.nodes[last].parents[0])[0]
            if stop(step.k, reaches_cap(graph, bounds, terms[2 * step.k - 2], nom_lo, sup - nom_lo)) \
                    or bool((partial[-1] > give_up_above).all()):
                break
        nominal_lo = torch.stack([node_interval(graph, bounds, graph.nodes[terms[2 * t + 1]].parents[0])[0]
                                  for t in range(T)], 1)        # (K, T), as refined as the loop got
        best, cap, _ = least_split(partial, sup - nominal_lo)
    return SetBound(best, cap, influence)


def set_difference_rise(loop: ClosedLoop, lo: Tensor, hi: Tensor, eps: float, horizon: int,
                        config: CertificateConfig = CertificateConfig(), give_up_above: float = math.inf) -> SetBound:
    """A sound bound of max_{s_0 ∈ [lo, hi], δ_t ∈ B∞(ε)} R(s_0, δ) per box:
    :func:`certify.propagation.branch.difference_rise` on the box, the clean loop from it beside the loop's
    difference graph, whose objective is the rise itself.

    Arguments and ``give_up_above`` as for :func:`set_propagation_rise`; ``influence`` comes from s_0's
    coefficients through the joint planes (plus 1e-12 of the radius, so that a box with none splits its widest
    side).
    """
    lo, hi = _corners(lo, hi)
    with TorchThreads(config.threads), torch.no_grad():
        radius = 0.5 * (hi - lo)
        res = difference_rise(loop, 0.5 * (lo + hi), radius, check_eps(eps), horizon,
                              stop_at_cap=config.stop_at_cap, give_up_above=give_up_above)
    return SetBound(res.rise, res.cap, res.influence + 1e-12 * radius)


def set_centered_rise(loop: ClosedLoop, lo: Tensor, hi: Tensor, eps: float, horizon: int,
                      config: CertificateConfig = CertificateConfig(), give_up_above: float = math.inf) -> SetBound:
    """A sound bound of max_{s_0 ∈ [lo, hi], δ_t ∈ B∞(ε)} R(s_0, δ) per box, on the difference graph of both runs
    around the box's center.

    The perturbed and the clean loop from the same s_0 (``unrolled_graph(..., nominal=True)``) go into one
    difference graph (:mod:`certify.propagation.difference`) whose reference is that graph at the box's center
    s̄_0 with δ = 0 (a point, so exact), and where s_0 moves in its box as well as the δ_t in theirs.  The two
    reference runs are the same run, so

        R(s_0, δ) = Σ_t [ψ(x_t) − ψ(x̄_t)] − [ψ(x_t^nom) − ψ(x̄_t^nom)] + Σ_t [ψ(x̄_t) − ψ(x̄_t^nom)],

    the last sum 0 up to rounding (added as computed), the others the Δ nodes of both runs, bounded in one
    backward pass, where their shared move Δs_0 cancels to first order.  Every relaxation is around an exact
    point, so its gap grows with the square of the *move* (the box's radius and ε), not with the clean loop's
    intervals over the box.  P_k and the cap are as for :func:`set_propagation_rise`, with min ψ(x_t^nom) ≥
    ψ(x̄_t^nom) + min Δψ_t^nom.

    Arguments and ``give_up_above`` as for :func:`set_propagation_rise`.
    """
    lo, hi = _corners(lo, hi)
    T = int(horizon)
    sup = loop.cost_sup()
    with TorchThreads(config.threads), torch.no_grad():
        radius = 0.5 * (hi - lo)
        plain, objective, _ = unrolled_graph(loop, 0.5 * (lo + hi), check_eps(eps), T, s0_radius=radius,
                                             nominal=True)
        terms = list(plain.nodes[objective].parents)         # ψ(x_1), −ψ(x_1^nom), ψ(x_2), …
        nominal = [plain.nodes[terms[2 * t + 1]].parents[0] for t in range(T)]   # the ψ(x_t^nom) nodes
        graph, same, delta = difference_graph(plain, [j for j, nd in enumerate(plain.nodes) if nd.kind == "input"])
        ibp = ibp_bounds(graph)
        bounds = Bounds(dict(ibp.lower), dict(ibp.upper))
        bounds.refined.update(same)                           # the reference is a point: its IBP is exact
        reference = torch.stack([bounds.lower[same[terms[2 * t]]][:, 0] + bounds.lower[same[terms[2 * t + 1]]][:, 0]
                                 for t in range(T)], 1)      # ψ(x̄_t) − ψ(x̄_t^nom) (K, T): 0 up to rounding
        partial: list[Tensor] = []
        influence = torch.zeros_like(lo)
        stop = CapStop(config.stop_at_cap, T)
        for step in stepwise_passes(graph, [[delta[terms[2 * t]], delta[terms[2 * t + 1]]] for t in range(T)], bounds):
            bounds, k = step.bounds, step.k
            ub = torch.minimum(step.upper, sum(node_interval(graph, bounds, delta[c])[1] for c in terms[:2 * k]))
            ub = ub + reference[:, :k].sum(1)
            partial.append(no_bound_if_not_finite(ub))
            influence = step.per_input[delta[0]][:, 0].abs() * radius     # node 0 is s_0
            psi_ref = node_interval(graph, bounds, same[terms[2 * k - 2]])[0]
            nom_lo = _nominal_lo(graph, bounds, same, delta, nominal[k - 1])
            if stop(k, reaches_cap(graph, bounds, delta[terms[2 * k - 2]], nom_lo - psi_ref, sup - nom_lo)) \
                    or bool((partial[-1] > give_up_above).all()):
                break
        nominal_lo = torch.stack([_nominal_lo(graph, bounds, same, delta, c) for c in nominal], 1)   # (K, T)
        best, cap, _ = least_split(partial, sup - nominal_lo)
    return SetBound(best, cap, influence + 1e-12 * radius)


#: :func:`set_difference_or_centered_rise` tries the centered bound on a box whose difference bound is above C and at
#: most this many times C (on Ball-Circle the centered bound certified a 1 cm square at 2.3 C and lost at 8 C).
CENTERED_WITHIN = 3.0


def set_difference_or_centered_rise(loop: ClosedLoop, lo: Tensor, hi: Tensor, eps: float, horizon: int,
                                    config: CertificateConfig = CertificateConfig(),
                                    give_up_above: float = math.inf) -> SetBound:
    """The smaller of :func:`set_difference_rise` and :func:`set_centered_rise` per box (both sound), the second
    computed only where the first is above a finite ``give_up_above`` (a search's C: a box certified by the first
    needs no second) and at most :data:`CENTERED_WITHIN` times it (a box far above C is split either way: there
    the centered bound was measured no tighter), and for every box without ``give_up_above``.  The difference
    graph is the tighter on boxes where the clean loop's intervals stay narrow (its gaps grow with the box times
    ε); the centered one where they do not (it never bounds the clean loop over the box), measured in
    ``docs/certificates.md``, "Whole initial sets".

    Arguments as for :func:`set_propagation_rise`; ``influence`` is that of the bound kept.
    """
    first = set_difference_rise(loop, lo, hi, eps, horizon, config, give_up_above)
    if math.isfinite(give_up_above):
        again = ((first.rise > give_up_above) & (first.rise <= CENTERED_WITHIN * give_up_above)).nonzero()[:, 0]
    else:
        again = torch.arange(first.rise.shape[0], device=first.rise.device)
    if again.numel() == 0:
        return first
    lo, hi = _corners(lo, hi)
    second = set_centered_rise(loop, lo[again], hi[again], eps, horizon, config, give_up_above)
    rise, cap, influence = first.rise.clone(), first.cap.clone(), first.influence.clone()
    better = second.rise < rise[again]
    rise[again] = torch.minimum(rise[again], second.rise)
    cap[again] = torch.minimum(cap[again], second.cap)
    influence[again] = torch.where(better[:, None], second.influence, influence[again])
    return SetBound(rise, cap, influence)


def _nominal_lo(graph: Graph, bounds: Bounds, same: list[int], delta: list[int], node: int) -> Tensor:
    """min ψ(x_t^nom) over the box: the reference's value plus the least move of the node."""
    return node_interval(graph, bounds, same[node])[0] + node_interval(graph, bounds, delta[node])[0]


def _corners(lo: Tensor, hi: Tensor) -> tuple[Tensor, Tensor]:
    lo, hi = torch.as_tensor(lo, dtype=torch.float64), torch.as_tensor(hi, dtype=torch.float64)
    if lo.shape != hi.shape or lo.ndim != 2 or bool((hi < lo).any()):
        raise ValueError(f"lo and hi must be (K, n) corners with lo <= hi, got shapes {tuple(lo.shape)}, {tuple(hi.shape)}")
    return lo, hi


#: The bounds of a box of initial states, by name (the first is the search's default).
SET_BOUNDS: dict[str, Callable[..., SetBound]] = {"difference": set_difference_rise, "joint": set_propagation_rise,
                                                  "centered": set_centered_rise,
                                                  "difference+centered": set_difference_or_centered_rise}


@dataclasses.dataclass(frozen=True)
class SetBox:
    """One box of the start region at the end of a search (parameter units).

    Attributes:
        lo: its lower corner; hi: its upper corner.
        bound: the bound of the rise from every initial state in it (its own, or its parent's if not evaluated).
        mass: the reset distribution's probability of the box.
        evaluated: the bound is the box's own (``False``: the search ended before bounding it).
    """

    lo: tuple[float, ...]
    hi: tuple[float, ...]
    bound: float
    mass: float
    evaluated: bool


@dataclasses.dataclass(frozen=True)
class InitialSetCertificate:
    """The certificate of a whole initial set at one (ε, T) (:func:`certify_initial_set`).

    Attributes:
        eps: the budget. horizon: T. target: C.
        certified_rise: the largest bound over the boxes: no initial state of the support and no perturbation
            raises Σψ on f̂ by more.
        box_share_certified: the reset distribution's probability of the boxes certified ≤ C.
        boxes: the boxes the region ended in (:class:`SetBox`).
        evaluated: the boxes bounded along the way (splits included).
        found: the largest rise the sequence attack found from the centers of the worst boxes (a lower bound of
            the worst rise over the set; ``nan`` where not run).
        complete: every box was bounded and the search ended by itself (not by the time budget).
        time_s: wall time.
        method: the bound of each box (a key of :data:`SET_BOUNDS`).
    """

    eps: float
    horizon: int
    target: float
    certified_rise: float
    box_share_certified: float
    boxes: tuple[SetBox, ...]
    evaluated: int
    found: float
    complete: bool
    time_s: float
    method: str = "difference"

    def to_dict(self) -> dict[str, Any]:
        """The JSON form, boxes included."""
        d = dataclasses.asdict(self)
        d["certified_over_found"] = (self.certified_rise / self.found if self.found > 0 else None)
        return d


def _influence_per_parameter(start: InitialSet, lo: np.ndarray, hi: np.ndarray, influence: np.ndarray) -> np.ndarray:
    """How much of each box's s_0 slack each start parameter carries: for parameter j, Σ_i A_i × the width of
    observation coordinate i when only parameter j spans its interval (the others at the box's middle)."""
    mid = 0.5 * (lo + hi)
    full = start.observation_box(lo, hi)
    width = np.maximum(full[1] - full[0], 1e-300)
    per_unit = influence / width                               # |A_i| r_i / (2 r_i) = |A_i| / 2
    out = np.zeros_like(lo)
    for j in range(lo.shape[1]):
        a, b = mid.copy(), mid.copy()
        a[:, j], b[:, j] = lo[:, j], hi[:, j]
        o_lo, o_hi = start.observation_box(a, b)
        out[:, j] = (per_unit * (o_hi - o_lo)).sum(1)
    return out


def certify_initial_set(loop: ClosedLoop, start: InitialSet, eps: float, horizon: int, target: float,
                        config: CertificateConfig = CertificateConfig(), budget_s: float = 60.0,
                        max_boxes: int = 4096, batch: int = 32, attack_boxes: int = 4, method: str = "difference",
                        min_width: float = 2.0 ** -13) -> InitialSetCertificate:
    """Branch and bound over the start region until every box is certified ≤ ``target`` (module docstring).

    Boxes are bounded ``batch`` at a time (in the chunks of ``config.executor``, on its backend, each chunk one
    batched graph on ``config.device``), those whose parent had the smallest bound first (so that a search cut
    short by its budget has certified the most it could); a box above C is split in two at the middle of the
    start parameter that carries most of its bound's s_0 slack (:func:`_influence_per_parameter`), and boxes
    with no probability (outside Ball-Circle's annulus) are dropped.  A bound stops refining once its first
    steps alone exceed C (the box is split either way), and a box is not split along a parameter already at
    ``min_width`` of the region's.  The search stops when no box is open, after
    ``budget_s`` seconds, or at ``max_boxes`` boxes; an open box then keeps its parent's bound, which covers it,
    and counts as not certified.

    Args:
        loop: the learned closed loop.
        start: the env's initial set.
        eps: the ℓ∞ budget of every δ_t.
        horizon: T.
        target: C > 0, the rise a box must be certified below.
        config: how each bound and the attack are run (its ``seed`` seeds the attack).
        budget_s: the time budget of the search in seconds (> 0).
        max_boxes: the most boxes the region is split into.
        batch: boxes per propagation (memory and time grow with it).
        attack_boxes: the sequence attack runs from the centers of this many of the worst boxes (0: not run).
        method: the bound of each box, a key of :data:`SET_BOUNDS`.
        min_width: a box is not split along a parameter whose width is at most this share of the region's
            (2^-13: a 1 mm side on Ball-Circle's 8 m square); a box above C narrow in every parameter is final,
            not certified.  Where even a point's bound is above C (the bound, not the loop, is loose there) the
            search would otherwise split one spot forever, ahead of every box with a larger parent bound.

    Raises:
        ValueError: for a bad budget, box count, batch or method, or a set of another dimension than the loop.
    """
    target = check_target(target)
    if method not in SET_BOUNDS:
        raise ValueError(f"unknown set bound {method!r}; choose from {', '.join(SET_BOUNDS)}")
    if not (budget_s > 0 and math.isfinite(budget_s)):
        raise ValueError(f"the time budget must be a positive number of seconds, got {budget_s}; e.g. --set-budget 60")
    if not 0 < min_width < 1:
        raise ValueError(f"min_width must be a share of the region's width in (0, 1), got {min_width}")
    if int(max_boxes) < 1 or int(batch) < 1 or int(attack_boxes) < 0:
        raise ValueError(f"max_boxes and batch must be >= 1 and attack_boxes >= 0, got {max_boxes}, {batch}, {attack_boxes}")
    if start.obs_dim != loop.state_dim:
        raise ValueError(f"the initial set has {start.obs_dim} observation coordinates but the loop {loop.state_dim}; "
                         "pass the initial set of the env the models were trained on")
    t0 = time.perf_counter()
    open_: list[tuple[float, np.ndarray, np.ndarray, float]] = [(math.inf, start.lo, start.hi, 1.0)]
    done: list[SetBox] = []
    evaluated = 0
    while open_ and time.perf_counter() - t0 < budget_s:
        open_.sort(key=lambda b: b[0])
        take, open_ = open_[:int(batch)], open_[int(batch):]
        lo, hi = np.stack([b[1] for b in take]), np.stack([b[2] for b in take])
        o_lo, o_hi = start.observation_box(lo, hi)
        run = functools.partial(_set_batch, SET_BOUNDS[method], loop, float(eps), int(horizon), config, target,
                                config.executor.worker_threads(config.threads))
        rise_t, influence = config.executor.map_concat(run, torch.as_tensor(o_lo), torch.as_tensor(o_hi))
        evaluated += len(take)
        rise = rise_t.numpy()
        score = _influence_per_parameter(start, lo, hi, influence.numpy())
        splittable = (hi - lo) > min_width * (start.hi - start.lo)
        split = np.where(splittable, score, -np.inf).argmax(1)
        for i, (_, b_lo, b_hi, mass) in enumerate(take):
            if rise[i] <= target or not splittable[i].any() or len(done) + len(open_) + 2 > int(max_boxes):
                done.append(SetBox(tuple(map(float, b_lo)), tuple(map(float, b_hi)), float(rise[i]), mass, True))
            else:
                open_.extend(_halves(start, b_lo, b_hi, int(split[i]), float(rise[i])))
    done.extend(SetBox(tuple(map(float, b_lo)), tuple(map(float, b_hi)), parent, mass, False)
                for parent, b_lo, b_hi, mass in open_)
    share = float(sum(b.mass for b in done if b.bound <= target))
    return InitialSetCertificate(
        eps=float(eps), horizon=int(horizon), target=target, certified_rise=max(b.bound for b in done),
        box_share_certified=min(share, 1.0), boxes=tuple(done), evaluated=evaluated,
        found=_found_at_worst(loop, start, done, eps, horizon, config, attack_boxes), complete=not open_,
        time_s=time.perf_counter() - t0, method=method)


def _set_batch(bound_fn: Callable[..., SetBound], loop: ClosedLoop, eps: float, horizon: int,
               config: CertificateConfig, give_up_above: float, threads: int, lo: Tensor, hi: Tensor
               ) -> tuple[Tensor, Tensor]:
    """``bound_fn`` (a set bound) of one chunk of boxes on ``config.device`` and ``threads`` torch threads:
    ``(rise, influence)`` on the CPU (the executor's chunk function)."""
    device = torch.device(config.device)
    bound = bound_fn(loop.to(device), lo.to(device), hi.to(device), eps, horizon,
                     dataclasses.replace(config, threads=threads), give_up_above=give_up_above)
    return bound.rise.cpu(), bound.influence.cpu()


def _halves(start: InitialSet, lo: np.ndarray, hi: np.ndarray, j: int, parent: float
            ) -> list[tuple[float, np.ndarray, np.ndarray, float]]:
    """The two halves of a box along parameter ``j``, each with its probability; halves with none are dropped."""
    mid = 0.5 * (lo[j] + hi[j])
    left_hi, right_lo = hi.copy(), lo.copy()
    left_hi[j], right_lo[j] = mid, mid
    halves = [(lo, left_hi), (right_lo, hi)]
    masses = start.mass(np.stack([h[0] for h in halves]), np.stack([h[1] for h in halves]))
    return [(parent, a, b, float(m)) for (a, b), m in zip(halves, masses) if m > 0]


def _found_at_worst(loop: ClosedLoop, start: InitialSet, boxes: list[SetBox], eps: float, horizon: int,
                    config: CertificateConfig, k: int) -> float:
    """The largest rise the sequence attack finds from the first observation of the center of each of the ``k``
    boxes with the largest bounds, moved onto the support (``nan`` for k = 0)."""
    if k == 0:
        return math.nan
    worst = sorted(boxes, key=lambda b: -b.bound)[:k]
    centers = start.project(np.stack([0.5 * (np.asarray(b.lo) + np.asarray(b.hi)) for b in worst]))
    o_lo, o_hi = start.observation_box(centers, centers)
    return float(found_rise(loop, torch.as_tensor(0.5 * (o_lo + o_hi)), eps, horizon, config).max())
