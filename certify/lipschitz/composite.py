"""Lipschitz constants of the closed loop and of the composed cost (docs/theory.md).

Conventions: the dynamics model and the constraint network take the concatenation ``[s, a]``
(state first); the policy maps an observation ``o`` (same space as ``s``) to an action. All
constants in one formula must share a norm (``"l2"`` or ``"linf"``, see
:mod:`certify.lipschitz.norms` to convert). Squashing or clipping the policy's output to the
action box is 1-Lipschitz, so bounds for the unclipped policy hold for the clipped one.

Upper bounds (triangle inequality on ``J = J_s + J_a J_π``):

* closed loop ``g(s) = f(s, π(s))``:           ``L_g ≤ L_{f,s} + L_{f,a} · L_π``
* cost along the policy ``h(s) = ψ(s, π(s))``: ``L_h ≤ L_{ψ,s} + L_{ψ,a} · L_π``
* observation sensitivity of ``f(s, π(o))`` w.r.t. ``o`` (``s`` fixed): ``L_o ≤ L_{f,a} · L_π``

Lower bounds are Jacobian norms of the *composed* functions on data (true lower bounds of the
composite constants, see :mod:`certify.lipschitz.lower`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import nn

from certify.lipschitz.estimate import LipschitzReport, estimate
from certify.lipschitz.lower import TorchFn, as_function, ascent_lower_bound, data_lower_bound
from certify.lipschitz.methods import DEFAULT_UPPER_BOUND, upper_bound
from certify.lipschitz.network import NetworkSpec, extract_network, to_torch
from certify.lipschitz.result import LipschitzResult, check_norm

__all__ = [
    "closed_loop_constant",
    "state_action_constant",
    "observation_sensitivity",
    "composed_functions",
    "composite_lower_bounds",
    "SystemConstants",
    "system_constants",
]

Const = LipschitzResult | float


def _as_result(x: Const, norm: str | None, name: str) -> LipschitzResult:
    if isinstance(x, LipschitzResult):
        if norm is not None and x.norm != norm:
            raise ValueError(
                f"{name} is an {x.norm} constant but {norm} was asked for; convert it first with "
                "certify.lipschitz.norms.convert_result."
            )
        return x
    if norm is None:
        raise ValueError(f"{name} is a bare number; pass norm='l2' or 'linf' to say what it measures.")
    v = float(x)
    if not (v >= 0):
        raise ValueError(f"{name} must be a non-negative number, got {x}.")
    return LipschitzResult(value=v, norm=check_norm(norm), method="given", status="computed", kind="upper")


def _combine(
    parts: dict[str, Const], norm: str | None, value_fn: Callable[[dict[str, float]], float], method: str,
    input_dim: int | None, output_dim: int | None,
) -> LipschitzResult:
    first = next((p for p in parts.values() if isinstance(p, LipschitzResult)), None)
    norm = norm if norm is not None else (first.norm if first is not None else None)
    res = {k: _as_result(v, norm, k) for k, v in parts.items()}
    norms = {r.norm for r in res.values()}
    if len(norms) != 1:
        raise ValueError(f"constants mix norms {sorted(norms)}; convert them to one norm first.")
    lowers = [k for k, r in res.items() if r.kind != "upper"]
    if lowers:
        raise ValueError(f"{lowers} are lower bounds; composite upper bounds need upper bounds.")
    unverified = any(r.status == "unverified" or not math.isfinite(r.value) for r in res.values())
    value = math.inf if unverified else value_fn({k: r.value for k, r in res.items()})
    status = "unverified" if unverified else ("verified" if any(r.status == "verified" for r in res.values()) else "computed")
    return LipschitzResult(
        value=value,
        norm=norms.pop(),  # type: ignore[arg-type]
        method=method,
        status=status,  # type: ignore[arg-type]
        kind="upper",
        input_dim=input_dim,
        output_dim=output_dim,
        details={"parts": res},
    )


def closed_loop_constant(L_f_s: Const, L_f_a: Const, L_pi: Const, *, norm: str | None = None) -> LipschitzResult:
    """``L_g ≤ L_{f,s} + L_{f,a} L_π`` for ``g(s) = f(s, π(s))`` (docs/theory.md).

    Args:
        L_f_s: dynamics w.r.t. the state (upper bound).
        L_f_a: dynamics w.r.t. the action.
        L_pi: policy.
        norm: required if any argument is a bare float.
    """
    dims = _dims(L_f_s, L_f_s)
    return _combine(
        {"L_f_s": L_f_s, "L_f_a": L_f_a, "L_pi": L_pi}, norm,
        lambda v: v["L_f_s"] + v["L_f_a"] * v["L_pi"], "composite: L_f,s + L_f,a*L_pi", *dims,
    )


def state_action_constant(L_psi_s: Const, L_psi_a: Const, L_pi: Const, *, norm: str | None = None) -> LipschitzResult:
    """``L_h ≤ L_{ψ,s} + L_{ψ,a} L_π`` for ``h(s) = ψ(s, π(s))`` (docs/theory.md, sound Lemma 2)."""
    dims = _dims(L_psi_s, L_psi_s)
    return _combine(
        {"L_psi_s": L_psi_s, "L_psi_a": L_psi_a, "L_pi": L_pi}, norm,
        lambda v: v["L_psi_s"] + v["L_psi_a"] * v["L_pi"], "composite: L_psi,s + L_psi,a*L_pi", *dims,
    )


def observation_sensitivity(L_f_a: Const, L_pi: Const, *, norm: str | None = None) -> LipschitzResult:
    """``L_o ≤ L_{f,a} L_π``: sensitivity of ``f(s, π(o))`` to the observation ``o`` (docs/theory.md)."""
    dims = (_dims(L_pi, L_pi)[0], _dims(L_f_a, L_f_a)[1])
    return _combine(
        {"L_f_a": L_f_a, "L_pi": L_pi}, norm, lambda v: v["L_f_a"] * v["L_pi"], "composite: L_f,a*L_pi", *dims
    )


def _dims(a: Const, b: Const) -> tuple[int | None, int | None]:
    ia = a.input_dim if isinstance(a, LipschitzResult) else None
    ob = b.output_dim if isinstance(b, LipschitzResult) else None
    return ia, ob


def composed_functions(f: TorchFn, pi: TorchFn, psi: TorchFn | None = None, *, psi_uses_action: bool = True) -> dict[str, TorchFn]:
    """The composed maps whose Jacobians give composite lower bounds.

    Returns:
        ``{"g": s ↦ f([s, π(s)]), "h": s ↦ ψ([s, π(s)]) (or ψ(s)), "o": [s, o] ↦ f([s, π(o)])}``;
        the Lipschitz constant of ``"o"`` w.r.t. its second half is ``L_o``.
    """

    def g(s: torch.Tensor) -> torch.Tensor:
        return f(torch.cat([s, pi(s)], dim=-1))

    def o(so: torch.Tensor) -> torch.Tensor:
        n = so.shape[-1] // 2
        return f(torch.cat([so[..., :n], pi(so[..., n:])], dim=-1))

    out: dict[str, TorchFn] = {"g": g, "o": o}
    if psi is not None:
        if psi_uses_action:

            def h(s: torch.Tensor) -> torch.Tensor:
                return psi(torch.cat([s, pi(s)], dim=-1))

        else:

            def h(s: torch.Tensor) -> torch.Tensor:
                return psi(s)

        out["h"] = h
    return out


def composite_lower_bounds(
    f: nn.Module | NetworkSpec | TorchFn,
    pi: nn.Module | NetworkSpec | TorchFn,
    psi: nn.Module | NetworkSpec | TorchFn | None,
    states: np.ndarray | torch.Tensor,
    *,
    norm: str = "l2",
    psi_uses_action: bool = True,
    ascent_starts: int = 32,
    ascent_steps: int = 50,
    seed: int = 0,
) -> dict[str, LipschitzResult]:
    """Jacobian-norm lower bounds of ``L_g``, ``L_h`` and ``L_o``: the best of the given states and of a
    gradient ascent started from the best of them (:func:`ascent_lower_bound`; ``ascent_steps=0``: the
    states only).

    ``L_o`` is first evaluated at ``o = s`` (the clean observation), i.e. ``‖J_{f,a}(s, π(s)) J_π(s)‖``;
    the ascent then moves ``s`` and ``o`` freely (``L_o`` is a supremum over both).
    """
    check_norm(norm)
    fns = composed_functions(as_function(f), as_function(pi), None if psi is None else as_function(psi), psi_uses_action=psi_uses_action)
    x = torch.as_tensor(np.asarray(states, dtype=np.float64)) if not isinstance(states, torch.Tensor) else states.to(torch.float64)
    n = x.shape[1]
    # (name, function, points, block, label); L_o is the constant in o of f(s, π(o)), a supremum over s and
    # o, so its data points are (s, s) and the ascent moves s and o freely
    jobs: list[tuple[str, TorchFn, torch.Tensor, np.ndarray | None, str]] = [
        ("g", fns["g"], x, None, "closed_loop"),
        ("o", fns["o"], torch.cat([x, x], dim=1), np.arange(n, 2 * n), "observation"),
    ]
    if "h" in fns:
        jobs.append(("h", fns["h"], x, None, "cost_along_policy"))
    out: dict[str, LipschitzResult] = {}
    for name, fn, pts, block, label in jobs:
        if ascent_steps > 0:  # starts at the best point, so never below the data bound
            out[name] = ascent_lower_bound(fn, data=pts, norm=norm, block=block, block_name=label,
                                           starts=ascent_starts, steps=ascent_steps, seed=seed)
        else:
            out[name] = data_lower_bound(fn, pts, norm=norm, block=block, block_name=label)
    return out


@dataclass
class SystemConstants:
    """Every constant the bounds need, each as (lower, upper), in one norm.

    Attributes:
        norm: ``"l2"`` or ``"linf"``.
        state_dim, action_dim: dimensions.
        lower: name → lower-bound result (``L_f_s, L_f_a, L_pi, L_psi_s, L_psi_a, L_g, L_h, L_o``;
            ``L_psi_a`` is 0 for a state-only cost).
        upper: name → upper-bound result (same names; composites from the formulas above).
        method: the upper-bound method used for the networks (a row of
            :data:`certify.lipschitz.methods.UPPER_BOUNDS`; recorded by its label).
        psi_input: what ψ reads of a transition (``"state"``, ``"state_action"``, ``"transition"``; for the
            last, ``L_psi_s`` and ``L_psi_n`` are ψ's constants in s_t and s_{t+1}, and there is no ``L_h``).
    """

    norm: str
    state_dim: int
    action_dim: int
    lower: dict[str, LipschitzResult]
    upper: dict[str, LipschitzResult]
    method: str
    psi_input: str = "state"
    details: dict[str, Any] = field(default_factory=dict, repr=False)

    def violations(self, rtol: float = 1e-9) -> list[str]:
        """Names whose lower bound exceeds the upper bound (should be empty)."""
        return [k for k in self.upper if k in self.lower and self.lower[k].value > self.upper[k].value * (1 + rtol)]

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly summary."""
        return {
            "norm": self.norm,
            "method": upper_bound(self.method).label,
            "state_dim": self.state_dim,
            "action_dim": self.action_dim,
            "constants": {
                k: {"lower": self.lower[k].value if k in self.lower else None, "upper": self.upper[k].value}
                for k in self.upper
            },
        }


def _zero(norm: str, n_in: int) -> LipschitzResult:
    return LipschitzResult(value=0.0, norm=norm, method="exact (no dependence)", status="computed", kind="upper", input_dim=n_in, output_dim=1)  # type: ignore[arg-type]


def _psi_input(psi_input: str | None, psi_uses_action: bool) -> str:
    """What ψ reads of a transition: ``psi_input``, else ``"state_action"`` or ``"state"`` by ``psi_uses_action``.

    Raises:
        ValueError: for any other ``psi_input``.
    """
    if psi_input is None:
        psi_input = "state_action" if psi_uses_action else "state"
    if psi_input not in ("state", "state_action", "transition"):
        raise ValueError(f"psi_input must be 'state', 'state_action' or 'transition', got {psi_input!r}")
    return psi_input


def _networks(
    f_net: nn.Module | NetworkSpec,
    pi_net: nn.Module | NetworkSpec,
    psi_net: nn.Module | NetworkSpec,
    f_skip: np.ndarray | None,
    state_dim: int,
    psi_input: str,
) -> tuple[NetworkSpec, NetworkSpec, NetworkSpec]:
    """The specs of f̂ (with its skip), π and ψ, checked against each other and the state dimension.

    Raises:
        ValueError: if a network's input or output dimension does not fit.
    """
    f_spec = extract_network(f_net, skip=f_skip)
    pi_spec = extract_network(pi_net)
    psi_spec = extract_network(psi_net)
    n_s = int(state_dim)
    n_a = pi_spec.output_dim
    if f_spec.input_dim != n_s + n_a or f_spec.output_dim != n_s:
        raise ValueError(
            f"dynamics maps {f_spec.input_dim} → {f_spec.output_dim}, expected [s, a] ({n_s}+{n_a}) → s ({n_s})."
        )
    if pi_spec.input_dim != n_s:
        raise ValueError(f"policy takes {pi_spec.input_dim} inputs, expected the state dimension {n_s}.")
    expected_psi = {"state": n_s, "state_action": n_s + n_a, "transition": 2 * n_s}[psi_input]
    if psi_spec.input_dim != expected_psi or psi_spec.output_dim != 1:
        raise ValueError(f"ψ maps {psi_spec.input_dim} → {psi_spec.output_dim}, expected {expected_psi} → 1.")
    return f_spec, pi_spec, psi_spec


def _reports(
    specs: tuple[NetworkSpec, NetworkSpec, NetworkSpec],
    fns: tuple[nn.Module, nn.Module, nn.Module],
    x: torch.Tensor,
    n_s: int,
    methods: tuple[str, ...],
    norm: str,
    psi_input: str,
) -> tuple[LipschitzReport, LipschitzReport, LipschitzReport]:
    """The :func:`estimate` reports of f̂, π and ψ, with lower bounds at the states ``x`` and actions ``π(x)``."""
    f_spec, pi_spec, psi_spec = specs
    f_fn, pi_fn, psi_fn = fns
    n_a = pi_spec.output_dim
    with torch.no_grad():
        acts = pi_fn(x)
    sa = torch.cat([x, acts], dim=1)
    state_blk, act_blk = slice(0, n_s), slice(n_s, n_s + n_a)
    rep_f = estimate(f_spec, blocks={"state": state_blk, "action": act_blk}, data=sa, methods=methods, norm=norm, fn=f_fn,
                     # f̂'s full-input constant enters no lemma; in ℓ∞ its multipliers seed the blocks' solves
                     upper_blocks=("state", "action") if norm == "l2" else None)
    rep_pi = estimate(pi_spec, data=x, methods=methods, norm=norm, fn=pi_fn)
    if psi_input == "transition":
        with torch.no_grad():
            psi_data = torch.cat([x, f_fn(sa)], dim=1)
        psi_blocks = {"state": state_blk, "next": slice(n_s, 2 * n_s)}
    else:
        psi_uses_action = psi_input == "state_action"
        psi_data = sa if psi_uses_action else x
        psi_blocks = {"state": state_blk, "action": act_blk} if psi_uses_action else {}
    rep_psi = estimate(psi_spec, blocks=psi_blocks, data=psi_data, methods=methods, norm=norm, fn=psi_fn)
    return rep_f, rep_pi, rep_psi


def _best(rep: LipschitzReport, block: str, kind: str) -> LipschitzResult:
    """The best ``kind`` (``"upper"`` or ``"lower"``) bound of ``block`` in ``rep``.

    Raises:
        ValueError: if ``rep`` has none.
    """
    r = rep.best_upper(block) if kind == "upper" else rep.best_lower(block)
    if r is None:
        raise ValueError(f"no {kind} bound was produced for block {block!r}; check `method`/`lower_methods`.")
    return r


def _network_constants(
    rep_f: LipschitzReport, rep_pi: LipschitzReport, rep_psi: LipschitzReport, norm: str, n_a: int, psi_input: str,
) -> tuple[dict[str, LipschitzResult], dict[str, LipschitzResult]]:
    """The upper and lower bounds of the networks' own constants (``L_f_s, L_f_a, L_pi, L_psi_s, L_psi_a``, ...)."""
    psi_uses_action = psi_input == "state_action"
    upper = {
        "L_f_s": _best(rep_f, "state", "upper"),
        "L_f_a": _best(rep_f, "action", "upper"),
        "L_pi": _best(rep_pi, "full", "upper"),
        "L_psi_s": _best(rep_psi, "full" if psi_input == "state" else "state", "upper"),
        "L_psi_a": _best(rep_psi, "action", "upper") if psi_uses_action else _zero(norm, n_a),
    }
    lower = {
        "L_f_s": _best(rep_f, "state", "lower"),
        "L_f_a": _best(rep_f, "action", "lower"),
        "L_pi": _best(rep_pi, "full", "lower"),
        "L_psi_s": _best(rep_psi, "full" if psi_input == "state" else "state", "lower"),
    }
    if psi_uses_action:
        lower["L_psi_a"] = _best(rep_psi, "action", "lower")
    if psi_input == "transition":
        upper["L_psi_n"], lower["L_psi_n"] = _best(rep_psi, "next", "upper"), _best(rep_psi, "next", "lower")
    return upper, lower


def _add_composites(
    upper: dict[str, LipschitzResult],
    lower: dict[str, LipschitzResult],
    fns: tuple[nn.Module, nn.Module, nn.Module],
    x: torch.Tensor,
    norm: str,
    psi_input: str,
    lower_methods: Sequence[str],
) -> None:
    """Add ``L_g``, ``L_h`` (not for a transition ψ) and ``L_o`` to the bounds of the networks' constants.

    The upper bounds follow the formulas of the module docstring, the lower bounds are those of the composed
    functions at the states ``x`` (ascended when ``lower_methods`` has ``"ascent"``).
    """
    f_fn, pi_fn, psi_fn = fns
    upper["L_g"] = closed_loop_constant(upper["L_f_s"], upper["L_f_a"], upper["L_pi"])
    if psi_input != "transition":
        upper["L_h"] = state_action_constant(upper["L_psi_s"], upper["L_psi_a"], upper["L_pi"])
    upper["L_o"] = observation_sensitivity(upper["L_f_a"], upper["L_pi"])
    comp = composite_lower_bounds(f_fn, pi_fn, None if psi_input == "transition" else psi_fn, x, norm=norm,
                                  psi_uses_action=psi_input == "state_action",
                                  ascent_steps=50 if "ascent" in lower_methods else 0)
    lower["L_g"], lower["L_o"] = comp["g"], comp["o"]
    if "h" in comp:
        lower["L_h"] = comp["h"]


def system_constants(
    f_net: nn.Module | NetworkSpec,
    pi_net: nn.Module | NetworkSpec,
    psi_net: nn.Module | NetworkSpec,
    *,
    state_dim: int,
    states: np.ndarray | torch.Tensor,
    norm: str = "l2",
    method: str = DEFAULT_UPPER_BOUND,
    f_skip: np.ndarray | None = None,
    psi_uses_action: bool = True,
    lower_methods: Sequence[str] = ("data", "ascent"),
    psi_input: str | None = None,
) -> SystemConstants:
    """Upper and lower bounds of all constants of docs/theory.md for one (f̂, π, ψ) triple.

    Args:
        f_net: dynamics MLP on ``[s, a]`` (its output is the next state, or the residual if
            ``f_skip`` is given).
        pi_net: policy MLP on the observation.
        psi_net: constraint MLP on ``[s, a]`` (or on ``s`` if ``psi_uses_action`` is false).
        state_dim: ``n_s``.
        states: states ``(B, n_s)`` for lower bounds (the composed functions are evaluated there;
            actions are ``π(s)``).
        norm: ``"l2"`` or ``"linf"``.
        method: upper-bound method for each network, a row of :data:`certify.lipschitz.methods.UPPER_BOUNDS`
            (the product bound is always computed too, and the smaller certified one is used).
        f_skip: linear skip of the dynamics, e.g. ``residual_skip(n_s, n_s + n_a)``.
        psi_uses_action: whether ψ takes ``[s, a]``.
        lower_methods: lower-bound methods for the individual networks; with ``"ascent"`` the composed
            functions' lower bounds are ascended too (:func:`composite_lower_bounds`).
        psi_input: what ψ reads of a transition, overriding ``psi_uses_action``: ``"state"`` (ψ(s)),
            ``"state_action"`` (ψ(s, a)) or ``"transition"`` (ψ(s, s'), whose blocks give ``L_psi_s`` for s and
            ``L_psi_n`` for s', measured at the pairs (s, f̂(s, π(s))); its ``L_h`` is not defined).

    Returns:
        A :class:`SystemConstants`.
    """
    check_norm(norm)
    upper_bound(method).check_norm(norm)
    psi_input = _psi_input(psi_input, psi_uses_action)
    t0 = time.perf_counter()
    specs = _networks(f_net, pi_net, psi_net, f_skip, state_dim, psi_input)
    n_s, n_a = int(state_dim), specs[1].output_dim
    x = torch.as_tensor(np.asarray(states, dtype=np.float64)) if not isinstance(states, torch.Tensor) else states.to(torch.float64)
    fns = (to_torch(specs[0]), to_torch(specs[1]), to_torch(specs[2]))
    # The product bound is always computed too: it is cheap and sound, so a network whose SDP certificate
    # cannot be verified still gets a (looser) valid constant instead of none.
    methods = tuple(lower_methods) + (method,) + (() if method == "product" else ("product",))
    rep_f, rep_pi, rep_psi = _reports(specs, fns, x, n_s, methods, norm, psi_input)
    upper, lower = _network_constants(rep_f, rep_pi, rep_psi, norm, n_a, psi_input)
    _add_composites(upper, lower, fns, x, norm, psi_input, lower_methods)
    return SystemConstants(
        norm=norm,
        state_dim=n_s,
        action_dim=n_a,
        lower=lower,
        upper=upper,
        method=method,
        psi_input=psi_input,
        details={"reports": {"f": rep_f, "pi": rep_pi, "psi": rep_psi}, "time": time.perf_counter() - t0},
    )
