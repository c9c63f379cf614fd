"""The one table of Lipschitz upper-bound methods: what each computes, for which norms, under which name.

Every upper bound the toolkit can certify a network's constant with is one row of :data:`UPPER_BOUNDS`,
named for what it is.  :func:`certify.lipschitz.estimate` runs rows by name; the CLI's ``--upper-bound``
option offers every row (its help text is made from :attr:`UpperBound.summary`); the reports record a row
by its :attr:`UpperBound.label`, the string the shipped results carry.  The mathematics of each method is in
its own module (docs/theory.md, "Lipschitz estimation"): the product of layer norms
(:mod:`~certify.lipschitz.product`), LipSDP-Neuron/-Layer (Fazlyab et al. 2019) by the structured
interior-point solver with a float64 verification of the multipliers (:mod:`~certify.lipschitz.fast`,
:mod:`~certify.lipschitz.verify`) or by cvxpy (:mod:`~certify.lipschitz.lipsdp`), and the ℓ∞ programs of
GeoLIP (Wang et al. 2022; :mod:`~certify.lipschitz.linf`).

Norms: ``"l2"`` is ℓ2 → ℓ2 and ``"linf"`` is ℓ∞ → ℓ∞ (:mod:`certify.lipschitz.result`).  A row defined
for ℓ2 only in its own program gives ℓ∞ bounds by the sound conversion ``L∞ ≤ √n L₂``
(:mod:`certify.lipschitz.norms`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from certify.lipschitz.fast import fast_lipsdp
from certify.lipschitz.linf import geolip, linf_fast, linf_from_l2
from certify.lipschitz.lipsdp import lipsdp
from certify.lipschitz.network import NetworkSpec
from certify.lipschitz.norms import convert_result
from certify.lipschitz.product import product_bound
from certify.lipschitz.result import LipschitzResult, Norm, check_norm

__all__ = ["UpperBound", "UPPER_BOUNDS", "DEFAULT_UPPER_BOUND", "upper_bound", "upper_bound_names", "row_of",
           "help_text"]

#: ℓ∞ multipliers found for a network's full input, restricted to a block (``(τ, t)`` pairs).
Hints = Sequence[tuple[np.ndarray, np.ndarray]]
#: ``(spec, norm, block name, cvxpy solver options, ℓ∞ hints) ↦ result``.
Solve = Callable[[NetworkSpec, Norm, str, Mapping[str, Any], Hints], LipschitzResult]


@dataclass(frozen=True)
class UpperBound:
    """One row of :data:`UPPER_BOUNDS`.

    Attributes:
        name: what the method is, as the user types it (``--upper-bound NAME``, ``estimate(methods=...)``).
        label: the string the reports record for it (``constants.method`` of ``certify bound``/``budget``).
        summary: one line for the help text.
        norms: the norms it bounds (a row without ``"l2"`` is an ℓ∞ method).
        results: norm → the ``method`` its :class:`LipschitzResult` carries (a prefix: a solver may append
            what it did, e.g. ``-per-output`` or ``+convert(l2->linf)``).
        thread_safe: numpy/scipy only (no cvxpy), so :func:`certify.lipschitz.estimate` may run it in threads.
        hinted: its ℓ∞ program of a block takes the full input's multipliers as a warm start.
        closed_form: a closed-form bound (nothing to verify; ``--strict-sdp`` has nothing to check).
        solve: the computation.
    """

    name: str
    label: str
    summary: str
    norms: tuple[Norm, ...]
    results: Mapping[str, str]
    thread_safe: bool
    hinted: bool
    closed_form: bool
    solve: Solve = field(repr=False)

    def run(self, spec: NetworkSpec, norm: str, block: str = "full", solver_opts: Mapping[str, Any] | None = None,
            hints: Hints = ()) -> LipschitzResult:
        """The upper bound of ``spec``'s constant in ``norm``.

        Raises:
            ValueError: if the method is not defined for ``norm`` (the message names the methods that are).
        """
        self.check_norm(norm)
        return self.solve(spec, norm, block, solver_opts or {}, hints)  # type: ignore[arg-type]

    def check_norm(self, norm: str) -> None:
        """Raise a :class:`ValueError` naming the alternatives if this method does not bound ``norm``."""
        check_norm(norm)
        if norm not in self.norms:
            others = ", ".join(n for n, row in UPPER_BOUNDS.items() if norm in row.norms)
            raise ValueError(f"upper bound {self.name!r} is an {'/'.join(self.norms)} method and cannot bound {norm} "
                             f"constants; for {norm} choose one of {others}.")


def _product(spec: NetworkSpec, norm: Norm, block: str, opts: Mapping[str, Any], hints: Hints) -> LipschitzResult:
    return product_bound(spec, norm=norm, block=block)


def _structured(variant: str) -> Solve:
    def solve(spec: NetworkSpec, norm: Norm, block: str, opts: Mapping[str, Any], hints: Hints) -> LipschitzResult:
        if norm == "l2":
            return fast_lipsdp(spec, variant=variant, block=block)
        return linf_fast(spec, variant=variant, block=block, hints=hints)

    return solve


def _cvxpy(variant: str, solver: str) -> Solve:
    def solve(spec: NetworkSpec, norm: Norm, block: str, opts: Mapping[str, Any], hints: Hints) -> LipschitzResult:
        res = lipsdp(spec, variant=variant, solver=solver, solver_opts=opts, block=block)
        if norm == "l2":
            return res
        return convert_result(res, "linf") if res.certified else replace(res, norm="linf")

    return solve


def _geolip(spec: NetworkSpec, norm: Norm, block: str, opts: Mapping[str, Any], hints: Hints) -> LipschitzResult:
    return geolip(spec, solver_opts=opts, block=block)


def _via_l2(spec: NetworkSpec, norm: Norm, block: str, opts: Mapping[str, Any], hints: Hints) -> LipschitzResult:
    return linf_from_l2(fast_lipsdp(spec, block=block))


_BOTH: tuple[Norm, ...] = ("l2", "linf")

#: Every upper-bound method, by name; the first row after ``product`` is the default.
UPPER_BOUNDS: dict[str, UpperBound] = {row.name: row for row in (
    UpperBound("product", "product", "product of the layers' operator norms (closed form, loosest)", _BOTH,
               {"l2": "product", "linf": "product"}, True, False, True, _product),
    UpperBound("lipsdp", "fast", "LipSDP-Neuron by the structured interior-point solver, verified in float64 "
               "(ℓ∞: the GeoLIP-equivalent program per output row)", _BOTH,
               {"l2": "fast-neuron", "linf": "fast-linf-neuron"}, True, True, False, _structured("neuron")),
    UpperBound("lipsdp-layer", "fast-layer", "LipSDP-Layer (one multiplier per layer: faster, looser) by the "
               "structured solver, verified", _BOTH,
               {"l2": "fast-layer", "linf": "fast-linf-layer"}, True, True, False, _structured("layer")),
    UpperBound("lipsdp-clarabel", "lipsdp", "LipSDP-Neuron by cvxpy and Clarabel, verified (reference; ℓ∞ by "
               "√n conversion)", _BOTH,
               {"l2": "lipsdp-neuron-clarabel", "linf": "lipsdp-neuron-clarabel"}, False, False, False,
               _cvxpy("neuron", "CLARABEL")),
    UpperBound("lipsdp-layer-clarabel", "lipsdp-layer", "LipSDP-Layer by cvxpy and Clarabel, verified "
               "(reference; ℓ∞ by √n conversion)", _BOTH,
               {"l2": "lipsdp-layer-clarabel", "linf": "lipsdp-layer-clarabel"}, False, False, False,
               _cvxpy("layer", "CLARABEL")),
    UpperBound("lipsdp-scs", "lipsdp-scs", "LipSDP-Neuron by cvxpy and SCS, verified (first-order solver; ℓ∞ by "
               "√n conversion)", _BOTH,
               {"l2": "lipsdp-neuron-scs", "linf": "lipsdp-neuron-scs"}, False, False, False,
               _cvxpy("neuron", "SCS")),
    UpperBound("geolip", "geolip", "GeoLIP's ℓ∞ program by cvxpy and Clarabel, verified (ℓ∞ only)", ("linf",),
               {"linf": "geolip-neuron-clarabel"}, False, False, False, _geolip),
    UpperBound("lipsdp-via-l2", "convert", "the structured solver's ℓ2 LipSDP-Neuron bound times √n (ℓ∞ only)",
               ("linf",), {"linf": "fast-neuron+convert(l2->linf)"}, True, False, False, _via_l2),
)}

#: The method of the certified constants when none is named.
DEFAULT_UPPER_BOUND = "lipsdp"


def upper_bound_names(norm: str | None = None) -> tuple[str, ...]:
    """The names of the rows (those bounding ``norm`` if given), in table order."""
    return tuple(n for n, row in UPPER_BOUNDS.items() if norm is None or norm in row.norms)


def upper_bound(name: str) -> UpperBound:
    """The row called ``name``.

    Raises:
        ValueError: for an unknown name; a row's former name (its label, e.g. ``"fast"``) is answered with
            the name to use instead.
    """
    if name in UPPER_BOUNDS:
        return UPPER_BOUNDS[name]
    renamed = [row.name for row in UPPER_BOUNDS.values() if row.label == name]
    if renamed:
        raise ValueError(f"upper-bound method {name!r} is now called {renamed[0]!r}.")
    raise ValueError(f"unknown upper-bound method {name!r}; choose from {', '.join(UPPER_BOUNDS)}.")


def row_of(result: LipschitzResult) -> UpperBound | None:
    """The row whose result label ``result.method`` carries (the longest matching prefix in its norm);
    ``None`` for a lower bound or a result no row produced (a composite, a given constant)."""
    if result.kind != "upper":
        return None
    matches = [row for row in UPPER_BOUNDS.values()
               if result.norm in row.results and result.method.startswith(row.results[result.norm])]
    return max(matches, key=lambda row: len(row.results[result.norm]), default=None)


def help_text(norm: str | None = None) -> str:
    """``name: summary`` of every row (bounding ``norm`` if given), for a CLI option's help."""
    if norm is not None:
        check_norm(norm)
    return "; ".join(f"{row.name}: {row.summary}" for row in UPPER_BOUNDS.values()
                     if norm is None or norm in row.norms)
