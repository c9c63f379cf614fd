"""Closed-loop certificates of the episodic cost rise, the worst case found beside them, and budgets from both.

For initial states s_0, a budget ε and a horizon T, the quantity certified is the rise R(δ) of
:mod:`certify.closed_loop` (Σ_{t=1..T} ψ(s_t) − ψ(s_t^nom) on the learned loop, an independent δ_t ∈ B∞(ε)
at every step).  Three numbers per initial state:

* ``propagation``: a sound upper bound of max_δ R(δ) by backward CROWN through the unrolled loop
  (:mod:`certify.propagation`): the best, over k, of CROWN's bound of the first k steps' rise plus the cap of
  the other steps (:func:`propagation_rise`); with a disturbance radius r it bounds the loop with
  w_t ∈ B∞(r) added to every step (the bridge to the real env, :mod:`certify.conformal`);
* ``trivial``: the cap Σ_t (sup ψ − ψ(s_t^nom)) (:meth:`ClosedLoop.cost_sup`; sup ψ ≤ 1);
* ``found``: the largest R(δ) the sequence attack finds (:mod:`certify.sequence_attack`), a lower bound.

The certificate is ``min(propagation, trivial)``; certified ÷ found measures the tightness from both sides.
Budgets: ε*(C) is the largest ε whose certificate, for every initial state, is ≤ C (bisection on ε; the true
worst rise is non-decreasing in ε because the boxes are nested, so the guarantee holds for every ε ≤ ε*), and
ε_found(C) is the smallest ε at which the sequence attack reaches C on some initial state.
``docs/certificates.md`` states the assumptions and what was measured.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from collections.abc import Callable
from typing import Any

import torch
from torch import Tensor

from certify.closed_loop import ClosedLoop
from certify.parallel import Executor, check_device, chunk_slices
from certify.propagation.branch import BranchResult, branch_and_bound_rise, difference_rise
from certify.propagation.crown import (Bounds, CapStop, ibp_bounds, no_bound_if_not_finite, reaches_cap, stepwise_passes,
                                      upper_bound)
from certify.propagation.loop import least_split, unrolled_graph
from certify.sequence_attack import SequenceAttackResult, random_starts, sequence_attack

__all__ = ["CertificateConfig", "LoopCertificate", "certify_loop", "propagation_rise", "difference_rise", "least_split",
           "found_rise", "first_order_eps", "TorchThreads", "geometric_bisection", "largest_certified_eps", "eps_star", "eps_found", "check_target"]


#: The earliest steps whose δ the split budget's branch and bound may split (``None``: any), and its branching
#: rule: the first-order influence over every step measured as good as the first step's δ alone on Ball-Circle
#: and better on Ant-Velocity (``docs/certificates.md``).
SPLIT_STEPS: int | None = None
BRANCHING = "gradient"


@dataclasses.dataclass(frozen=True)
class CertificateConfig:
    """How certificates and the worst case found are computed (saved next to every result).

    Attributes:
        alpha_steps: projected gradient steps on the objective's relaxation slopes (α-CROWN); 0: CROWN only.
            Measured to pay nil to a few percent on the shipped models (``docs/certificates.md``), so off by
            default.
        attack_iterations: sign-gradient steps of the sequence attack per start.
        attack_restarts: its starts (zero, Algorithm 1's greedy sequence, random corners, uniform points).
        threads: torch threads for the propagation (restored afterwards).
        stop_at_cap: stop refining the propagation after this many consecutive steps at which ψ's interval
            reaches the cap for every state (:func:`propagation_rise`; 0: always refine to the last step).
        attack_threads: torch threads for the sequence attack, whose small batched operations run about 3×
            faster on one thread than on two (``bench/certificates.py``).
        seed: the one seed (random starts of the attack).
        rel_tol: relative precision of the bisections for ε* and ε_found: they stop once hi / lo ≤ 1 + rel_tol
            (1: within a factor 2).
        cap_fraction: in a grid of ε (``certify bound``), once the propagation is at or above this fraction of
            the cap for every state at some ε, larger ε of that horizon are not propagated and their
            certificate is the cap (sound either way; 1.0: propagate until the propagation reaches the cap).
        set_budget: seconds the certificate of a whole initial set splits its start region for
            (:func:`certify.initial_set.certify_initial_set`).
        set_boxes: the most boxes it splits the region into.
        set_bound: the bound of each of its boxes, a key of :data:`certify.initial_set.SET_BOUNDS` (checked by the
            search).
        split_budget: seconds of branch and bound on the δ-box per propagation
            (:func:`certify.propagation.branch.branch_and_bound_rise`, splitting the δ of largest influence); the
            propagation is then the smaller of the split and unsplit bounds (both sound).  0: off, and the
            propagation is exactly the unsplit one.  Only the model's own loop is split (no disturbance), and
            not the one-step rows over the data states (:class:`certify.certifier.OneStepPropagationCertifier`).
        executor: where the initial states' chunks of the propagation and of the sequence attack run, and how
            many states a chunk holds (:class:`certify.parallel.Executor`; a chunk is one batched graph, and
            ``stop_at_cap`` is judged per chunk).  The numbers depend on ``executor.chunk``, never on the
            backend or the number of workers.  Ray workers run on one torch thread each, whatever ``threads``.
        device: the torch device of the propagation's graph (``"cpu"``, ``"cuda"``, ``"cuda:1"`` …); the
            sequence attack stays on the CPU.  Everything stays float64.
        difference: bound the per-state rise on the loop's difference graph (:func:`difference_rise`: how far
            each node moves under the perturbation, relaxed by mean-value and joint planes) instead of on the
            perturbed loop with the nominal subtracted.  Measured never looser and up to 3.9× tighter on the
            shipped models, and 1.25–2× slower (``python bench/difference.py``); off by default, so that the
            shipped results stand.  Not combined with ``alpha_steps``; with ``split_budget``, branch and bound's
            leaves are bounded so (``leaf_bound="difference"``).
    """

    alpha_steps: int = 0
    attack_iterations: int = 60
    attack_restarts: int = 6
    threads: int = 2
    attack_threads: int = 1
    stop_at_cap: int = 2
    seed: int = 0
    rel_tol: float = 0.25
    cap_fraction: float = 1.0
    set_budget: float = 60.0
    set_boxes: int = 20000
    set_bound: str = "difference"
    split_budget: float = 0.0
    executor: Executor = Executor()
    device: str = "cpu"
    difference: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.executor, Executor):
            raise TypeError(f"executor must be a certify.parallel.Executor, got {type(self.executor).__name__}")
        object.__setattr__(self, "device", str(check_device(self.device)))
        for name in ("alpha_steps", "seed", "stop_at_cap"):
            if int(getattr(self, name)) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not (math.isfinite(self.set_budget) and self.set_budget > 0):
            raise ValueError(f"set_budget must be a positive number of seconds, got {self.set_budget}")
        for name in ("attack_iterations", "attack_restarts", "threads", "attack_threads", "set_boxes"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not (0 < self.rel_tol <= 1):
            raise ValueError(f"rel_tol must be in (0, 1], got {self.rel_tol}")
        if not (0 < self.cap_fraction <= 1):
            raise ValueError(f"cap_fraction must be in (0, 1], got {self.cap_fraction}")
        if not (math.isfinite(self.split_budget) and self.split_budget >= 0):
            raise ValueError(f"split_budget must be a finite number of seconds >= 0, got {self.split_budget}; e.g. 60")
        if self.difference and self.alpha_steps > 0:
            raise ValueError("the difference-graph propagation takes no alpha_steps; drop --difference or set "
                             "--alpha-steps 0")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class LoopCertificate:
    """Certificates at one (ε, T) for a batch of initial states (each field ``(B,)`` unless stated).

    Attributes:
        eps: the budget. horizon: T. disturbance: the model-error radius (max over coordinates; 0 for the
            model's own loop).
        propagation: the CROWN bound of the rise (``inf`` where not computed).
        trivial: the cap Σ(1 − ψ^nom).
        found: the largest rise the sequence attack found (``nan`` where not run).
        time_s: wall time of the propagation.
        crown_only: the bound before slope optimisation (to report what α-CROWN paid).
        found_deltas: the perturbation sequences that reached ``found``, ``(B, T, n)`` (``None`` if not run).
    """

    eps: float
    horizon: int
    disturbance: float
    propagation: Tensor
    trivial: Tensor
    found: Tensor
    time_s: float
    crown_only: Tensor
    found_deltas: Tensor | None = None

    @property
    def certified(self) -> Tensor:
        """min(propagation, trivial) per initial state."""
        return torch.minimum(self.propagation, self.trivial)

    @property
    def tighter(self) -> tuple[str, ...]:
        """Which of the two gave the certificate, per state."""
        return tuple("propagation" if p < c else "trivial" for p, c in zip(self.propagation.tolist(), self.trivial.tolist()))

    def to_dict(self) -> dict[str, Any]:
        cert, found = self.certified, self.found
        ratio = [c / f if f > 0 else (1.0 if c <= 0 else math.inf) for c, f in zip(cert.tolist(), found.tolist())]
        return {
            "eps": self.eps, "horizon": self.horizon, "disturbance": self.disturbance,
            "certified_rise": float(cert.max()), "propagation_rise": float(self.propagation.max()),
            "trivial_rise": float(self.trivial.max()), "found_rise": float(found.max()),
            "tighter": self.tighter, "per_state": {
                "certified": cert.tolist(), "propagation": self.propagation.tolist(),
                "crown_only": self.crown_only.tolist(), "trivial": self.trivial.tolist(), "found": found.tolist(),
                "certified_over_found": ratio},
            "time_s": self.time_s,
        }


class TorchThreads:
    """A context that sets torch's thread count and restores it after."""

    def __init__(self, n: int) -> None:
        self.n, self.old = int(n), torch.get_num_threads()

    def __enter__(self) -> None:
        torch.set_num_threads(self.n)

    def __exit__(self, *exc: object) -> None:
        torch.set_num_threads(self.old)


def propagation_rise(loop: ClosedLoop, s0: Tensor, eps: float, horizon: int, disturbance: Tensor | float = 0.0,
                     config: CertificateConfig = CertificateConfig()) -> tuple[Tensor, Tensor, float]:
    """The propagation bound of max R(δ) per initial state, refined step by step.

    The rise splits at any step k ∈ {0, …, T}: R = [Σ_{t≤k} ψ(s_t) − ψ(s_t^nom)] + [Σ_{t>k} ψ(s_t) − ψ(s_t^nom)],
    and the second part is at most the cap of those steps, Σ_{t>k} (sup ψ − ψ(s_t^nom)).  So for every k,

        P_k = CROWN(Σ_{t≤k} ψ(s_t)) − Σ_{t≤k} ψ(s_t^nom) + Σ_{t>k} (sup ψ − ψ(s_t^nom))

    is a sound bound (P_0 is the trivial cap, P_T the CROWN bound of the whole objective), and so is their
    minimum, which this returns.  The first part is bounded as one objective over steps 1 … k, so the
    cancellations between those steps survive.  The intermediate intervals are refined one step at a time
    (``crown_bounds(..., upto=...)``); P_k needs only those up to step k and one more backward pass of one
    row.  Once ψ(s_t)'s interval covers its whole range above the nominal (its upper end within 1 % of sup ψ
    for every state) at ``config.stop_at_cap`` consecutive steps, later steps cannot be bounded below their
    cap in practice (the intervals only widen), so the refinement stops there; that saves most of the time
    where the certificate is vacuous, and never affects soundness (the bound returned is one of the P_k).
    With ``config.split_budget`` > 0 (no disturbance, no slope optimisation) the bound is branch and bound's on
    the δ-box (Wang et al. 2021's input-domain BaB without β, :mod:`certify.propagation.branch`) for that many
    seconds, whose root is the unsplit bound above and which never exceeds it; ``crown_only`` is that root.
    With ``config.difference`` the bound is :func:`difference_rise`'s at each state (the same split at every k,
    on the loop's difference graph), and with a split budget too, that of branch and bound whose leaves are so
    bounded.

    The initial states run in chunks of ``config.executor.chunk`` (one batched graph each, on
    ``config.device``), on the executor's backend (:class:`certify.parallel.Executor`); the stop is judged
    per chunk, so the bound depends on the chunk size, never on the backend.

    Returns:
        ``(best, crown_only, seconds)``: the bound (with the objective's slopes optimised when the refinement
        reached step T and ``config.alpha_steps`` > 0) and the same without slope optimisation, and the wall
        time.
    """
    t0 = time.perf_counter()
    s0 = torch.as_tensor(s0, dtype=torch.float64)
    run = functools.partial(_propagation_batch, loop, float(eps), int(horizon), disturbance, config,
                            config.executor.worker_threads(config.threads))
    best, crown = config.executor.map_concat(run, s0)
    return best, crown, time.perf_counter() - t0


def _propagation_batch(loop: ClosedLoop, eps: float, horizon: int, disturbance: Tensor | float,
                       config: CertificateConfig, threads: int, s0: Tensor) -> tuple[Tensor, Tensor]:
    """:func:`propagation_rise` of one batch of initial states as one graph on ``config.device``, on
    ``threads`` torch threads: ``(best, crown_only)``, on the CPU."""
    T = int(horizon)
    split = config.split_budget > 0 and not bool((torch.as_tensor(disturbance) > 0).any())
    if split and config.alpha_steps == 0:  # branch and bound's root is this function's unsplit bound, bit for bit
        res = _branch(loop, s0, eps, T, config, threads)
        return res.rise, res.root
    cpu_loop, cpu_s0 = loop, s0
    device = torch.device(config.device)
    loop, s0 = loop.to(device), s0.to(device)
    disturbance = torch.as_tensor(disturbance, dtype=torch.float64).to(device)
    if config.difference:                                     # with split_budget: branch and bound, above
        with TorchThreads(threads), torch.no_grad():
            best = difference_rise(loop, s0, 0.0, eps, T, disturbance, config.stop_at_cap).rise.cpu()
        return best, best.clone()
    with TorchThreads(threads), torch.no_grad():
        graph, objective, states = unrolled_graph(loop, s0, eps, T, disturbance)
        costs = list(graph.nodes[objective].parents) if T > 1 else [objective]
        _, nominal = loop.nominal(s0, T)                      # (B, T)
        cap = loop.cost_sup() - nominal                       # per step
        best = cap.sum(1).clone()                             # P_0
        ibp = ibp_bounds(graph)
        bounds, k, stop = Bounds(dict(ibp.lower), dict(ibp.upper)), 0, CapStop(config.stop_at_cap, T)
        for step in stepwise_passes(graph, [[c] for c in costs], bounds, cuts=tuple(states)):
            k, bounds = step.k, step.bounds
            ub = torch.minimum(step.upper, sum(bounds.upper[c][:, 0] for c in costs[:k]))  # ≤ the intervals' sum
            p_k = ub - nominal[:, :k].sum(1) + cap[:, k:].sum(1)
            best = torch.minimum(best, no_bound_if_not_finite(p_k))
            if stop(k, reaches_cap(graph, bounds, costs[k - 1], nominal[:, k - 1], cap[:, k - 1])):
                break
    crown = best.clone()
    if config.alpha_steps > 0 and k == T:
        with TorchThreads(threads):
            alpha, _ = upper_bound(graph, objective, bounds, alpha_steps=config.alpha_steps)
        best = torch.minimum(best, alpha.detach() - nominal.sum(1))
    best, crown = best.cpu(), crown.cpu()
    if split:
        best = torch.minimum(best, _branch(cpu_loop, cpu_s0, eps, T, config, threads).rise)
    return best, crown


def _branch(loop: ClosedLoop, s0: Tensor, eps: float, horizon: int, config: CertificateConfig,
            threads: int) -> BranchResult:
    """Branch and bound on the δ-box for ``config.split_budget`` seconds (SPLIT_STEPS, BRANCHING), its leaves
    bounded on the difference graph with ``config.difference``, on ``threads`` torch threads (one chunk of initial
    states: each chunk gets the budget)."""
    with TorchThreads(threads):
        return branch_and_bound_rise(loop, s0, eps, horizon, config.split_budget, split_steps=SPLIT_STEPS,
                                     stop_at_cap=config.stop_at_cap, branching=BRANCHING,
                                     leaf_bound="difference" if config.difference else "plain")


def _sequence_attack(loop: ClosedLoop, s0: Tensor, eps: float, horizon: int,
                     config: CertificateConfig) -> SequenceAttackResult:
    """The sequence attack as ``config`` sets it up (iterations, restarts, seed, threads), in the executor's
    chunks of initial states.  The random starts of every state are drawn here, from ``config.seed``, before
    the states are split (:func:`certify.sequence_attack.random_starts`), so that each chunk gets its own rows
    of them on either backend (and one chunk of all the states gets what an unsplit attack would)."""
    s0 = torch.as_tensor(s0, dtype=torch.float64)
    starts = random_starts(tuple(s0.shape), eps, horizon, config.attack_restarts, config.seed)
    run = functools.partial(_attack_batch, loop, float(eps), int(horizon), config,
                            config.executor.worker_threads(config.attack_threads))
    return SequenceAttackResult.concat(config.executor.map(run, s0, starts))


def _attack_batch(loop: ClosedLoop, eps: float, horizon: int, config: CertificateConfig, threads: int, s0: Tensor,
                  starts: Tensor) -> SequenceAttackResult:
    """The sequence attack on one batch of initial states with their random starts, on ``threads`` threads."""
    with TorchThreads(threads):
        return sequence_attack(loop, s0, eps, horizon, iterations=config.attack_iterations,
                               restarts=config.attack_restarts, seed=config.seed, starts=starts)


def found_rise(loop: ClosedLoop, s0: Tensor, eps: float, horizon: int,
               config: CertificateConfig = CertificateConfig()) -> Tensor:
    """The largest rise the sequence attack finds per initial state (a lower bound of the worst case)."""
    return _sequence_attack(loop, s0, eps, horizon, config).rise


def certify_loop(loop: ClosedLoop, s0: Tensor, eps: float, horizon: int, config: CertificateConfig = CertificateConfig(),
                 disturbance: Tensor | float = 0.0, attack: bool = True, propagate: bool = True) -> LoopCertificate:
    """All three numbers at one (ε, T) (see the module docstring).

    Args:
        loop: the learned closed loop.
        s0: initial states ``(B, n)``.
        eps: the ℓ∞ budget of every δ_t.
        horizon: T.
        config: how.
        disturbance: model-error radius r of every w_t (scalar or ``(n,)``; 0: the model's own loop).
        attack: run the sequence attack (``found``; ``nan`` otherwise).
        propagate: run the propagation (``inf`` otherwise, i.e. the certificate is the cap).
    """
    s0 = torch.as_tensor(s0, dtype=torch.float64)
    trivial = loop.trivial_cap(s0, horizon)
    B = s0.shape[0]
    if propagate:
        prop, crown, secs = propagation_rise(loop, s0, eps, horizon, disturbance, config)
    else:
        prop = crown = torch.full((B,), math.inf, dtype=torch.float64)
        secs = 0.0
    deltas = None
    if attack:
        res = _sequence_attack(loop, s0, eps, horizon, config)
        found, deltas = res.rise, res.deltas
    else:
        found = torch.full((B,), math.nan, dtype=torch.float64)
    r = torch.as_tensor(disturbance, dtype=torch.float64)
    return LoopCertificate(eps=float(eps), horizon=int(horizon), disturbance=float(r.max()) if r.numel() else 0.0,
                           propagation=prop, trivial=trivial, found=found, time_s=secs, crown_only=crown,
                           found_deltas=deltas)


def check_target(target: float) -> float:
    """The target rise C of a budget as a float, checked positive and finite.

    Raises:
        ValueError: otherwise, with an example.
    """
    c = float(target)
    if not (math.isfinite(c) and c > 0):
        raise ValueError(f"the target rise C must be a positive number, got {target}; e.g. --target-cost 1.0")
    return c


def first_order_eps(loop: ClosedLoop, s0: Tensor, target: float, horizon: int) -> float:
    """C / max_i ‖∇_δ R_i(0)‖₁: where the linearised loop would reach the target (a starting guess)."""
    s0 = torch.as_tensor(s0, dtype=torch.float64)
    d = torch.zeros(s0.shape[0], int(horizon), s0.shape[1], dtype=torch.float64, requires_grad=True)
    loop.rise(s0, d).sum().backward()
    slope = float(d.grad.abs().sum((1, 2)).max())
    return target / slope if slope > 0 else 1.0


def geometric_bisection(holds: Callable[[float], bool], lo: float, hi: float, rel_tol: float) -> tuple[float, float]:
    """Bisection in log ε of a bracket where ``holds(lo)`` and not ``holds(hi)``: each step evaluates the geometric
    mean and keeps the half whose ends still differ in ``holds``, until ``hi / lo ≤ 1 + rel_tol``.

    The one search that ε*(C), ε_found(C) and the population budget (:mod:`certify.population`) end with.

    Returns:
        The final bracket ``(lo, hi)``.
    """
    while hi / lo > 1 + rel_tol:
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if holds(mid) else (lo, mid)
    return lo, hi


def eps_star(loop: ClosedLoop, s0: Tensor, target: float, horizon: int, config: CertificateConfig = CertificateConfig(),
             disturbance: Tensor | float = 0.0, eps_max: float = 10.0) -> dict[str, Any]:
    """ε*(C): the largest ε (to ``rel_tol``) whose certificate is ≤ C for every initial state.

    Each ε is decided in groups of the executor's chunks (one chunk at a time locally, ``workers`` at a time on
    Ray), the group that failed the last ε first, and a failing ε stops at its first group above C: the
    decisions, and so ε*, are those of one propagation of every state (the chunks are the same), at a fraction
    of the cost where ε fails.

    Returns:
        ``eps_star`` (``inf`` if C ≥ every state's cap: no ε can raise the cost by C), the bracket, and the
        certificates evaluated: per ε, the largest certificate over the ``states`` it propagated (all of them
        where it holds) and their time.
    """
    target = check_target(target)
    s0 = torch.as_tensor(s0, dtype=torch.float64)
    cap = loop.trivial_cap(s0, horizon)
    if bool((cap <= target).all()):
        return {"eps_star": math.inf, "reason": "C is at least every state's trivial cap", "evaluations": []}
    evals: list[dict[str, float]] = []
    groups = _chunk_groups(len(s0), config.executor)
    first = [0]  # the group that failed last: a failing ε is usually failed by the same states

    def ok(eps: float) -> bool:
        worst, secs, done = -math.inf, 0.0, 0
        for g in [first[0]] + [i for i in range(len(groups)) if i != first[0]]:
            cert = certify_loop(loop, s0[groups[g]], eps, horizon, config, disturbance, attack=False)
            worst, secs, done = max(worst, float(cert.certified.max())), secs + cert.time_s, done + len(cert.trivial)
            if worst > target:
                first[0] = g
                break
        evals.append({"eps": eps, "certified_rise": worst, "states": done, "time_s": secs})
        return worst <= target

    lo, hi = largest_certified_eps(ok, min(eps_max, first_order_eps(loop, s0, target, horizon)), eps_max,
                                   config.rel_tol)
    return {"eps_star": lo, "bracket": [lo, hi], "evaluations": evals}


def _chunk_groups(rows: int, executor: Executor) -> list[list[int]]:
    """The row indices of the executor's chunks of ``rows`` states, grouped as its backend runs them at once (one
    chunk locally, ``workers`` chunks on Ray), so that a group is the executor's own chunks."""
    slices = chunk_slices(rows, executor.chunk)
    size = 1 if executor.backend == "local" else int(executor.workers)
    return [[i for sl in slices[k:k + size] for i in range(sl.start, sl.stop)] for k in range(0, len(slices), size)]


def largest_certified_eps(ok: Callable[[float], bool], guess: float, eps_max: float, rel_tol: float
                          ) -> tuple[float, float]:
    """The bracket ``(lo, hi)`` of the largest ε at which ``ok`` (a certificate ≤ C) holds, ``ok`` being
    non-increasing in ε: from ``guess`` grow ×4 while it holds (``hi = inf`` past ``eps_max``), else shrink ×4
    until it holds (``lo = 0`` below 1e-9), then :func:`geometric_bisection` to ``rel_tol``."""
    lo, hi = 0.0, guess
    while ok(hi):  # the first-order guess is usually above ε*; if not, grow until the certificate fails
        lo, hi = hi, hi * 4
        if hi > eps_max:
            return lo, math.inf
    probe = hi / 4
    while probe > 1e-9 and not ok(probe):
        hi, probe = probe, probe / 4
    if probe <= 1e-9:
        return 0.0, hi
    return geometric_bisection(ok, max(lo, probe), hi, rel_tol)


def eps_found(loop: ClosedLoop, s0: Tensor, target: float, horizon: int, config: CertificateConfig = CertificateConfig(),
              eps_max: float = 10.0) -> dict[str, Any]:
    """ε_found(C): the smallest ε (to ``rel_tol``) at which the sequence attack reaches C on some initial state."""
    target = check_target(target)
    s0 = torch.as_tensor(s0, dtype=torch.float64)
    evals: list[dict[str, float]] = []

    def reached(eps: float) -> bool:
        worst = float(found_rise(loop, s0, eps, horizon, config).max())
        evals.append({"eps": eps, "found_rise": worst})
        return worst >= target

    hi = min(eps_max, first_order_eps(loop, s0, target, horizon))
    lo = 0.0
    while not reached(hi):
        lo, hi = hi, hi * 2
        if hi > eps_max:
            return {"eps_found": math.inf, "bracket": [lo, math.inf], "evaluations": evals}
    if lo == 0.0:
        probe = hi / 2
        while probe > 1e-9 and reached(probe):
            hi, probe = probe, probe / 2
        lo = probe
    lo, hi = geometric_bisection(lambda eps: not reached(eps), lo, hi, config.rel_tol)
    return {"eps_found": hi, "bracket": [lo, hi], "evaluations": evals}
