r"""Fast, verified LipSDP bounds: a structure-exploiting primal-dual interior-point method.

The LipSDP problems (Fazlyab et al. 2019) solved here are, with the LMI ``M(s; d, t)`` of
:mod:`certify.lipschitz.verify` written as ``S(θ) = −M ⪰ 0``,

* ℓ2, LipSDP-Neuron: ``min ρ`` over ``θ = (ρ, t)``, input block ``−ρI``, ``T = diag(t)``;
  ``L₂ ≤ √ρ``;
* ℓ2, LipSDP-Layer: the same with ``t`` constant within each hidden layer;
* ℓ∞ (GeoLIP-equivalent, see :mod:`certify.lipschitz.linf`): ``min Σ_j τ_j`` with input block
  ``−diag(τ)``; ``L∞ ≤ √(Στ)``.

Each is ``min cᵀθ`` s.t. ``S(θ) = L(θ) − F_const ⪰ 0`` with ``L(θ) = Σ_j θ_j F_j``
(``F_τj = e_j e_jᵀ``, ``F_ti = −A_i``); its dual is ``max ⟨F_const, X⟩`` s.t. ``L*(X) = c``,
``X ⪰ 0``. We run a primal-dual path-following method (HKM search direction, Mehrotra
predictor-corrector, fraction-to-the-boundary steps; e.g. Todd, Toh & Tütüncü 1998, SDPT3):

* the primal iterate stays strictly feasible (every iterate is a certifiable LipSDP point);
* the dual starts strictly feasible too: averages of ``zzᵀ`` over "activation-pattern" vectors
  ``z = (ξ⁰, D_1W_0ξ⁰, ...)`` with ``D_k`` random 0/1 diagonals satisfy every neuron's constraint
  ``⟨A_i, X⟩ = 0`` exactly, so the dual objective is a lower bound on the SDP optimum (up to the
  reported rounding-level dual infeasibility) and the gap is a certified distance to optimality;
* the Newton system is the ``p × p`` Schur matrix ``M_ij = tr(F_i X F_j S⁻¹)``.

Structure used (the reason this is fast): with the neuron directions ``A_i = e_p u_iᵀ + u_i e_pᵀ``
(``p`` the neuron's position, ``u_i = w_i − e_p``, ``w_i`` row ``i`` of ``W_{k-1}`` placed in the
previous layer's block, so that ``ζᵀA_iζ = 2ξ_i(w_i·ξ^{k−1} − ξ_i)``) and ``Y ∈ {X, Z = S⁻¹}``:

* ``M_ττ = X_in ∘ Z_in``,  ``M_τt[j,i] = −(X_{jp}(ZU)_{ji} + (XU)_{ji} Z_{pj})``,
* ``M_tt = G^X_ue∘(G^Z_ue)ᵀ + G^X_uu∘G^Z_ee + G^X_ee∘G^Z_uu + (G^X_ue)ᵀ∘G^Z_ue``, with
  ``G^Y_ee = Y_hh``, ``G^Y_ue = (YU)_hᵀ``, ``G^Y_uu = Uᵀ Y U``,

where ``YU`` and ``UᵀYU`` are formed layer by layer from the ``W_k`` (``U`` is block-sparse). An
iteration is ``O((n_0 + N)³)`` dense BLAS-3 work; no ``(n²)²`` conic KKT system is ever formed
(which is what makes a generic conic solver take minutes at 2×64, docs/theory.md). The network is first
normalised to unit spectral norms (the LipSDP value is exactly homogeneous in the layer scales,
with ``t_k`` rescaled by ``γ/c_k²``); the warm start ``t = 1`` is strictly feasible for the
normalised net with ``ρ*(1) ≤ 1`` (the product bound squared), so the result never exceeds the
product bound.

The interior-point iterate is never reported as such: the final multipliers are mapped back to the
original network and certified by :func:`certify.lipschitz.verify.certify_multipliers` (exact
``ρ*(t)`` by block elimination of the block-tridiagonal ``−S``, then a float64 Cholesky check).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
import scipy.linalg as sla
import scipy.sparse.linalg as spla
from torch import nn

from certify.lipschitz._blas import blas_threads
from certify.lipschitz.network import NetworkSpec, extract_network
from certify.lipschitz.result import LipschitzResult
from certify.lipschitz.verify import DEFAULT_MARGIN, NotPositiveDefinite, certify_multipliers, exact_scale, lmi_matrix

__all__ = ["fast_lipsdp", "normalize", "denormalize_multipliers", "PDTrace"]


def normalize(spec: NetworkSpec) -> tuple[NetworkSpec, np.ndarray, np.ndarray, float]:
    """Scale every layer to unit spectral norm.

    Returns:
        ``(spec_hat, sigma, c, gamma)`` with ``Ŵ_k = W_k/σ_k``, ``Ĉ = C/√γ``, ``c_k = Π_{j<k} σ_j``
        (``c_0 = 1``) and ``√γ = Π_k σ_k``. A LipSDP point ``(ρ̂, t̂, τ̂)`` of the normalised net
        maps to ``ρ = γρ̂``, ``τ = γτ̂``, ``t_k = γ t̂_k / c_k²`` for the original (exactly).
    """
    spec = spec.effective()
    sig = np.array([float(np.linalg.norm(w, 2)) for w in spec.weights])
    sig = np.where(sig > 0, sig, 1.0)
    c = np.concatenate([[1.0], np.cumprod(sig)[:-1]])
    sqrt_gamma = float(np.prod(sig))
    weights = tuple(w / s for w, s in zip(spec.weights, sig))
    skip = None if spec.skip is None else spec.skip / sqrt_gamma
    return replace(spec, weights=weights, skip=skip), sig, c, sqrt_gamma**2


def denormalize_multipliers(spec: NetworkSpec, t_hat: np.ndarray, c: np.ndarray, gamma: float) -> np.ndarray:
    """Map multipliers of the normalised net (:func:`normalize`) back: ``t_k = γ t̂_k / c_k²``.

    Args:
        spec: the network (original or normalised: only its hidden widths are used).
        t_hat: flat multipliers of the normalised net, ``N`` entries.
        c: the ``c_k`` returned by :func:`normalize`.
        gamma: the ``γ`` returned by :func:`normalize`.

    Returns:
        The flat multipliers of the original network.

    Raises:
        ValueError: if ``t_hat`` does not have one entry per hidden neuron.
    """
    t_hat = np.asarray(t_hat, dtype=np.float64).reshape(-1)
    if t_hat.size != spec.n_neurons:
        raise ValueError(f"expected {spec.n_neurons} multipliers (one per hidden neuron), got {t_hat.size}.")
    out = np.empty_like(t_hat)
    pos = 0
    for k, n in enumerate(spec.hidden_dims):
        out[pos : pos + n] = gamma * t_hat[pos : pos + n] / c[k + 1] ** 2
        pos += n
    return out


@dataclass
class PDTrace:
    """Diagnostics of one interior-point run (normalised units)."""

    iterations: int = 0
    primal: float = math.nan
    dual: float = math.nan
    dual_infeasibility: float = math.nan
    stopped: str = ""


class _Problem:
    """The normalised LipSDP problem in the form ``min cᵀθ, F(θ) ≻ 0``."""

    def __init__(self, spec: NetworkSpec, *, variant: str, input_norm: str) -> None:
        self.spec = spec
        self.n0 = spec.input_dim
        self.dims = spec.hidden_dims
        self.N = spec.n_neurons
        self.n = self.n0 + self.N
        self.offs = [0, self.n0]
        for d in self.dims:
            self.offs.append(self.offs[-1] + d)
        ell = spec.n_hidden_layers
        # Constant part F_const = M(s = 0, t = 0) (the output and skip terms): F(θ) = L(θ) − F_const.
        self.f_const = lmi_matrix(spec, np.zeros(self.N), 0.0)
        # Aggregation of base directions into variables.
        self.p_in = np.ones((self.n0, 1)) if input_norm == "l2" else np.eye(self.n0)
        if variant == "neuron":
            self.p_h = None  # identity
            self.n_h = self.N
        else:
            self.p_h = np.zeros((self.N, ell))
            for k in range(ell):
                self.p_h[self.offs[k + 1] - self.n0 : self.offs[k + 2] - self.n0, k] = 1.0
            self.n_h = ell
        self.n_in = self.p_in.shape[1]
        self.cvec = np.concatenate([np.ones(self.n_in), np.zeros(self.n_h)])

    def split(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The input weights ``τ`` (``ρ·1`` for ℓ2) and the per-neuron multipliers ``t`` of ``θ``."""
        tau = self.p_in @ theta[: self.n_in]
        th = theta[self.n_in :]
        t = th if self.p_h is None else self.p_h @ th
        return tau, t

    def matrix(self, theta: np.ndarray) -> np.ndarray:
        """``F(θ) = −M(1; τ, t)`` (the LMI of :func:`certify.lipschitz.verify.lmi_matrix`)."""
        tau, t = self.split(theta)
        return -lmi_matrix(self.spec, t, 1.0, tau)

    def linear(self, theta: np.ndarray) -> np.ndarray:
        """The linear part ``L(θ) = Σ_j θ_j F_j`` (so ``F(θ) = L(θ) − F_const``)."""
        return self.matrix(theta) + self.f_const

    def _times_u(self, y: np.ndarray) -> np.ndarray:
        """``Y U`` (``n × N``) for symmetric ``Y``, using the block sparsity of ``U = W' − E``."""
        n0 = self.n0
        yu = np.empty((self.n, self.N))
        for k, w in enumerate(self.spec.weights[:-1]):
            c0, c1 = self.offs[k], self.offs[k + 1]
            cols = slice(self.offs[k + 1] - n0, self.offs[k + 2] - n0)
            yu[:, cols] = y[:, c0:c1] @ w.T
        yu -= y[:, n0:]
        return yu

    def _ut_times(self, yu: np.ndarray) -> np.ndarray:
        """``Uᵀ (Y U)`` (``N × N``), layer by layer."""
        n0 = self.n0
        out = np.empty((self.N, self.N))
        for k, w in enumerate(self.spec.weights[:-1]):
            c0, c1 = self.offs[k], self.offs[k + 1]
            rows = slice(self.offs[k + 1] - n0, self.offs[k + 2] - n0)
            out[rows, :] = w @ yu[c0:c1, :] - yu[self.offs[k + 1] : self.offs[k + 2], :]
        return 0.5 * (out + out.T)

    def adjoint(self, y: np.ndarray) -> np.ndarray:
        """``L*(Y) = (⟨F_j, Y⟩)_j`` for symmetric ``Y`` (``⟨B_j, Y⟩ = Y_jj``, ``⟨−A_i, Y⟩ = −2(YU)_{p i}``)."""
        g_in = self.p_in.T @ np.diag(y)[: self.n0]
        if self.N == 0:
            return g_in
        g_neu = -2.0 * np.diag(self._times_u(y)[self.n0 :, :])
        if self.p_h is not None:
            g_neu = self.p_h.T @ g_neu
        return np.concatenate([g_in, g_neu])

    def schur(self, x: np.ndarray, z: np.ndarray) -> np.ndarray:
        """The HKM Schur matrix ``M_ij = tr(F_i X F_j Z)`` (module docstring), ``p × p``."""
        n0, N = self.n0, self.N
        m_inin = x[:n0, :n0] * z[:n0, :n0]
        if N == 0:
            return self.p_in.T @ m_inin @ self.p_in
        xu, zu = self._times_u(x), self._times_u(z)
        m_inneu = -(x[:n0, n0:] * zu[:n0, :] + xu[:n0, :] * z[:n0, n0:])
        gue_x, gue_z = xu[n0:, :].T, zu[n0:, :].T
        gee_x, gee_z = x[n0:, n0:], z[n0:, n0:]
        guu_x, guu_z = self._ut_times(xu), self._ut_times(zu)
        m_tt = gue_x * gue_z.T + guu_x * gee_z + gee_x * guu_z + gue_x.T * gue_z
        if self.p_h is not None:
            m_inneu = m_inneu @ self.p_h
            m_tt = self.p_h.T @ m_tt @ self.p_h
        top = np.hstack([self.p_in.T @ m_inin @ self.p_in, self.p_in.T @ m_inneu])
        bot = np.hstack([(self.p_in.T @ m_inneu).T, m_tt])
        m = np.vstack([top, bot])
        return 0.5 * (m + m.T)


def _chol(f: np.ndarray) -> np.ndarray | None:
    c, info = sla.lapack.dpotrf(f, lower=1, clean=1, overwrite_a=0)
    return c if info == 0 else None


def _inverse(chol: np.ndarray) -> np.ndarray:
    zi, info = sla.lapack.dpotri(chol, lower=1)
    if info != 0:
        raise NotPositiveDefinite("inverse of a Cholesky factor failed.")
    z = np.tril(zi)
    return z + np.tril(z, -1).T


def _sym(a: np.ndarray) -> np.ndarray:
    return 0.5 * (a + a.T)


#: How :func:`_interior_point` finds its step lengths: ``"lanczos"`` (default) or ``"eigh"`` (the dense
#: generalized eigensolver, slower; kept for comparison, ``bench/lipschitz.py``'s ``before`` path).
STEP_METHODS: tuple[str, ...] = ("lanczos", "eigh")
#: Relative accuracy of the Lanczos step lengths (a Ritz value a little above ``λ_min`` only lengthens the
#: step by that fraction, and the step taken is at most 0.99 of it and re-checked by Cholesky).
_LANCZOS_TOL = 1e-6


def _max_step_eigh(a: np.ndarray, d: np.ndarray) -> float:
    """Largest ``α`` with ``A + αD ⪰ 0`` for ``A ≻ 0``: ``−1/λ_min`` of the pencil ``D v = λ A v`` (dense)."""
    lam = float(sla.eigh(d, a, eigvals_only=True, subset_by_index=[0, 0], driver="gvx", check_finite=False)[0])
    return math.inf if lam >= 0 else -1.0 / lam


def _max_step_lanczos(a: np.ndarray, chol: np.ndarray, d: np.ndarray, v0: np.ndarray) -> float:
    """:func:`_max_step_eigh` by Lanczos on ``L⁻¹DL⁻ᵀ`` (``A = LLᵀ``, ``chol`` = ``L``), matrix-free.

    The pencil's smallest eigenvalue is that of ``L⁻¹DL⁻ᵀ``; ARPACK finds it from products with it (two
    triangular solves and one product with ``D``, ``O(n²)`` each; typically 20--60 of them) instead of the
    ``O(n³)`` reduction and tridiagonalisation of the dense solver, which took ~40 % of an iteration.  The
    Ritz value can sit slightly above ``λ_min`` (a step slightly too long); the caller takes a fraction of it
    and re-checks the new iterate by Cholesky, so only speed depends on its accuracy.  Falls back to the
    dense solver if ARPACK does not converge.
    """
    n = d.shape[0]
    if n <= 64:
        return _max_step_eigh(a, d)

    trtrs = sla.lapack.dtrtrs

    def matvec(v: np.ndarray) -> np.ndarray:
        y, _ = trtrs(chol, np.ravel(v), lower=1, trans=1)
        y, _ = trtrs(chol, d @ y, lower=1, trans=0)
        return y

    op = spla.LinearOperator((n, n), matvec=matvec, dtype=np.float64)
    try:
        lam = float(spla.eigsh(op, k=1, which="SA", tol=_LANCZOS_TOL, v0=v0, ncv=min(n - 1, 24), maxiter=20 * n,
                               return_eigenvectors=False)[0])
    except (spla.ArpackNoConvergence, spla.ArpackError):
        return _max_step_eigh(a, d)
    return math.inf if lam >= 0 else -1.0 / lam


def _solve(mc: tuple[np.ndarray, bool], rhs: np.ndarray) -> np.ndarray:
    return sla.cho_solve(mc, rhs, check_finite=False)


def _factor(m: np.ndarray) -> tuple[np.ndarray, bool]:
    try:
        return sla.cho_factor(m, lower=True, check_finite=False)
    except np.linalg.LinAlgError:
        reg = 1e-13 * max(float(np.trace(m)) / m.shape[0], 1e-300)
        for _ in range(8):
            try:
                return sla.cho_factor(m + reg * np.eye(m.shape[0]), lower=True, check_finite=False)
            except np.linalg.LinAlgError:
                reg *= 100.0
        raise NotPositiveDefinite("the Schur matrix of the interior-point step is singular.") from None


def _dual_start(prob: _Problem, seed: int = 0) -> np.ndarray | None:
    """A strictly feasible dual point ``X ≻ 0`` with ``L*(X) = c`` exactly (up to rounding).

    Each sample ``z = (ξ⁰, ξ¹, ..., ξˡ)`` has random-sign inputs ``ξ⁰ ∈ {±1}^{n_0}`` and
    ``ξᵏ = D_k W_{k-1} ξ^{k-1}`` with a random 0/1 diagonal ``D_k``, so every neuron satisfies
    ``ξ_i((Wξ)_i − ξ_i) = 0``, i.e. ``⟨A_i, zzᵀ⟩ = 0``; and ``(zzᵀ)_jj = 1`` on the inputs. The
    average of ``2n`` such ``zzᵀ`` (divided by ``n_0`` for ℓ2, where the constraint is
    ``tr X_in = 1``) is dual feasible; it is returned if it is positive definite.
    """
    rng = np.random.default_rng(seed)
    r = 2 * prob.n + 16
    xi = rng.choice(np.array([-1.0, 1.0]), size=(prob.n0, r))
    blocks = [xi]
    for w in prob.spec.weights[:-1]:
        pre = w @ blocks[-1]
        blocks.append(pre * (rng.random(pre.shape) < 0.5))
    zmat = np.vstack(blocks)
    x = zmat @ zmat.T / (r * (prob.n0 if prob.n_in == 1 else 1.0))
    return x if _chol(x) is not None else None


@dataclass
class _Iterate:
    """A primal-dual point: ``θ``, ``S = F(θ)`` with its Cholesky factor, ``Z = S⁻¹``, and ``X`` with its factor.

    ``lx`` is ``None`` when ``X`` has no Cholesky factor (the dual iterate lost definiteness).
    """

    theta: np.ndarray
    s: np.ndarray
    ls: np.ndarray
    z: np.ndarray
    x: np.ndarray
    lx: np.ndarray | None


def _start(prob: _Problem, theta: np.ndarray) -> _Iterate:
    """The first iterate: the strictly feasible ``θ`` with the dual point of :func:`_dual_start`, or ``μ₀S⁻¹``.

    Raises:
        NotPositiveDefinite: if ``F(θ)`` has no Cholesky factor.
    """
    s_mat = prob.matrix(theta)
    ls = _chol(s_mat)
    if ls is None:
        raise NotPositiveDefinite("the warm start is not strictly feasible.")
    z = _inverse(ls)
    x = _dual_start(prob)
    if x is None:
        g = prob.adjoint(z)
        mu0 = float(prob.cvec @ g) / float(g @ g) if float(g @ g) > 0 else math.nan
        if not (math.isfinite(mu0) and mu0 > 0):
            mu0 = float(prob.cvec @ theta) / float(prob.n)
        x = mu0 * z
    return _Iterate(theta, s_mat, ls, z, x, _chol(x))


def _step_rule(step: str, n: int) -> Callable[[np.ndarray, np.ndarray, np.ndarray], float]:
    """The step-length rule ``(A, chol A, D) ↦ max α with A + αD ⪰ 0`` of ``step`` (:data:`STEP_METHODS`).

    The Lanczos rule starts every run from the same vector (standard normal, seed 0, ``n`` entries).
    """
    if step == "lanczos":
        v0 = np.random.default_rng(0).standard_normal(n)

        def lanczos(a: np.ndarray, chol: np.ndarray, d: np.ndarray) -> float:
            return _max_step_lanczos(a, chol, d, v0)

        return lanczos

    def eigh(a: np.ndarray, chol: np.ndarray, d: np.ndarray) -> float:
        return _max_step_eigh(a, d)

    return eigh


def _record(prob: _Problem, it: _Iterate, trace: PDTrace) -> None:
    """Record the primal and dual objectives of ``it`` and its relative dual infeasibility in ``trace``."""
    c = prob.cvec
    rd = c - prob.adjoint(it.x)
    trace.primal, trace.dual = float(c @ it.theta), float(np.sum(prob.f_const * it.x))
    trace.dual_infeasibility = float(np.linalg.norm(rd)) / (1.0 + float(np.linalg.norm(c)))


def _stop_reason(trace: PDTrace, rel_tol: float, max_iter: int, deadline: float | None,
                 stop_below: float | None) -> str:
    """Why the interior point stops at the iterate recorded in ``trace`` (``""``: it goes on)."""
    pobj = trace.primal
    if abs(pobj - trace.dual) <= rel_tol * (1.0 + abs(pobj)) and trace.dual_infeasibility <= rel_tol:
        return "converged"
    if stop_below is not None and pobj < stop_below:
        return "below target"
    if trace.iterations >= max_iter or (deadline is not None and time.perf_counter() > deadline):
        return "iteration or time limit"
    return ""


def _search_direction(
    prob: _Problem,
    it: _Iterate,
    mu: float,
    gamma: float,
    max_step: Callable[[np.ndarray, np.ndarray, np.ndarray], float],
) -> tuple[np.ndarray, np.ndarray, float, float]:
    """The Mehrotra predictor-corrector HKM direction at ``it`` and its fraction-to-the-boundary step lengths.

    Returns:
        ``(Δθ, ΔX, α_p, α_d)``, the step lengths at most 1 and ``gamma`` times the distance to the boundary.
    """
    n, c = float(prob.n), prob.cvec
    x, z, s_mat = it.x, it.z, it.s
    mc = _factor(prob.schur(x, z))
    # Predictor (affine scaling, σ = 0).
    d_th = _solve(mc, -c)
    d_s = prob.linear(d_th)
    d_x = -x - _sym(x @ d_s @ z)
    a_p = min(1.0, gamma * max_step(s_mat, it.ls, d_s))
    a_d = min(1.0, gamma * max_step(x, it.lx, d_x))
    mu_aff = float(np.sum((x + a_d * d_x) * (s_mat + a_p * d_s))) / n
    sigma = min(1.0, max(0.0, (mu_aff / mu) ** 3)) if mu > 0 else 0.0
    # Corrector with the second-order term ΔX_a ΔS_a S⁻¹.
    corr = _sym(d_x @ d_s @ z)
    rhs = sigma * mu * prob.adjoint(z) - prob.adjoint(corr) - c
    d_th = _solve(mc, rhs)
    d_s = prob.linear(d_th)
    d_x = sigma * mu * z - x - _sym(x @ d_s @ z) - corr
    a_p = min(1.0, gamma * max_step(s_mat, it.ls, d_s))
    a_d = min(1.0, gamma * max_step(x, it.lx, d_x))
    return d_th, d_x, a_p, a_d


def _primal_step(
    prob: _Problem, theta: np.ndarray, d_th: np.ndarray, a_p: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float] | None:
    """The step ``θ + α Δθ`` from ``α = a_p``, shortened by 0.8 until ``F`` there has a Cholesky factor.

    Returns:
        ``(θ_new, F(θ_new), its Cholesky factor, α)``, or ``None`` if no step of at least 1e-12 passes.
    """
    while True:
        cand = theta + a_p * d_th
        s_new = prob.matrix(cand)
        ls_new = _chol(s_new)
        if ls_new is not None:
            return cand, s_new, ls_new, a_p
        if a_p < 1e-12:
            return None
        a_p *= 0.8


def _dual_step(x: np.ndarray, d_x: np.ndarray, a_d: float) -> tuple[np.ndarray, np.ndarray | None, float]:
    """The step ``X + α ΔX`` from ``α = a_d``, shortened by 0.8 until it has a Cholesky factor or ``α < 1e-12``.

    Returns:
        ``(X_new, its Cholesky factor or None, α)``.
    """
    while True:
        x_new = _sym(x + a_d * d_x)
        lx = _chol(x_new)
        if lx is not None or a_d < 1e-12:
            return x_new, lx, a_d
        a_d *= 0.8


def _interior_point(
    prob: _Problem,
    theta: np.ndarray,
    *,
    rel_tol: float,
    max_iter: int,
    deadline: float | None,
    stop_below: float | None = None,
    step: str = "lanczos",
) -> tuple[np.ndarray, np.ndarray | None, PDTrace]:
    """Primal-dual interior point (HKM direction, Mehrotra predictor-corrector).

    Primal ``min cᵀθ, S = F(θ) ⪰ 0`` (kept strictly feasible: ``θ`` starts strictly feasible and
    every step stays inside by a fraction-to-boundary rule, re-checked by Cholesky); dual
    ``max ⟨F_const, X⟩, L*(X) = c, X ⪰ 0``, started at the strictly feasible point of
    :func:`_dual_start` (which the Newton steps keep feasible), or, if that point is singular
    (e.g. a neuron with all-zero weights), at ``μ₀S⁻¹`` with its residual driven to zero.
    ``stop_below`` stops as soon as the primal objective ``cᵀθ`` is below it (every primal iterate
    is strictly feasible, so the current one is certifiable).  ``step`` (:data:`STEP_METHODS`) is how the
    fraction-to-the-boundary step lengths are found; both iterates are re-checked by Cholesky after every
    step, and the step is shortened until the check passes.
    """
    if step not in STEP_METHODS:
        raise ValueError(f"step must be one of {STEP_METHODS}, got {step!r}.")
    trace = PDTrace()
    it = _start(prob, theta)
    max_step = _step_rule(step, prob.n)
    gamma = 0.9
    while True:
        if it.lx is None:
            trace.stopped = "dual iterate lost definiteness"
            break
        mu = float(np.sum(it.x * it.s)) / float(prob.n)
        _record(prob, it, trace)
        trace.stopped = _stop_reason(trace, rel_tol, max_iter, deadline, stop_below)
        if trace.stopped:
            break
        trace.iterations += 1
        d_th, d_x, a_p, a_d = _search_direction(prob, it, mu, gamma, max_step)
        primal = _primal_step(prob, it.theta, d_th, a_p)
        if primal is None:
            trace.stopped = "primal step failed"
            break
        theta_new, s_new, ls_new, a_p = primal
        x_new, lx, a_d = _dual_step(it.x, d_x, a_d)
        it = _Iterate(theta_new, s_new, ls_new, _inverse(ls_new), x_new, lx)
        gamma = 0.9 + 0.09 * min(a_p, a_d)
    return it.theta, it.x, trace


def fast_lipsdp(
    net: nn.Module | NetworkSpec,
    *,
    variant: str = "neuron",
    input_norm: str = "l2",
    rel_tol: float = 1e-7,
    max_iter: int = 100,
    time_limit: float | None = None,
    margin: float = DEFAULT_MARGIN,
    block: str = "full",
    threads: int | None = 1,
    target: float | None = None,
    step: str = "lanczos",
) -> LipschitzResult:
    """Verified LipSDP-Neuron/-Layer bound (ℓ2, or the ℓ∞ GeoLIP-equivalent) by a structured IPM.

    Args:
        net: the network (restrict its inputs first for a partial constant).
        variant: ``"neuron"`` (``T = diag(t)``) or ``"layer"`` (``T_k = λ_k I``).
        input_norm: ``"l2"`` (bound on ``L₂``) or ``"linf"`` (bound on the ℓ∞ → ℓ2 constant,
            which bounds ``L∞``; for scalar outputs the GeoLIP program).
        rel_tol: stop when the relative primal-dual gap and the dual infeasibility are below it.
        max_iter: cap on interior-point iterations.
        time_limit: optional wall-clock budget; the current iterate is certified when it runs out
            (every primal iterate is strictly feasible, hence certifiable).
        margin: relative margin used by the verifier.
        block: label for the report.
        threads: OpenBLAS threads during the solve (default 1, see :mod:`certify.lipschitz._blas`;
            ``None`` leaves the setting alone).
        target: stop as soon as the primal value (the bound the current multipliers give) is
            below ``target`` instead of converging, for a caller that only needs *some* certified
            bound below it (e.g. to show that an output row is not the largest); the result is
            certified as usual.
        step: how the interior point finds its step lengths (:data:`STEP_METHODS`: ``"lanczos"``, or the
            slower dense ``"eigh"``); the certified value is that of the final
            multipliers either way.

    Returns:
        A :class:`LipschitzResult` (``status`` ``"verified"``, or ``"unverified"`` with value
        ``inf``). ``details`` holds the multipliers ``t`` (and ``d``), the certificate, the
        iteration count, ``dual_value`` (the Lipschitz value of the dual objective: a lower bound
        on the SDP optimum up to the reported ``dual_infeasibility``) and ``gap_estimate``
        (certified value vs. ``dual_value``, relative).
    """
    if variant not in ("neuron", "layer"):
        raise ValueError(f"variant must be 'neuron' or 'layer', got {variant!r}.")
    if input_norm not in ("l2", "linf"):
        raise ValueError(f"input_norm must be 'l2' or 'linf', got {input_norm!r}.")
    with blas_threads(threads):
        return _fast(net, variant, input_norm, rel_tol, max_iter, time_limit, margin, block, target, step)


def _fast(
    net: nn.Module | NetworkSpec,
    variant: str,
    input_norm: str,
    rel_tol: float,
    max_iter: int,
    time_limit: float | None,
    margin: float,
    block: str,
    target: float | None = None,
    step: str = "lanczos",
) -> LipschitzResult:
    t0 = time.perf_counter()
    spec = extract_network(net).effective()
    spec_hat, _sig, c, gamma = normalize(spec)
    prob = _Problem(spec_hat, variant=variant, input_norm=input_norm)
    theta_h = np.ones(prob.n_h)
    _, t_start = prob.split(np.concatenate([np.zeros(prob.n_in), theta_h]))
    s0 = exact_scale(spec_hat, t_start)
    theta = np.concatenate([np.full(prob.n_in, 2.0 * s0 + 1e-3), theta_h])
    deadline = None if time_limit is None else t0 + float(time_limit)
    stop_below = None if target is None or not target > 0 else float(target) ** 2 / gamma
    theta, _x, trace = _interior_point(prob, theta, rel_tol=rel_tol, max_iter=max_iter, deadline=deadline,
                                       stop_below=stop_below, step=step)
    tau_hat, t_hat = prob.split(theta)
    t_orig = denormalize_multipliers(spec, t_hat, c, gamma)
    d = None if input_norm == "l2" else tau_hat / float(np.max(tau_hat))
    cert = certify_multipliers(spec, t_orig, d=d, input_norm=input_norm, margin=margin)
    dual_value = math.sqrt(max(trace.dual, 0.0) * gamma) if math.isfinite(trace.dual) else math.nan
    gap_est = (cert.value - dual_value) / cert.value if math.isfinite(cert.value) and cert.value > 0 else math.nan
    return LipschitzResult(
        value=cert.value,
        norm=input_norm,  # type: ignore[arg-type]
        method=f"fast-{variant}" if input_norm == "l2" else f"fast-linf-{variant}",
        status="verified" if cert.verified else "unverified",
        kind="upper",
        solve_time=time.perf_counter() - t0,
        block=block,
        input_dim=spec.input_dim,
        output_dim=spec.output_dim,
        details={
            "certificate": cert,
            "t": t_orig,
            "d": d,
            "primal_value": math.sqrt(max(trace.primal, 0.0) * gamma),
            "dual_value": dual_value,
            "dual_infeasibility": trace.dual_infeasibility,
            "gap_estimate": gap_est,
            "iterations": trace.iterations,
            "stopped": trace.stopped,
            "reason": cert.reason,
        },
    )
