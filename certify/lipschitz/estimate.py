"""One entry point: lower and upper Lipschitz bounds of a network, per input block.

Method names (``methods=``): the lower bounds ``"data"`` (the largest Jacobian norm over ``data``) and
``"ascent"`` (gradient ascent on the Jacobian norm from many starts), and every upper-bound method of the one
table :data:`certify.lipschitz.methods.UPPER_BOUNDS` (``"product"``, ``"lipsdp"``, ``"lipsdp-layer"``, …).

Norms are ``"l2"`` (ℓ2 → ℓ2) or ``"linf"`` (ℓ∞ → ℓ∞; for scalar outputs ``sup ‖∇f‖₁``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import numpy as np
import torch
from torch import nn

from certify.lipschitz._blas import blas_threads
from certify.lipschitz.lower import TorchFn, as_function, ascent_lower_bounds, data_lower_bounds, smooth_surrogate
from certify.lipschitz.methods import DEFAULT_UPPER_BOUND, UPPER_BOUNDS, upper_bound
from certify.lipschitz.network import NetworkSpec, extract_network, resolve_block, to_torch
from certify.lipschitz.result import LipschitzResult, check_norm

__all__ = ["estimate", "LipschitzReport", "DEFAULT_METHODS", "LOWER_METHODS", "METHODS", "THREAD_SAFE_METHODS"]

#: The lower-bound methods (the upper ones are the rows of :data:`~certify.lipschitz.methods.UPPER_BOUNDS`).
LOWER_METHODS: tuple[str, ...] = ("data", "ascent")
DEFAULT_METHODS: tuple[str, ...] = ("data", "ascent", "product", DEFAULT_UPPER_BOUND)
METHODS: tuple[str, ...] = (*LOWER_METHODS, *UPPER_BOUNDS)

#: Upper-bound methods :func:`estimate` may run in worker threads (numpy/scipy only; no cvxpy).
THREAD_SAFE_METHODS: tuple[str, ...] = tuple(n for n, row in UPPER_BOUNDS.items() if row.thread_safe)
#: Methods whose ℓ∞ blocks are given the full input's multipliers as hints.
_HINTED: tuple[str, ...] = tuple(n for n, row in UPPER_BOUNDS.items() if row.hinted)


@dataclass
class LipschitzReport:
    """All estimates for one network, with the best bounds per block.

    Attributes:
        results: every :class:`LipschitzResult` computed (all blocks, all methods).
        norm: the norm of all results.
        blocks: block name → input indices (``"full"`` is every input).
    """

    results: list[LipschitzResult]
    norm: str
    blocks: dict[str, np.ndarray] = field(default_factory=dict)

    def for_block(self, block: str = "full") -> list[LipschitzResult]:
        """Results for one block."""
        return [r for r in self.results if r.block == block]

    def best_upper(self, block: str = "full") -> LipschitzResult | None:
        """The smallest certified upper bound of a block (``None`` if there is none)."""
        ups = [r for r in self.for_block(block) if r.certified]
        return min(ups, key=lambda r: r.value) if ups else None

    def best_lower(self, block: str = "full") -> LipschitzResult | None:
        """The largest lower bound of a block (``None`` if there is none)."""
        lows = [r for r in self.for_block(block) if r.kind == "lower"]
        return max(lows, key=lambda r: r.value) if lows else None

    def consistent(self, block: str = "full", rtol: float = 1e-9) -> bool:
        """``best lower ≤ best upper`` (always true unless something is wrong)."""
        lo, up = self.best_lower(block), self.best_upper(block)
        return lo is None or up is None or lo.value <= up.value * (1.0 + rtol)

    def table(self) -> str:
        """A plain-text table of all results."""
        w = max([6, *(len(r.method) for r in self.results)])
        lines = [f"{'block':<10} {'kind':<6} {'method':<{w}} {'value':>14} {'status':<11} {'time[s]':>8}"]
        for r in self.results:
            lines.append(
                f"{r.block:<10} {r.kind:<6} {r.method:<{w}} {r.value:>14.6g} {r.status:<11} {r.solve_time:>8.3f}"
            )
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly summary."""
        out: dict[str, Any] = {"norm": self.norm, "results": [r.to_dict() for r in self.results], "best": {}}
        for b in self.blocks:
            lo, up = self.best_lower(b), self.best_upper(b)
            out["best"][b] = {
                "lower": None if lo is None else lo.value,
                "upper": None if up is None else up.value,
                "upper_method": None if up is None else up.method,
            }
        return out


_Bounds = dict[str, LipschitzResult]
_Done = dict[tuple[str, str], LipschitzResult]


def _prepare(
    net: nn.Module | NetworkSpec,
    blocks: Mapping[str, slice | Sequence[int] | np.ndarray] | None,
    data: np.ndarray | torch.Tensor | None,
    methods: Sequence[str],
    norm: str,
    skip: np.ndarray | torch.Tensor | None,
    fn: TorchFn | None,
    upper_blocks: Sequence[str] | None,
    workers: int,
) -> tuple[NetworkSpec, TorchFn, dict[str, np.ndarray]]:
    """Check the arguments of :func:`estimate`; the network, the function for lower bounds and every block.

    Raises:
        ValueError: as listed in :func:`estimate`, and for bad ``upper_blocks`` or ``workers``.
    """
    check_norm(norm)
    for m in methods:
        if m not in LOWER_METHODS:
            upper_bound(m).check_norm(norm)  # an unknown name, or one not defined for this norm, fails here
    if "data" in methods and data is None:
        raise ValueError("method 'data' needs `data` (points at which to evaluate Jacobians).")
    spec = extract_network(net, skip=skip)
    if fn is None:
        fn = to_torch(spec) if (skip is not None or isinstance(net, NetworkSpec)) else as_function(net)
    all_blocks: dict[str, np.ndarray] = {"full": np.arange(spec.input_dim)}
    for name, blk in (blocks or {}).items():
        if name == "full":
            raise ValueError("block name 'full' is reserved for all inputs.")
        all_blocks[name] = resolve_block(blk, spec.input_dim)
    if upper_blocks is not None and not set(upper_blocks) <= set(all_blocks):
        raise ValueError(f"upper_blocks {sorted(set(upper_blocks) - set(all_blocks))} are not blocks of this call; "
                         f"choose from {sorted(all_blocks)}.")
    if workers < 1:
        raise ValueError(f"workers must be ≥ 1, got {workers}.")
    return spec, fn, all_blocks


def _lower_bounds(
    fn: TorchFn,
    data: np.ndarray | torch.Tensor | None,
    blocks: dict[str, np.ndarray | None],
    *,
    methods: Sequence[str],
    norm: str,
    dim: int,
    starts: int,
    steps: int,
    surrogate: nn.Module | None,
    seed: int,
) -> tuple[_Bounds, _Bounds]:
    """The ``"data"`` and ``"ascent"`` lower bounds of every block (empty for a method not in ``methods``)."""
    data_b = data_lower_bounds(fn, data, blocks, norm=norm) if "data" in methods else {}
    # One ascent for all blocks (the starts shared out, every block's norm recorded at every iterate).
    asc_b = (ascent_lower_bounds(fn, blocks, dim=dim, data=data, norm=norm, starts=starts, steps=steps,
                                 surrogate=surrogate, seed=seed)
             if "ascent" in methods else {})
    return data_b, asc_b


class _UpperBounds:
    """Upper bounds of one network's blocks, one method at a time.

    The ℓ∞ multipliers found for the full input, restricted to a block, are valid for it: they are that block's
    hints (tried first), so a block's hinted solve follows the full input's.
    """

    def __init__(self, spec: NetworkSpec, blocks: dict[str, np.ndarray], norm: str,
                 solver_opts: Mapping[str, Any] | None) -> None:
        self.blocks, self.norm, self.solver_opts = blocks, norm, solver_opts
        self.subs = {name: (spec if name == "full" else spec.restrict_inputs(idx)) for name, idx in blocks.items()}
        self.full_multipliers: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}

    def __call__(self, name: str, m: str) -> LipschitzResult:
        """The upper bound of method ``m`` for block ``name``."""
        idx = self.blocks[name]
        hints = [(tau[idx], t) for tau, t in self.full_multipliers.get(m, [])] if name != "full" else []
        res = UPPER_BOUNDS[m].run(self.subs[name], self.norm, name, self.solver_opts, hints)
        if name == "full" and isinstance(res.details, dict) and "multipliers" in res.details:
            self.full_multipliers[m] = list(res.details["multipliers"])
        return res


def _run_sequential(lower: Callable[[], tuple[_Bounds, _Bounds]], upper: _UpperBounds, uppers: Sequence[str],
                    todo: Sequence[str]) -> tuple[tuple[_Bounds, _Bounds], _Done]:
    """The lower bounds, then every upper bound of the ``todo`` blocks in order (full first)."""
    lows = lower()
    done = {(name, m): upper(name, m) for name in todo for m in uppers}
    return lows, done


def _run_threaded(lower: Callable[[], tuple[_Bounds, _Bounds]], upper: _UpperBounds, uppers: Sequence[str],
                  todo: Sequence[str], workers: int) -> tuple[tuple[_Bounds, _Bounds], _Done]:
    """The bounds of :func:`_run_sequential` in ``workers`` threads (one OpenBLAS thread each)."""
    # a block's ℓ∞ program takes the full input's multipliers as hints: it waits for that solve
    waits = upper.norm == "linf" and "full" in todo
    with blas_threads(1), ThreadPoolExecutor(max_workers=workers) as pool:
        low = pool.submit(lower)
        jobs = {(name, m): pool.submit(upper, name, m) for name in todo for m in uppers
                if name == "full" or not (waits and m in _HINTED)}
        for m in uppers:
            if waits and m in _HINTED:
                jobs["full", m].result()
                jobs.update({(name, m): pool.submit(upper, name, m) for name in todo if name != "full"})
        done = {key: job.result() for key, job in jobs.items()}
        return low.result(), done


def _in_order(blocks: Mapping[str, np.ndarray], methods: Sequence[str], data_bounds: _Bounds,
              ascent_bounds: _Bounds, done: _Done) -> list[LipschitzResult]:
    """Every result, block by block and within a block in the order of ``methods``."""
    results: list[LipschitzResult] = []
    for name in blocks:
        for m in methods:
            if m == "data":
                results.append(data_bounds[name])
            elif m == "ascent":
                results.append(ascent_bounds[name])
            elif (name, m) in done:
                results.append(done[name, m])
    return results


def estimate(
    net: nn.Module | NetworkSpec,
    *,
    blocks: Mapping[str, slice | Sequence[int] | np.ndarray] | None = None,
    data: np.ndarray | torch.Tensor | None = None,
    methods: Sequence[str] = DEFAULT_METHODS,
    norm: str = "l2",
    skip: np.ndarray | torch.Tensor | None = None,
    fn: TorchFn | None = None,
    ascent_starts: int = 64,
    ascent_steps: int = 100,
    seed: int = 0,
    solver_opts: Mapping[str, Any] | None = None,
    upper_blocks: Sequence[str] | None = None,
    workers: int = 2,
) -> LipschitzReport:
    """Lower and upper Lipschitz bounds of ``net`` for the full input and for each block.

    Args:
        net: an ``nn.Sequential`` of Linear/Tanh/ReLU (optional final Sigmoid) or a
            :class:`NetworkSpec`.
        blocks: optional named input blocks for partial constants, e.g.
            ``{"state": slice(0, 30), "action": slice(30, 38)}``; ``"full"`` is always included.
        data: points ``(B, n)`` for the ``"data"`` lower bound and the ascent starts.
        methods: which methods to run (module docstring).
        norm: ``"l2"`` or ``"linf"``.
        skip: optional linear skip ``C`` (the modelled function is ``net(x) + Cx``).
        fn: the function for lower bounds (default: ``net`` itself, with the skip); pass the real
            model if it differs from the Sequential (it must equal ``net(x) + Cx``).
        ascent_starts: parallel starts of the ascent (shared out among the blocks: one ascent records
            every block's norm at every iterate).
        ascent_steps: steps of the ascent.
        seed: RNG seed of the ascent.
        solver_opts: passed to the cvxpy solvers.
        upper_blocks: the blocks whose upper bounds are computed (default all, ``"full"`` included); a caller
            that needs only the partial constants saves the full input's solve.
        workers: threads for the independent pieces (the lower bounds, and each block's upper bounds; a
            block's ℓ∞ program waits for the full input's, whose multipliers it is given as hints).  The
            numerical work releases the GIL (BLAS/LAPACK, torch), so two threads use two cores; every value
            is computed exactly as with ``workers=1`` (the sequential path), only concurrently.  Used only
            when every upper method is one of :data:`THREAD_SAFE_METHODS` (the cvxpy solvers run
            sequentially).

    Returns:
        A :class:`LipschitzReport`.

    Raises:
        ValueError: for unknown methods or one not defined for ``norm``, a bad norm, bad blocks, or ``"data"``
            without data.
    """
    spec, fn, all_blocks = _prepare(net, blocks, data, methods, norm, skip, fn, upper_blocks, workers)
    # ReLU Jacobians are piecewise constant: ascend a Softplus copy, evaluate the real function.
    sur = smooth_surrogate(fn) if isinstance(fn, nn.Module) else None
    # One Jacobian per data point, shared by all blocks.
    data_blocks = {name: (None if name == "full" else idx) for name, idx in all_blocks.items()}
    lower = partial(_lower_bounds, fn, data, data_blocks, methods=methods, norm=norm, dim=spec.input_dim,
                    starts=ascent_starts, steps=ascent_steps, surrogate=sur, seed=seed)
    uppers = [m for m in methods if m not in LOWER_METHODS]
    upper = _UpperBounds(spec, all_blocks, norm, solver_opts)
    todo = [name for name in all_blocks if upper_blocks is None or name in upper_blocks]
    if workers == 1 or not set(uppers) <= set(THREAD_SAFE_METHODS):
        (data_bounds, ascent_bounds), done = _run_sequential(lower, upper, uppers, todo)
    else:
        (data_bounds, ascent_bounds), done = _run_threaded(lower, upper, uppers, todo, workers)
    results = _in_order(all_blocks, methods, data_bounds, ascent_bounds, done)
    return LipschitzReport(results=results, norm=norm, blocks=all_blocks)
