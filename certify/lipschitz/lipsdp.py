"""LipSDP-Neuron and LipSDP-Layer as cvxpy problems (the reference formulation).

Fazlyab, Robey, Hassani, Morari, Pappas (2019), "Efficient and Accurate Estimation of Lipschitz
Constants for Deep Neural Networks", Theorem 2 with slopes α = 0, β = 1 (tanh and ReLU):
``min ρ`` subject to ``M(ρ, t) ≼ 0``, ``t ≥ 0``, ``L₂ ≤ √ρ``, with ``M`` the block matrix written
out in :mod:`certify.lipschitz.verify` (``T = diag(t)`` for *Neuron*, ``T_k = λ_k I`` for
*Layer*). Clarabel (interior point) is the accurate reference for small nets; SCS (first order)
scales further but its points can be slightly infeasible (docs/theory.md). Either way the solver's ρ
is discarded: its multipliers are certified by
:func:`certify.lipschitz.verify.certify_multipliers`. The solver sees the network normalised to
unit layer norms (:func:`certify.lipschitz.fast.normalize`; the LipSDP value is exactly homogeneous
in the layer scales): trained nets with an input normalisation folded into ``W_0`` and a small
residual last layer span many orders of magnitude, on which Clarabel otherwise fails outright.

Layer splitting (Fazlyab et al. 2019, §4): ``f = g_m ∘ ... ∘ g_1`` with each ``g_j`` a chunk of at
most ``split`` hidden layers, ``g_1 = W_{k_1} φ(... φ(W_0 x))`` and later chunks starting with the
identity (their input is the previous chunk's pre-activation); ``L(f) ≤ Π_j L(g_j)``. A linear
skip ``C`` is kept out of the chunks and added by the triangle inequality, ``‖C‖₂ + Π_j L(g_j)``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from typing import Any

import cvxpy as cp
import numpy as np
from torch import nn

from certify.lipschitz.fast import denormalize_multipliers, normalize
from certify.lipschitz.network import NetworkSpec, extract_network
from certify.lipschitz.result import LipschitzResult
from certify.lipschitz.verify import DEFAULT_MARGIN, Certificate, certify_multipliers

__all__ = ["lipsdp", "split_network", "lmi_expression", "repair_multipliers"]

_SOLVERS = ("CLARABEL", "SCS")


def lmi_expression(spec: NetworkSpec, rho: cp.Expression, t_layers: list[cp.Expression]) -> cp.Expression:
    """The LipSDP matrix ``M(ρ, t)`` as a cvxpy expression (same blocks as ``verify.lmi_matrix``).

    Args:
        spec: the network (``output_slope`` already folded in).
        rho: scalar variable.
        t_layers: per hidden layer, a vector expression of that layer's multipliers.
    """
    n0 = spec.input_dim
    dims = (n0,) + spec.hidden_dims
    ell = spec.n_hidden_layers
    ws, c = spec.weights, spec.skip
    blocks: list[list[Any]] = [[np.zeros((dims[i], dims[j])) for j in range(ell + 1)] for i in range(ell + 1)]
    const00 = np.zeros((n0, n0))
    if ell == 0:
        a = ws[0] if c is None else ws[0] + c
        return -rho * np.eye(n0) + a.T @ a
    if c is not None:
        const00 = c.T @ c
    blocks[0][0] = -rho * np.eye(n0) + const00
    for k in range(1, ell + 1):
        tk = t_layers[k - 1]
        blk = cp.multiply(cp.reshape(tk, (dims[k], 1), order="F"), ws[k - 1])
        blocks[k][k - 1] = blk
        blocks[k - 1][k] = blk.T
        diag = -2.0 * cp.diag(tk)
        blocks[k][k] = diag + (ws[ell].T @ ws[ell] if k == ell else 0.0)
    if c is not None:
        cross = c.T @ ws[ell]
        blocks[0][ell] = blocks[0][ell] + cross
        blocks[ell][0] = blocks[ell][0] + cross.T
    return cp.bmat(blocks)


def repair_multipliers(spec: NetworkSpec, t: np.ndarray, floor: float = 1e-9) -> np.ndarray:
    """Clip solver multipliers to ``≥ floor · max_k(t_k)`` per layer (solvers return ±1e-10 noise).

    Any positive multipliers give a valid LMI family; the verifier then computes the exact ρ for
    the repaired values, so the repair can only change how tight the certificate is, not its
    validity.
    """
    out, pos = np.array(t, dtype=np.float64), 0
    for n in spec.hidden_dims:
        seg = out[pos : pos + n]
        top = float(np.max(seg)) if seg.size and np.isfinite(seg).all() else 1.0
        out[pos : pos + n] = np.maximum(seg, floor * max(top, 1e-300))
        pos += n
    return out


def _solve_chunk(
    spec: NetworkSpec, variant: str, solver: str, solver_opts: Mapping[str, Any], margin: float
) -> tuple[Certificate, float, str]:
    ell = spec.n_hidden_layers
    spec_hat, _sig, c_scale, gamma = normalize(spec)
    rho = cp.Variable(nonneg=True)
    if variant == "neuron":
        t_layers = [cp.Variable(n, nonneg=True) for n in spec.hidden_dims]
    else:
        lam = [cp.Variable(nonneg=True) for _ in spec.hidden_dims]
        t_layers = [lam[k] * np.ones(n) for k, n in enumerate(spec.hidden_dims)]
    m = lmi_expression(spec_hat, rho, t_layers)
    prob = cp.Problem(cp.Minimize(rho), [0.5 * (m + m.T) << 0])
    try:
        prob.solve(solver=solver, **dict(solver_opts))
    except cp.error.SolverError as exc:
        return certify_multipliers(spec, np.full(spec.n_neurons, np.nan), margin=margin), math.nan, f"solver error: {exc}"
    status = str(prob.status)
    if ell == 0:
        t = np.zeros(0)
    else:
        vals = [np.asarray(tl.value if hasattr(tl, "value") else tl, dtype=np.float64).reshape(-1) for tl in t_layers]
        if any(v is None or v.size == 0 or not np.all(np.isfinite(v)) for v in vals):
            return certify_multipliers(spec, np.full(spec.n_neurons, np.nan), margin=margin), math.nan, status
        t = denormalize_multipliers(spec, repair_multipliers(spec_hat, np.concatenate(vals)), c_scale, gamma)
    cert = certify_multipliers(spec, t, margin=margin)
    solver_rho = gamma * float(rho.value) if rho.value is not None else math.nan
    return cert, solver_rho, status


def split_network(spec: NetworkSpec, split: int) -> list[NetworkSpec]:
    """Chunks of at most ``split`` hidden layers whose composition is the network (without skip).

    Raises:
        ValueError: if ``split < 1``.
    """
    if split < 1:
        raise ValueError(f"split must be ≥ 1 hidden layer per chunk, got {split}.")
    spec = spec.effective()
    ell = spec.n_hidden_layers
    if ell <= split:
        return [NetworkSpec(spec.weights, spec.biases, spec.activations)]
    chunks: list[NetworkSpec] = []
    start = 0  # index of the first hidden layer (1-based) of the chunk is start + 1
    while start < ell:
        stop = min(start + split, ell)  # hidden layers start+1 .. stop
        if start == 0:
            ws = list(spec.weights[0 : stop + 1])
        else:
            n_in = spec.hidden_dims[start]  # width of hidden layer start+1
            ws = [np.eye(n_in)] + list(spec.weights[start + 1 : stop + 1])
        acts = spec.activations[start:stop]
        bs = [np.zeros(w.shape[0]) for w in ws]
        chunks.append(NetworkSpec(tuple(ws), tuple(bs), tuple(acts)))
        start = stop
    return chunks


def lipsdp(
    net: nn.Module | NetworkSpec,
    *,
    variant: str = "neuron",
    solver: str = "CLARABEL",
    split: int | None = None,
    solver_opts: Mapping[str, Any] | None = None,
    margin: float = DEFAULT_MARGIN,
    block: str = "full",
) -> LipschitzResult:
    """Solve LipSDP with cvxpy and return the *verified* bound.

    Args:
        net: the network (restrict its inputs first for a partial constant).
        variant: ``"neuron"`` or ``"layer"``.
        solver: ``"CLARABEL"`` (accurate; small nets, minutes at 2×64) or ``"SCS"``.
        split: optional maximum number of hidden layers per chunk (layer splitting).
        solver_opts: passed to ``cvxpy.Problem.solve`` (e.g. ``{"time_limit": 60}`` for Clarabel,
            ``{"eps": 1e-6}`` for SCS).
        margin: relative margin used by the verifier.
        block: label for the report.

    Returns:
        A :class:`LipschitzResult`; ``status`` is ``"verified"`` only if every chunk's multipliers
        were certified (otherwise ``"unverified"`` with value ``inf``). ``details`` holds the
        certificates, the solvers' own (discarded) ρ and statuses.
    """
    if variant not in ("neuron", "layer"):
        raise ValueError(f"variant must be 'neuron' or 'layer', got {variant!r}.")
    solver = solver.upper()
    if solver not in _SOLVERS:
        raise ValueError(f"solver must be one of {_SOLVERS}, got {solver!r}.")
    t0 = time.perf_counter()
    spec = extract_network(net).effective()
    chunks = split_network(spec, split) if split is not None else [NetworkSpec(spec.weights, spec.biases, spec.activations)]
    certs, rhos, statuses = [], [], []
    value = 1.0
    for chunk in chunks:
        if split is None and spec.skip is not None:
            chunk = spec  # keep the skip inside the LMI when not splitting
        cert, rho, st = _solve_chunk(chunk, variant, solver, solver_opts or {}, margin)
        certs.append(cert)
        rhos.append(rho)
        statuses.append(st)
        value *= cert.value
    verified = all(c.verified for c in certs)
    if split is not None and spec.skip is not None:
        value = value + float(np.linalg.norm(spec.skip, 2)) * (1.0 + 1e-12)
    if not verified:
        value = math.inf
    return LipschitzResult(
        value=value,
        norm="l2",
        method=f"lipsdp-{variant}-{solver.lower()}" + (f"-split{split}" if split is not None else ""),
        status="verified" if verified else "unverified",
        kind="upper",
        solve_time=time.perf_counter() - t0,
        block=block,
        input_dim=spec.input_dim,
        output_dim=spec.output_dim,
        details={
            "certificates": certs,
            "solver_rho": rhos,
            "solver_status": statuses,
            "t": [c.t for c in certs],
            "reason": "; ".join(c.reason for c in certs if c.reason),
        },
    )
