r"""ℓ∞-native Lipschitz upper bounds (the attack's threat model is ‖δ‖∞ ≤ ε).

For a scalar output ``f``, the ℓ∞ → |·| constant is ``sup_x ‖∇f(x)‖₁``. Two sound routes:

1. **Conversion** (always available): ``L∞ ≤ √n₀ · L₂`` (:mod:`certify.lipschitz.norms`).
2. **GeoLIP** (Wang, Prakriya, Jha 2022, "A Quantitative Geometric Approach to Neural-Network
   Smoothness", the dual program of their ℓ∞-FGL SDP): with the output row ``u`` (and skip row
   ``c``), variables ``L, τ ∈ R^{n₀}_{≥0}, t ≥ 0``, homogenising coordinate ``z₀`` and
   ``ζ = (z₀, ξ⁰, ξ¹, ..., ξˡ)``::

       G = [[ −(L − Στ),  bᵀ ],      b = (c, 0, ..., 0, u)
            [  b,         K  ]] ≼ 0, K = LipSDP block matrix with input block −diag(τ) and
                                         no output term (see verify.py)

   and ``L∞ ≤ L/2`` (S-procedure: ``2uᵀΔf ≤ L − Στ + Στ_jΔ_j² ≤ L`` for ``‖Δ‖∞ ≤ 1``).

   *Equivalence used for verification and for the fast solver.* With ``β = bᵀ(−K)⁻¹b``, the
   smallest feasible ``L`` is ``Στ + β``, and rescaling ``(τ, t) → (cτ, ct)`` gives the optimum
   over scales ``L/2 = √(βΣτ)``. On the other hand ``K + bbᵀ`` is exactly the quadratic-form LMI
   ``M(s = 1; d = τ, t)`` of :mod:`certify.lipschitz.verify`, and ``K + bbᵀ ≼ 0`` iff
   ``bᵀ(−K)⁻¹b ≤ 1``. So ``(βτ, βt)`` is feasible for the quadratic form with value
   ``√(Σ βτ) = √(βΣτ)``: the two programs have the same optimum, GeoLIP's multipliers are
   certified by mapping them to ``(βτ, βt)`` and calling ``certify_multipliers(..., input_norm=
   "linf")``, and :func:`certify.lipschitz.fast.fast_lipsdp` with ``input_norm="linf"`` solves
   the same problem fast.

For vector outputs the ℓ∞ → ℓ∞ constant is ``max_i`` of the scalar constants of the rows
(``per_output=True``); a single ℓ∞ → ℓ2 bound (which also bounds ℓ∞ → ℓ∞) is the cheaper
alternative.

*Screening the rows* (``linf_fast(..., screen=True)``, the default). ``K`` above depends on the
network and the multipliers but not on the output row (only ``b`` does), so one set of multipliers
bounds every row: ``β_i = b_iᵀ(−K)⁻¹b_i`` from one Cholesky factor, certified per row by the same
mapping and verifier as the row's own. The maximum over rows needs only the largest row's own
optimum; every other row needs *some* certified bound below it. So: one program over all rows
(outputs scaled to comparable size by :func:`interval_row_bounds`, an ℓ∞ → ℓ2 program whose
multipliers bound each row), then the rows that can still be the largest are solved, the first to
optimality and the others only until their bound is below it. The result equals the maximum of
solving every row (each solved row gives the same optimum; an unsolved row's certified bound is below
a solved row's) at the cost of a few programs; multipliers found for the full input, restricted to
an input block (``τ[block]``, ``t``; a principal submatrix of ``−K`` stays definite and
``b_Bᵀ(−K_BB)⁻¹b_B ≤ bᵀ(−K)⁻¹b``), are valid for the block and are passed on as ``hints``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import Any

import cvxpy as cp
import numpy as np
import scipy.linalg as sla
from torch import nn

from certify.lipschitz._blas import blas_threads
from certify.lipschitz.fast import denormalize_multipliers, fast_lipsdp, normalize
from certify.lipschitz.lipsdp import repair_multipliers
from certify.lipschitz.network import NetworkSpec, extract_network
from certify.lipschitz.norms import convert_result
from certify.lipschitz.result import LipschitzResult
from certify.lipschitz.verify import DEFAULT_MARGIN, Certificate, certify_multipliers, lmi_matrix

__all__ = ["geolip", "geolip_matrix", "linf_fast", "linf_from_l2", "interval_row_bounds", "pooled_row_bounds",
           "certify_row"]


def _output_vector(spec: NetworkSpec) -> np.ndarray:
    """``b = (c, 0, ..., u)`` for a scalar-output spec (``l ≥ 0``)."""
    n0 = spec.input_dim
    b = np.zeros(n0 + spec.n_neurons)
    u = spec.weights[-1][0]
    if spec.n_hidden_layers == 0:
        b[:n0] = u
    else:
        b[n0 + spec.n_neurons - spec.hidden_dims[-1] :] = u
    if spec.skip is not None:
        b[:n0] += spec.skip[0]
    return b


def _k_matrix(spec: NetworkSpec, t: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """``K``: the quadratic-form LMI at ``s = 1, d = τ`` minus its output term ``bbᵀ``."""
    b = _output_vector(spec)
    return lmi_matrix(spec, t, 1.0, tau) - np.outer(b, b)


def geolip_matrix(spec: NetworkSpec, big_l: cp.Expression, tau: cp.Expression, t_layers: list[cp.Expression]) -> cp.Expression:
    """GeoLIP's dual-program matrix ``G`` (module docstring) as a cvxpy expression (scalar output)."""
    n0 = spec.input_dim
    dims = (n0,) + spec.hidden_dims
    ell = spec.n_hidden_layers
    b = _output_vector(spec)
    size = [1, *dims]
    blocks: list[list[Any]] = [[np.zeros((size[i], size[j])) for j in range(ell + 2)] for i in range(ell + 2)]
    blocks[0][0] = cp.reshape(-(big_l - cp.sum(tau)), (1, 1), order="F")
    offs = np.cumsum([0, *dims])
    for k in range(ell + 1):
        seg = b[offs[k] : offs[k + 1]]
        blocks[0][k + 1] = seg.reshape(1, -1)
        blocks[k + 1][0] = seg.reshape(-1, 1)
    blocks[1][1] = -cp.diag(tau)
    ws = spec.weights
    for k in range(1, ell + 1):
        tk = t_layers[k - 1]
        blk = cp.multiply(cp.reshape(tk, (dims[k], 1), order="F"), ws[k - 1])
        blocks[k + 1][k] = blk
        blocks[k][k + 1] = blk.T
        blocks[k + 1][k + 1] = -2.0 * cp.diag(tk)
    return cp.bmat(blocks)


def _quadratic_form_multipliers(spec: NetworkSpec, t: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """GeoLIP multipliers ``(τ, t)`` → quadratic-form ones ``(βt, d = τ/max τ)`` (module docstring).

    Raises:
        ValueError: with the reason, if ``τ`` is not positive, ``−K`` is not positive definite or
            ``β`` is not positive.
    """
    if not (np.all(np.isfinite(tau)) and np.all(tau > 0)):
        raise ValueError("GeoLIP input multipliers τ must be positive.")
    # At the optimum −K is often singular (only its input block is "tight"); inflating τ by a
    # small relative δ makes it definite (the hidden block 2T is definite), and the verifier
    # recomputes the exact value for whatever multipliers are passed on.
    chol = None
    for delta in (0.0, 1e-9, 1e-7, 1e-5, 1e-3):
        try:
            chol = np.linalg.cholesky(-_k_matrix(spec, t, tau * (1.0 + delta)))
            tau = tau * (1.0 + delta)
            break
        except np.linalg.LinAlgError:
            continue
    if chol is None:
        raise ValueError("−K is not positive definite for the solver's (τ, t).")
    y = np.linalg.solve(chol, _output_vector(spec))
    beta = float(y @ y)
    if not (beta > 0 and math.isfinite(beta)):
        raise ValueError(f"β = bᵀ(−K)⁻¹b = {beta} is not positive.")
    return beta * t, tau / float(np.max(tau))


def _certify_geolip(
    spec: NetworkSpec,
    t: np.ndarray,
    tau: np.ndarray,
    margin: float,
    scaling: tuple[NetworkSpec, np.ndarray, float] | None = None,
) -> Certificate:
    """Map GeoLIP multipliers ``(τ, t)`` to ``(βτ, βt)`` and certify them (module docstring).

    Args:
        spec: the (scalar-output) network the certificate is for.
        t: hidden multipliers from the solver.
        tau: input multipliers from the solver.
        margin: relative margin used by the verifier.
        scaling: ``(spec_hat, c, γ)`` of :func:`certify.lipschitz.fast.normalize` if the solver
            saw the normalised net (``t``, ``τ`` are then its multipliers).
    """
    try:
        t_q, d = _quadratic_form_multipliers(spec if scaling is None else scaling[0], t, tau)
    except ValueError as exc:
        return Certificate("unverified", math.inf, "linf", math.nan, math.nan, t, tau, margin, reason=str(exc))
    if scaling is not None:
        t_q = denormalize_multipliers(spec, t_q, scaling[1], scaling[2])
    return certify_multipliers(spec, t_q, d=d, input_norm="linf", margin=margin)


def geolip(
    net: nn.Module | NetworkSpec,
    *,
    output: int | None = None,
    variant: str = "neuron",
    solver: str = "CLARABEL",
    solver_opts: Mapping[str, Any] | None = None,
    margin: float = DEFAULT_MARGIN,
    block: str = "full",
) -> LipschitzResult:
    """GeoLIP's ℓ∞ SDP (dual program) via cvxpy, verified; max over outputs for vector nets.

    Args:
        net: the network (restrict its inputs first for a partial constant).
        output: one output row; ``None`` = every row, reporting the maximum (the ℓ∞ → ℓ∞ constant).
        variant: ``"neuron"`` (``T = diag(t)``) or ``"layer"``.
        solver: ``"CLARABEL"`` or ``"SCS"``.
        solver_opts: passed to ``cvxpy.Problem.solve``.
        margin: relative margin used by the verifier.
        block: label for the report.

    Returns:
        An ℓ∞ upper bound (``status`` ``"verified"`` only if every row was certified).
    """
    if variant not in ("neuron", "layer"):
        raise ValueError(f"variant must be 'neuron' or 'layer', got {variant!r}.")
    t0 = time.perf_counter()
    spec = extract_network(net).effective()
    rows = range(spec.output_dim) if output is None else [output]
    certs, solver_vals = [], []
    for i in rows:
        row = spec.select_outputs([i])
        # The solver sees the row normalised to unit layer norms (as in lipsdp: Clarabel fails on
        # trained nets whose layer scales span orders of magnitude); the verifier the row itself.
        row_hat, _sig, c_scale, gamma = normalize(row)
        big_l = cp.Variable()
        tau = cp.Variable(row.input_dim, nonneg=True)
        if variant == "neuron":
            t_layers = [cp.Variable(n, nonneg=True) for n in row.hidden_dims]
        else:
            lam = [cp.Variable(nonneg=True) for _ in row.hidden_dims]
            t_layers = [lam[k] * np.ones(n) for k, n in enumerate(row.hidden_dims)]
        g = geolip_matrix(row_hat, big_l, tau, t_layers)
        prob = cp.Problem(cp.Minimize(big_l), [0.5 * (g + g.T) << 0])
        try:
            prob.solve(solver=solver.upper(), **dict(solver_opts or {}))
        except cp.error.SolverError as exc:
            certs.append(Certificate("unverified", math.inf, "linf", math.nan, math.nan, np.zeros(0), None, margin, reason=str(exc)))
            solver_vals.append(math.nan)
            continue
        solver_vals.append(math.sqrt(gamma) * float(big_l.value) / 2 if big_l.value is not None else math.nan)
        tv = (
            np.concatenate([np.asarray(tl.value, dtype=np.float64).reshape(-1) for tl in t_layers])
            if row.n_hidden_layers
            else np.zeros(0)
        )
        if tau.value is None or (tv.size and not np.all(np.isfinite(tv))):
            certs.append(Certificate("unverified", math.inf, "linf", math.nan, math.nan, tv, None, margin, reason=f"solver status {prob.status}"))
            continue
        tv = repair_multipliers(row_hat, tv) if tv.size else tv
        tau_v = np.maximum(np.asarray(tau.value, dtype=np.float64), 1e-12 * max(float(np.max(tau.value)), 1e-300))
        certs.append(_certify_geolip(row, tv, tau_v, margin, scaling=(row_hat, c_scale, gamma)))
    verified = all(c.verified for c in certs)
    value = max(c.value for c in certs) if verified else math.inf
    return LipschitzResult(
        value=value,
        norm="linf",
        method=f"geolip-{variant}-{solver.lower()}",
        status="verified" if verified else "unverified",
        kind="upper",
        solve_time=time.perf_counter() - t0,
        block=block,
        input_dim=spec.input_dim,
        output_dim=spec.output_dim,
        details={"certificates": certs, "solver_values": solver_vals, "reason": "; ".join(c.reason for c in certs if c.reason)},
    )


#: GeoLIP multipliers ``(τ, t)`` of a network (input weights, hidden multipliers; original units).
Multipliers = tuple[np.ndarray, np.ndarray]


def interval_row_bounds(spec: NetworkSpec) -> np.ndarray:
    """Per-output-row ``sup_x ‖∇f_i(x)‖₁`` bounded by interval arithmetic on the Jacobian (slopes in [0, 1]).

    ``J_i = u_iᵀ D_l W_{l-1} ⋯ D_1 W_0 + c_i`` with every ``D_k`` diagonal in ``[0, 1]``: the set of
    possible rows is enclosed coordinatewise, layer by layer from the output, and each row's bound is
    the ℓ1 norm of the largest magnitudes.  Cheap and sound but loose (no cancellation between
    paths); used here only to order rows and weight the joint program.
    """
    spec = spec.effective()
    w = spec.weights
    lo = hi = w[-1].copy()
    for k in range(spec.n_hidden_layers, 0, -1):
        lo, hi = np.minimum(lo, 0.0), np.maximum(hi, 0.0)
        mid, rad = 0.5 * (lo + hi), 0.5 * (hi - lo)
        mid, rad = mid @ w[k - 1], rad @ np.abs(w[k - 1])
        lo, hi = mid - rad, mid + rad
    if spec.skip is not None:
        lo, hi = lo + spec.skip, hi + spec.skip
    return np.maximum(np.abs(lo), np.abs(hi)).sum(axis=1)


def pooled_row_bounds(spec: NetworkSpec, multipliers: Multipliers) -> np.ndarray:
    """Every output row's ℓ∞ bound from one set of GeoLIP multipliers, as computed in floating point.

    The matrix ``K(τ, t)`` of the module docstring does not depend on the output row (only ``b`` does), so
    one Cholesky factor of ``−K`` gives ``β_i = b_iᵀ(−K)⁻¹b_i`` for all rows and the bounds
    ``√(β_i Στ)``.  These are estimates for choosing what to solve; a reported value is always
    re-certified (:func:`certify_row`).  ``inf`` where ``−K`` is not positive definite.
    """
    tau, t = multipliers
    m = spec.output_dim
    try:
        chol = np.linalg.cholesky(-_k_matrix(spec.select_outputs([0]), t, tau))
    except np.linalg.LinAlgError:
        return np.full(m, math.inf)
    b = np.stack([_output_vector(spec.select_outputs([i])) for i in range(m)], axis=1)
    y = sla.solve_triangular(chol, b, lower=True, check_finite=False)
    with np.errstate(invalid="ignore", over="ignore"):
        out = np.sqrt(np.sum(y * y, axis=0) * float(np.sum(tau)))
    return np.where(np.isfinite(out), out, math.inf)


def certify_row(spec: NetworkSpec, row: int, multipliers: Multipliers, margin: float = DEFAULT_MARGIN) -> Certificate:
    """A verified ℓ∞ bound of output ``row`` from GeoLIP multipliers found for any row (or all rows)."""
    tau, t = multipliers
    return _certify_geolip(spec.select_outputs([row]), t, tau, margin)


def _geolip_multipliers(res: LipschitzResult) -> Multipliers | None:
    """``(τ, t)`` of a verified ℓ∞ certificate of :func:`fast_lipsdp` (``τ = s·d``), else ``None``."""
    cert = res.details.get("certificate") if isinstance(res.details, dict) else None
    if cert is None or not cert.verified or cert.d is None:
        return None
    return float(cert.scale) * np.asarray(cert.d, dtype=np.float64), np.asarray(cert.t, dtype=np.float64)


def _scaled_outputs(spec: NetworkSpec, scale: np.ndarray) -> NetworkSpec:
    """``diag(scale) f``: the output rows (last layer, bias, skip) scaled."""
    weights = spec.weights[:-1] + (scale[:, None] * spec.weights[-1],)
    biases = spec.biases[:-1] + (scale * spec.biases[-1],)
    skip = None if spec.skip is None else scale[:, None] * spec.skip
    return replace(spec, weights=weights, biases=biases, skip=skip)


def _screened_rows(spec: NetworkSpec, variant: str, hints: Sequence[Multipliers], margin: float,
                   **kwargs: Any) -> tuple[list[float], dict[str, Any]]:
    """Per-row verified ℓ∞ bounds whose maximum is the per-row programs' maximum, solving few of them.

    The ℓ∞ → ℓ∞ constant is ``max_i`` of the rows' constants, so only the largest row needs its own
    optimum; every other row only needs *some* certified bound below it.  Rows are solved in the order
    of their current bound (from ``hints``, from one joint program over all rows, and from the rows
    already solved: one set of GeoLIP multipliers bounds every row, :func:`pooled_row_bounds`); the first
    is solved to optimality, the others only until their bound is below the largest found so far
    (``target``).  Without hints the joint program comes first, so that the first row solved is the
    likely largest.  A row whose bound from the pool is already below it is only re-certified.  Hence the
    maximum equals the largest row's own optimum, as when every row is solved, while most rows cost a
    Cholesky factorisation.

    Returns:
        The verified bound of every row (``inf`` if a row could not be certified), and details.
    """
    m = spec.output_dim
    pool: list[Multipliers] = []
    bounds: list[np.ndarray] = []  # pooled_row_bounds of each pool entry
    tried: set[tuple[int, int]] = set()  # (row, pool entry) already certified
    proxy = interval_row_bounds(spec)
    solved: dict[int, LipschitzResult] = {}
    joint: LipschitzResult | None = None
    best = 0.0
    values = [math.inf] * m

    def add(mult: Multipliers | None) -> None:
        if mult is not None:
            pool.append(mult)
            bounds.append(pooled_row_bounds(spec, mult))

    def solve(i: int) -> None:
        nonlocal best
        target = best * (1.0 - 1e-4) if best > 0 else None
        res = fast_lipsdp(spec.select_outputs([i]), variant=variant, input_norm="linf", margin=margin,
                          target=target, **kwargs)
        solved[i] = res
        if res.status == "verified":
            values[i] = min(values[i], res.value)
            best = max(best, values[i])
            add(_geolip_multipliers(res))

    for mult in hints:
        add(mult)
    while True:
        est = np.min(np.stack(bounds), axis=0) if bounds else np.full(m, math.inf)
        open_rows = [i for i in range(m) if i not in solved and not values[i] <= best]
        if best > 0:
            # certify the rows the pool puts below the largest row so far, best multipliers first
            for i in open_rows:
                for k in sorted(range(len(pool)), key=lambda k: bounds[k][i]):
                    if not bounds[k][i] < best or values[i] <= best:
                        break
                    if (i, k) not in tried:
                        tried.add((i, k))
                        cert = certify_row(spec, i, pool[k], margin)
                        if cert.verified:
                            values[i] = min(values[i], cert.value)
            open_rows = [i for i in open_rows if not values[i] <= best]
        if not open_rows:
            break
        if joint is None and len(open_rows) > 2 and (best > 0 or not pool):
            # one program over all rows (scaled to comparable size) bounds every row at once
            scale = 1.0 / np.maximum(proxy, 1e-300)
            # (it only prunes, so a looser tolerance will do: the maximum comes from a row's own program)
            joint = fast_lipsdp(_scaled_outputs(spec, scale / scale.max()), variant=variant, input_norm="linf",
                                margin=margin, **{**kwargs, "rel_tol": max(float(kwargs.get("rel_tol", 0.0)), 1e-4)})
            add(_geolip_multipliers(joint))
            continue
        order = est if np.isfinite(est[open_rows]).any() else proxy
        solve(max(open_rows, key=lambda r: (order[r], proxy[r])))
    details = {"solved_rows": sorted(solved), "rows": [solved[i] for i in sorted(solved)], "joint": joint,
               "row_values": values, "multipliers": pool}
    return values, details


def linf_fast(
    net: nn.Module | NetworkSpec,
    *,
    variant: str = "neuron",
    per_output: bool = True,
    screen: bool = True,
    hints: Sequence[Multipliers] = (),
    block: str = "full",
    margin: float = DEFAULT_MARGIN,
    **kwargs: Any,
) -> LipschitzResult:
    """The GeoLIP-equivalent ℓ∞ bound by the fast interior-point solver.

    Args:
        net: the network.
        variant: ``"neuron"`` or ``"layer"``.
        per_output: for vector outputs, bound each row separately and take the maximum (the
            ℓ∞ → ℓ∞ constant); otherwise one ℓ∞ → ℓ2 bound.
        screen: with ``per_output``, solve only the rows that can be the largest and certify the
            others from shared multipliers (:func:`_screened_rows`; the same maximum as solving
            every row, in a fraction of the time); ``False`` solves every row to optimality.
        hints: GeoLIP multipliers ``(τ, t)`` valid for this network (e.g. those of the full input,
            restricted to a block: ``(τ[block], t)``), tried before anything is solved.
        block: label for the report.
        margin: relative margin used by the verifier.
        **kwargs: passed to :func:`certify.lipschitz.fast.fast_lipsdp`.

    Returns:
        The bound; for ``per_output``, ``details`` holds each row's verified bound
        (``row_values``), the rows solved by their own program, and the GeoLIP multipliers found
        (``multipliers``, for reuse as ``hints``).
    """
    t0 = time.perf_counter()
    spec = extract_network(net).effective()
    if spec.output_dim == 1 or not per_output:
        res = fast_lipsdp(spec, variant=variant, input_norm="linf", block=block, margin=margin, **kwargs)
        mult = _geolip_multipliers(res) if spec.output_dim == 1 else None
        if mult is not None:
            res.details["multipliers"] = [mult]
        return res
    if screen and spec.n_hidden_layers > 0:
        with blas_threads(kwargs.get("threads", 1)):
            values, details = _screened_rows(spec, variant, hints, margin, **kwargs)
    else:
        parts = [fast_lipsdp(spec.select_outputs([i]), variant=variant, input_norm="linf", margin=margin, **kwargs)
                 for i in range(spec.output_dim)]
        values = [p.value if p.status == "verified" else math.inf for p in parts]
        details = {"rows": parts, "solved_rows": list(range(spec.output_dim)), "row_values": values,
                   "multipliers": [m for m in map(_geolip_multipliers, parts) if m is not None]}
    verified = all(math.isfinite(v) for v in values)
    return LipschitzResult(
        value=max(values) if verified else math.inf,
        norm="linf",
        method=f"fast-linf-{variant}-per-output",
        status="verified" if verified else "unverified",
        kind="upper",
        solve_time=time.perf_counter() - t0,
        block=block,
        input_dim=spec.input_dim,
        output_dim=spec.output_dim,
        details=details,
    )


def linf_from_l2(result: LipschitzResult) -> LipschitzResult:
    """The sound conversion ``L∞ ≤ √n₀ L₂`` of an ℓ2 upper bound (see :mod:`certify.lipschitz.norms`)."""
    return convert_result(result, "linf")
