r"""Turning LipSDP multipliers into a verified Lipschitz certificate.

A solver's answer is not a certificate (docs/theory.md): its ρ may sit slightly inside the infeasible
side. This module keeps only the multipliers ``t`` (and, for ℓ∞, the input weights ``d``),
recomputes the exact smallest scale for them by a Schur complement, and confirms the LMI there by a
float64 Cholesky factorisation with a rounding-error shift. The result is either ``"verified"``
with a value, or ``"unverified"`` with ``value = inf`` and a reason -- never a silently wrong number.

**The LMI** (LipSDP-Neuron, Fazlyab et al. 2019, Thm. 2, slopes α = 0, β = 1, ``T = diag(t) ≥ 0``;
extended by a linear skip ``C`` and by input weights ``D``). Network (see
:mod:`certify.lipschitz.network`): ``l`` hidden layers of widths ``n_1..n_l``, input ``n_0``,
``f(x) = W_l φ(W_{l-1} ... φ(W_0 x)) + C x`` (biases do not matter). Let ``T_k = diag(t_k)`` be
the multipliers of layer ``k`` and ``D = diag(d)`` (``d = 1`` for ℓ2). Over the stacked variable
``ζ = (ξ^0, ξ^1, ..., ξ^l)``, ``M(s) = M(s; d, t)`` has the blocks (all others zero)::

    M[0,0]   = -s D + CᵀC
    M[k,k-1] = T_k W_{k-1},      M[k-1,k] = W_{k-1}ᵀ T_k            (k = 1..l)
    M[k,k]   = -2 T_k                                              (k = 1..l-1)
    M[l,l]   = -2 T_l + W_lᵀ W_l
    M[0,l]  += Cᵀ W_l,           M[l,0]  += W_lᵀ C                  (skip; for l = 1 this adds
                                                                    to the coupling block)
    l = 0:   M = -s D + (W_0 + C)ᵀ (W_0 + C)

It is block-tridiagonal except for the skip's corner blocks. If ``M(s) ≼ 0`` with ``t ≥ 0`` then
for any two inputs (increments ``Δ = x − y``) the S-procedure on the slope condition
``ξ_i (ν_i − ξ_i) ≥ 0`` of every neuron gives ``‖f(x) − f(y)‖₂² ≤ s ΔᵀDΔ``. Hence

* ℓ2 (``d = 1``): ``L₂ ≤ √s``;
* ℓ∞ (``d > 0``): ``‖Δ‖∞ ≤ 1 ⇒ ‖Δf‖₂² ≤ s Σ d_j``, so the ℓ∞ → ℓ2 (hence ℓ∞ → ℓ∞) constant is
  ``≤ √(s Σ_j d_j)`` (for scalar outputs this is the ℓ∞ program of GeoLIP, Wang et al. 2022; see
  :mod:`certify.lipschitz.linf`).

**Schur complement.** Write ``M = [[-sD + CᵀC, R], [Rᵀ, S]]`` with ``S`` the hidden block (it does
not depend on ``s``) and ``R = [W_0ᵀT_1, 0, ..., 0, CᵀW_l]`` (``n_0 × N``). Then ``M(s) ≼ 0`` iff
``−S ≻ 0`` and ``s D ⪰ Q := CᵀC + R(−S)⁻¹Rᵀ``, i.e. ``s ≥ s* = λ_max(D^{-1/2} Q D^{-1/2})``
(for ℓ2 this is docs/theory.md's ``ρ* = λ_max(R(−S)⁻¹Rᵀ)``).

``−S`` is block-tridiagonal with diagonal blocks ``Δ_k = 2T_k`` (``k < l``),
``Δ_l = 2T_l − W_lᵀW_l`` and off-diagonal blocks ``−G_k``, ``G_k = T_{k+1} W_k``. Backward block
elimination::

    P_l = Δ_l,     P_k = 2T_k − G_kᵀ P_{k+1}⁻¹ G_k       (k = l-1..1)

and ``−S ≻ 0`` iff every ``P_k`` has a Cholesky factor. With ``B = Rᵀ`` (blocks ``B_1 = T_1W_0``,
``B_l += W_lᵀC``): ``B̃_l = B_l``, ``B̃_k = B_k + G_kᵀP_{k+1}⁻¹B̃_{k+1}``; ``Y_1 = P_1⁻¹B̃_1``,
``Y_k = P_k⁻¹(B̃_k + G_{k-1}Y_{k-1})``; ``R(−S)⁻¹Rᵀ = Σ_k B_kᵀY_k``. Cost ``O(Σ n_k³)``.

**Floating-point check.** ``M`` is assembled densely in float64 and ``A = −M(s_cert)`` with
``s_cert = s*(1 + margin)`` (plus a floor covering the shift below) must have a Cholesky factor
after subtracting ``c·I``, where ``c = γ_{n+1}/(1 − 2γ_{n+1})·tr(A) + γ_{m+3}‖|M|‖_F + 4n(2(n+2) +
max A_ii)η`` bounds the Cholesky backward error (following Rump 2006, "Verification of positive
definiteness", BIT 46) plus the rounding error of assembling ``M`` (``|M|`` assembled from
absolute values, ``m`` the output dimension, ``γ_k = ku/(1 − ku)``, ``u = 2⁻⁵³``, ``η = 2⁻¹⁰⁷⁴``).

**Equilibration.** Trained networks make ``A`` badly scaled: with an input normalisation folded into
``W_0`` (columns of norm ~10³) and a residual model's small last layer (``‖W_l‖`` ~10⁻²), the
diagonal of ``A`` runs from ``s`` (input block, ~10²) down to ``2t_i`` (~10⁻⁶). The shift ``c·I``
is set by ``tr(A)``, i.e. by the input block, while the slack that ``s*(1 + margin)`` buys lies
along the (tiny) hidden coordinates, so ``λ_min(A) ≈ 10⁻¹² < c`` and the plain test fails although
``A`` is safely positive definite (``λ_min(EAE) ≈ 10⁻⁸`` below). The check is therefore run first
on ``Â = EAE`` with ``E = diag(2^{e_i})``, ``2^{2e_i} a_ii ∈ [1/2, 2)``, and shift ``ĉ`` computed
from ``Â`` and ``E|M|E``: definiteness is invariant under this congruence, the scaling by powers of
two is exact in floating point (``ldexp``; entries that underflow add at most ``nη/2`` in norm,
which is added to ``ĉ``), and ``ĉ`` bounds the errors of ``Â`` by the same argument as for ``A``
(Rump's bound only uses ``|ΔÂ| ≤ γ_{n+1}|R̂ᵀ||R̂|``, ``|M̂ − fl(M̂)| ≤ γ_{m+3}|M̂|`` entrywise).
In the original coordinates this is the shift ``ĉE⁻²``, proportional to each diagonal entry
instead of the largest one. If the equilibrated test fails, the plain one is tried; either success
is a proof.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla

from certify.lipschitz._blas import blas_threads
from certify.lipschitz.network import NetworkSpec

__all__ = [
    "Certificate",
    "NotPositiveDefinite",
    "lmi_matrix",
    "schur_matrix",
    "exact_scale",
    "certify_multipliers",
    "check_certificate",
    "split_multipliers",
]

_U = 2.0**-53
_ETA = 2.0**-1074
DEFAULT_MARGIN = 1e-6


class NotPositiveDefinite(ValueError):
    """Raised when a block that must be positive definite has no Cholesky factor."""


def _gamma(k: int) -> float:
    return k * _U / (1.0 - k * _U)


@dataclass(frozen=True)
class Certificate:
    """The outcome of verifying LipSDP multipliers.

    Attributes:
        status: ``"verified"`` or ``"unverified"``.
        value: the certified Lipschitz bound (``inf`` when unverified).
        input_norm: ``"l2"`` (value ``√s``) or ``"linf"`` (value ``√(s Σd)``).
        scale: the ``s`` at which ``M(s) ≼ 0`` was confirmed (``nan`` when unverified).
        s_star: the exact smallest ``s`` for these multipliers (``nan`` if ``−S`` is not PD).
        t: the multipliers (flat, layer by layer).
        d: the input weights (``None`` for ℓ2).
        margin: the relative margin used.
        shift: the rounding-error shift ``c`` used in the Cholesky check (in the coordinates of
            that check, see ``equilibrated``).
        reason: why it failed (empty when verified).
        equilibrated: whether the check that confirmed the LMI was the equilibrated one
            (``E(−M)E``, module docstring) rather than ``−M`` itself.
    """

    status: str
    value: float
    input_norm: str
    scale: float
    s_star: float
    t: np.ndarray = field(repr=False)
    d: np.ndarray | None = field(repr=False)
    margin: float
    shift: float = math.nan
    reason: str = ""
    equilibrated: bool = False

    @property
    def verified(self) -> bool:
        """True if the certificate was confirmed."""
        return self.status == "verified"


def split_multipliers(spec: NetworkSpec, t: np.ndarray | Sequence[float]) -> list[np.ndarray]:
    """Split a flat multiplier vector into per-layer vectors ``t_1..t_l``.

    Raises:
        ValueError: if the length is not ``N = n_1 + ... + n_l``.
    """
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    if t.size != spec.n_neurons:
        raise ValueError(f"expected {spec.n_neurons} multipliers (one per hidden neuron), got {t.size}.")
    out, pos = [], 0
    for n in spec.hidden_dims:
        out.append(t[pos : pos + n])
        pos += n
    return out


def _input_weights(spec: NetworkSpec, d: np.ndarray | Sequence[float] | None) -> np.ndarray:
    if d is None:
        return np.ones(spec.input_dim)
    d = np.asarray(d, dtype=np.float64).reshape(-1)
    if d.size != spec.input_dim:
        raise ValueError(f"expected {spec.input_dim} input weights, got {d.size}.")
    return d


def _offsets(spec: NetworkSpec) -> list[int]:
    offs = [0, spec.input_dim]
    for n in spec.hidden_dims:
        offs.append(offs[-1] + n)
    return offs


def lmi_matrix(
    spec: NetworkSpec,
    t: np.ndarray | Sequence[float],
    s: float,
    d: np.ndarray | Sequence[float] | None = None,
    *,
    absolute: bool = False,
) -> np.ndarray:
    """Assemble the dense LipSDP matrix ``M(s; d, t)`` (module docstring) in float64.

    Args:
        spec: the network (its ``output_slope`` is folded in first).
        t: multipliers, flat, ``N`` entries.
        s: the input-block scale (``ρ`` for ℓ2).
        d: input weights (``None`` = all ones).
        absolute: assemble from absolute values instead (the ``|M|`` of the error bound).

    Returns:
        The symmetric ``(n_0 + N) × (n_0 + N)`` matrix.
    """
    spec = spec.effective()
    ts = split_multipliers(spec, t)
    dv = _input_weights(spec, d)
    ab = np.abs if absolute else (lambda a: a)
    offs = _offsets(spec)
    n = offs[-1]
    m = np.zeros((n, n))
    ws = spec.weights
    ell = spec.n_hidden_layers
    c = spec.skip
    sign = 1.0 if absolute else -1.0
    m[: offs[1], : offs[1]] = np.diag(sign * s * dv)
    if ell == 0:
        a = ws[0] if c is None else ws[0] + c
        m[: offs[1], : offs[1]] += ab(a).T @ ab(a)
        return m
    for k in range(1, ell + 1):
        r0, r1 = offs[k], offs[k + 1]
        c0, c1 = offs[k - 1], offs[k]
        blk = ts[k - 1][:, None] * ab(ws[k - 1])
        m[r0:r1, c0:c1] += blk
        m[c0:c1, r0:r1] += blk.T
        m[r0:r1, r0:r1] += np.diag((2.0 if absolute else -2.0) * ts[k - 1])
    wl = ab(ws[ell])
    r0, r1 = offs[ell], offs[ell + 1]
    m[r0:r1, r0:r1] += wl.T @ wl
    if c is not None:
        cc = ab(c)
        m[: offs[1], : offs[1]] += cc.T @ cc
        cross = cc.T @ wl
        m[: offs[1], r0:r1] += cross
        m[r0:r1, : offs[1]] += cross.T
    return m


def _chol(a: np.ndarray, what: str) -> tuple[np.ndarray, bool]:
    try:
        return sla.cho_factor(a, lower=True, check_finite=True)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise NotPositiveDefinite(f"{what} is not positive definite (Cholesky failed: {exc}).") from None


def schur_matrix(spec: NetworkSpec, t: np.ndarray | Sequence[float]) -> np.ndarray:
    """``Q = CᵀC + R(−S)⁻¹Rᵀ`` by block elimination of the block-tridiagonal ``−S``.

    Args:
        spec: the network (``output_slope`` folded in first).
        t: multipliers, flat.

    Returns:
        The symmetric ``n_0 × n_0`` matrix ``Q`` (module docstring).

    Raises:
        NotPositiveDefinite: if some ``P_k`` (hence ``−S``) is not positive definite.
        ValueError: for negative or non-finite multipliers.
    """
    spec = spec.effective()
    ts = split_multipliers(spec, t)
    for k, tk in enumerate(ts, start=1):
        if not np.all(np.isfinite(tk)):
            raise ValueError(f"multipliers of hidden layer {k} are not finite.")
        if np.any(tk < 0):
            raise ValueError(
                f"hidden layer {k} has negative multipliers; the S-procedure needs T = diag(t) ≥ 0."
            )
    ws = spec.weights
    c = spec.skip
    ell = spec.n_hidden_layers
    if ell == 0:
        a = ws[0] if c is None else ws[0] + c
        q = a.T @ a
        return 0.5 * (q + q.T)
    # G_k = T_{k+1} W_k for k = 1..l-1 (index k in this list is G_k; G_0 unused here).
    g = [None] + [ts[k][:, None] * ws[k] for k in range(1, ell)]
    chol: list[tuple[np.ndarray, bool] | None] = [None] * (ell + 1)
    wl = ws[ell]
    p = np.diag(2.0 * ts[ell - 1]) - wl.T @ wl
    chol[ell] = _chol(p, f"P_{ell} = 2T_{ell} − W_{ell}ᵀW_{ell}")
    for k in range(ell - 1, 0, -1):
        gk = g[k]
        x = sla.cho_solve(chol[k + 1], gk)
        p = np.diag(2.0 * ts[k - 1]) - gk.T @ x
        p = 0.5 * (p + p.T)
        chol[k] = _chol(p, f"P_{k} (Schur complement of hidden layers {k}..{ell})")
    b: list[np.ndarray | None] = [None] * (ell + 1)
    b[1] = ts[0][:, None] * ws[0]
    if c is not None:
        extra = wl.T @ c
        b[ell] = extra if b[ell] is None else b[ell] + extra
    # Backward accumulation of the right-hand side.
    bt: list[np.ndarray] = [np.zeros((n, spec.input_dim)) for n in (0,) + spec.hidden_dims]
    bt[ell] = b[ell] if b[ell] is not None else np.zeros((spec.hidden_dims[-1], spec.input_dim))
    for k in range(ell - 1, 0, -1):
        base = b[k] if b[k] is not None else np.zeros((spec.hidden_dims[k - 1], spec.input_dim))
        bt[k] = base + g[k].T @ sla.cho_solve(chol[k + 1], bt[k + 1])
    y: list[np.ndarray | None] = [None] * (ell + 1)
    y[1] = sla.cho_solve(chol[1], bt[1])
    for k in range(2, ell + 1):
        y[k] = sla.cho_solve(chol[k], bt[k] + g[k - 1] @ y[k - 1])
    q = np.zeros((spec.input_dim, spec.input_dim)) if c is None else c.T @ c
    for k in range(1, ell + 1):
        if b[k] is not None:
            q = q + b[k].T @ y[k]
    return 0.5 * (q + q.T)


def exact_scale(
    spec: NetworkSpec, t: np.ndarray | Sequence[float], d: np.ndarray | Sequence[float] | None = None
) -> float:
    """The exact smallest ``s`` with ``M(s; d, t) ≼ 0``: ``λ_max(D^{-1/2} Q D^{-1/2})``.

    Raises:
        NotPositiveDefinite: if ``−S`` is not positive definite (no ``s`` works).
        ValueError: for invalid multipliers or input weights.
    """
    q = schur_matrix(spec, t)
    dv = _input_weights(spec, d)
    if not np.all(np.isfinite(dv)) or np.any(dv <= 0):
        raise ValueError("input weights d must be positive and finite.")
    r = 1.0 / np.sqrt(dv)
    qs = r[:, None] * q * r[None, :]
    return float(max(np.linalg.eigvalsh(qs)[-1], 0.0))


def _value(s: float, d: np.ndarray, input_norm: str) -> float:
    v = s if input_norm == "l2" else s * float(np.sum(d))
    return math.sqrt(v) * (1.0 + 4.0 * _U)


def _shift(a: np.ndarray, m_abs_fro: float, n_out: int) -> float:
    n = a.shape[0]
    g = _gamma(n + 1)
    return g / (1.0 - 2.0 * g) * float(np.trace(a)) + _gamma(n_out + 3) * m_abs_fro + 4.0 * n * (
        2.0 * (n + 2) + float(np.max(np.diag(a)))
    ) * _ETA


def _equilibration(a: np.ndarray) -> np.ndarray:
    """Exponents ``e`` with ``2^{2e_i} a_ii ∈ [1/2, 2)`` (``e_i = 0`` where ``a_ii`` is not positive)."""
    diag = np.diag(a)
    ok = np.isfinite(diag) & (diag > 0)
    _, k = np.frexp(np.where(ok, diag, 1.0))
    return np.where(ok, -(k.astype(np.int64) // 2), 0)


def _shifted_cholesky(a: np.ndarray, m_abs: np.ndarray, n_out: int, extra: float) -> tuple[bool, float]:
    """Does ``A − c·I`` (``c`` = :func:`_shift` + ``extra``) have a float64 Cholesky factor?"""
    c = _shift(a, float(np.linalg.norm(m_abs)), n_out) + extra
    if not (np.all(np.isfinite(a)) and math.isfinite(c)):
        return False, c
    try:
        np.linalg.cholesky(a - c * np.eye(a.shape[0]))
    except np.linalg.LinAlgError:
        return False, c
    return True, c


def _confirm(spec: NetworkSpec, t: np.ndarray, s: float, d: np.ndarray) -> tuple[bool, float, bool, str]:
    """Dense float64 check that ``−M(s)`` is positive definite with the rounding shift.

    Tried first on the equilibrated ``Â = E A E`` (module docstring), then on ``A`` itself; either
    success is a proof.

    Returns:
        ``(confirmed, shift, equilibrated, reason)``: the shift of the successful (or, on failure,
        the equilibrated) test and whether that test was the equilibrated one.
    """
    a = -lmi_matrix(spec, t, s, d)
    m_abs = lmi_matrix(spec, t, s, d, absolute=True)
    n = a.shape[0]
    e = _equilibration(a)
    ee = e[:, None] + e[None, :]
    with np.errstate(over="ignore", under="ignore"):
        a_eq, m_eq = np.ldexp(a, ee), np.ldexp(m_abs, ee)
    # ldexp is exact except where an entry underflows (error ≤ η/2 each, ‖·‖₂ ≤ nη/2).
    ok, c_eq = _shifted_cholesky(a_eq, m_eq, spec.output_dim, n * _ETA)
    if ok:
        return True, c_eq, True, ""
    ok, c = _shifted_cholesky(a, m_abs, spec.output_dim, 0.0)
    if ok:
        return True, c, False, ""
    return False, c_eq, True, (
        f"−M(s={s:.6g}) minus the rounding shift has no Cholesky factor, neither equilibrated (shift "
        f"{c_eq:.3g}·I) nor as is (shift {c:.3g}·I): the LMI is not confirmed at this scale."
    )


def _prepare(
    spec: NetworkSpec, t: np.ndarray | Sequence[float], d: np.ndarray | Sequence[float] | None, input_norm: str
) -> tuple[NetworkSpec, np.ndarray, np.ndarray | None, np.ndarray, str]:
    if input_norm not in ("l2", "linf"):
        raise ValueError(f"input_norm must be 'l2' or 'linf', got {input_norm!r}.")
    if input_norm == "l2" and d is not None:
        raise ValueError("for the ℓ2 certificate the input block is −ρI; pass d=None.")
    spec = spec.effective()
    tv = np.asarray(t, dtype=np.float64).reshape(-1)
    split_multipliers(spec, tv)  # length check
    dv = _input_weights(spec, d)
    reason = ""
    if not np.all(np.isfinite(tv)):
        reason = "multipliers contain NaN or inf."
    elif np.any(tv < 0):
        reason = "multipliers are negative somewhere; the S-procedure needs T = diag(t) ≥ 0."
    elif not np.all(np.isfinite(dv)) or np.any(dv <= 0):
        reason = "input weights d must be positive and finite."
    return spec, tv, (None if d is None else dv), dv, reason


def _unverified(
    tv: np.ndarray, d: np.ndarray | None, input_norm: str, margin: float, reason: str, s_star: float = math.nan
) -> Certificate:
    return Certificate(
        status="unverified",
        value=math.inf,
        input_norm=input_norm,
        scale=math.nan,
        s_star=s_star,
        t=tv,
        d=d,
        margin=margin,
        reason=reason,
    )


def certify_multipliers(
    spec: NetworkSpec,
    t: np.ndarray | Sequence[float],
    *,
    d: np.ndarray | Sequence[float] | None = None,
    input_norm: str = "l2",
    margin: float = DEFAULT_MARGIN,
) -> Certificate:
    """Certify a Lipschitz bound from multipliers alone (any claimed ρ is discarded).

    Computes ``s* = exact_scale(spec, t, d)`` by block elimination, then confirms
    ``M(s_cert) ≼ 0`` by the shifted float64 Cholesky check, with
    ``s_cert = s*(1 + margin) + 2c/min(d)`` (``c`` the rounding shift, so that the input block
    clears it even when ``s* = 0``).

    Args:
        spec: the network.
        t: multipliers (flat, layer by layer; ``N`` entries, all ≥ 0).
        d: input weights for ``input_norm="linf"`` (``None`` for ℓ2).
        input_norm: ``"l2"`` (bound ``√s``) or ``"linf"`` (bound ``√(s Σd)``, ℓ∞ → ℓ2).
        margin: relative margin on ``s*``.

    Returns:
        A :class:`Certificate`; ``status == "unverified"`` (value ``inf``) with a reason if ``−S``
        is not positive definite, the multipliers are invalid, or the check fails.
    """
    if not (margin >= 0 and math.isfinite(margin)):
        raise ValueError(f"margin must be a finite non-negative number, got {margin}.")
    with blas_threads(1):
        return _certify(spec, t, d, input_norm, margin)


def _certify(
    spec: NetworkSpec,
    t: np.ndarray | Sequence[float],
    d: np.ndarray | Sequence[float] | None,
    input_norm: str,
    margin: float,
) -> Certificate:
    spec, tv, d_keep, dv, reason = _prepare(spec, t, d, input_norm)
    if reason:
        return _unverified(tv, d_keep, input_norm, margin, reason)
    try:
        s_star = exact_scale(spec, tv, dv)
    except NotPositiveDefinite as exc:
        return _unverified(tv, d_keep, input_norm, margin, f"−S is not positive definite: {exc}")
    s_cert = s_star * (1.0 + margin)
    a_trace = -float(np.trace(lmi_matrix(spec, tv, s_cert, dv)))
    n = spec.input_dim + spec.n_neurons
    c_est = _gamma(n + 1) / (1.0 - 2.0 * _gamma(n + 1)) * max(a_trace, 0.0)
    s_cert = s_cert + 2.0 * c_est / float(np.min(dv)) + 1e-300
    ok, c, eq, why = _confirm(spec, tv, s_cert, dv)
    if not ok:
        return _unverified(tv, d_keep, input_norm, margin, why, s_star)
    return Certificate(
        status="verified",
        value=_value(s_cert, dv, input_norm),
        input_norm=input_norm,
        scale=s_cert,
        s_star=s_star,
        t=tv,
        d=d_keep,
        margin=margin,
        shift=c,
        equilibrated=eq,
    )


def check_certificate(
    spec: NetworkSpec,
    t: np.ndarray | Sequence[float],
    s: float,
    *,
    d: np.ndarray | Sequence[float] | None = None,
    input_norm: str = "l2",
) -> Certificate:
    """Check a *claimed* scale ``s`` (e.g. a solver's ρ) for multipliers ``t``, without repair.

    Returns:
        ``"verified"`` with value ``√s`` (ℓ2) / ``√(sΣd)`` (ℓ∞) if ``M(s) ≼ 0`` is confirmed by the
        shifted float64 Cholesky check, otherwise ``"unverified"`` with ``value = inf``.
    """
    with blas_threads(1):
        return _check(spec, t, s, d, input_norm)


def _check(
    spec: NetworkSpec,
    t: np.ndarray | Sequence[float],
    s: float,
    d: np.ndarray | Sequence[float] | None,
    input_norm: str,
) -> Certificate:
    spec, tv, d_keep, dv, reason = _prepare(spec, t, d, input_norm)
    if reason:
        return _unverified(tv, d_keep, input_norm, 0.0, reason)
    if not (math.isfinite(s) and s >= 0):
        return _unverified(tv, d_keep, input_norm, 0.0, f"claimed scale {s} is not a finite non-negative number.")
    ok, c, eq, why = _confirm(spec, tv, float(s), dv)
    if not ok:
        return _unverified(tv, d_keep, input_norm, 0.0, why)
    return Certificate(
        status="verified",
        value=_value(float(s), dv, input_norm),
        input_norm=input_norm,
        scale=float(s),
        s_star=math.nan,
        t=tv,
        d=d_keep,
        margin=0.0,
        shift=c,
        equilibrated=eq,
    )
