r"""Perturbation cost bounds: the paper's Lemmas 2 and 3 as stated, their sound forms, inversion.

Setting (paper §"Theoretical Analysis of Adversarial Attack"; docs/theory.md): constraint network ψ,
policy π, dynamics ``s_{t+1} = f(s_t, a_t)``, observation perturbations ``‖δ_t‖_threat ≤ ε``
(ℓ∞ in the threat model). ``h(s) = ψ(s, π(s))``, ``g(s) = f(s, π(s))``, ``L_o`` the sensitivity of
``f(s, π(o))`` to the observation ``o``; ``L_X`` are Lipschitz constants in one norm ``ν``
(``"l2"`` or ``"linf"``), with the ε-ball's radius in ``ν`` equal to ``r·ε``
(:func:`certify.lipschitz.norms.perturbation_radius`: ``r = √n`` for an ℓ∞ threat and ℓ2
constants, else 1).

Every bound is affine in ε, ``B(ε) = B₀ + K ε``:

=============================  ===========================================================  =========
bound                          ``K``                                                        form
=============================  ===========================================================  =========
Lemma 2 (paper)                ``r L_ψ``  (L_ψ w.r.t. the state only)                       as stated
Lemma 2, sound, observed       ``r L_h``, ``L_h ≤ L_ψ,s + L_ψ,a L_π``: bounds
                               ``ψ(s+δ, π(s+δ))``                                           sound
Lemma 2, sound, incurred       ``r L_ψ,a L_π``: bounds ``ψ(s, π(s+δ))`` (true state)        sound
Lemma 3 (paper)                ``r L_ψ G(L_f, T)``, ``G(L, T) = Σ_{k<T} L^k
                               = (1 − L^T)/(1 − L)``                                        as stated
Lemma 3, sound (state cost)    ``r L_ψ L_o D(L_g, T)``, ``D(L, T) = Σ_{t=1}^{T} G(L, t)``;
                               bounds ``Σ_{t=1}^T ψ(s̃_t)`` (costs after each of T steps)    sound
Lemma 3, sound (state-action)  ``r [L_h L_o D(L_g, T−1) + T L_ψ,a L_π]``; bounds
                               ``Σ_{t=0}^{T−1} ψ(s̃_t, π(s̃_t + δ_t))``                     sound
Lemma 3, sound (observed)      ``r L_h [L_o D(L_g, T−1) + T]``; bounds the paper's left side
                               ``Σ_{t=0}^{T−1} ψ(s̃_t+δ_t, π(s̃_t+δ_t))``                   sound
=============================  ===========================================================  =========

Why the sound forms (docs/theory.md): with the same initial state and deterministic dynamics,
``e_t = ‖s̃_t − s_t‖`` obeys ``e_0 = 0``, ``e_{t+1} ≤ L_g e_t + L_o r ε`` (split
``f(s̃, π(s̃ + δ)) − f(s, π(s))`` at ``f(s̃, π(s̃))``), so ``e_t ≤ L_o r ε G(L_g, t)``; then
``ψ(s̃_t) − ψ(s_t) ≤ L_ψ e_t`` and, for a state-action cost,
``ψ(s̃_t, π(s̃_t+δ_t)) − ψ(s_t, π(s_t)) ≤ L_ψ,a L_π r ε + L_h e_t``. The paper's Lemma 3 keeps only
the first step's perturbation and drops the action change; its bound can be violated (see the
scalar counterexample in docs/theory.md and ``tests/test_bounds.py``).

Numerics: ``G`` and ``D`` are computed by binary splitting of the sums with only additions of
non-negative terms (no cancellation at ``L = 1`` and no ``0/0``; exact at ``L = 1``), in the log
domain for ``L > 1`` so that large horizons do not overflow; a slope that exceeds the float range
is reported as ``inf`` with its finite ``log_slope``, and the inversion ``ε*(C) = C/K`` is done in
logs.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from certify.lipschitz.norms import perturbation_radius
from certify.lipschitz.result import LipschitzResult, check_norm

__all__ = [
    "BoundResult",
    "check_eps",
    "geometric_sum",
    "log_geometric_sum",
    "cumulative_geometric_sum",
    "log_cumulative_geometric_sum",
    "lemma2_paper",
    "lemma2_sound",
    "lemma2_sound_incurred",
    "lemma3_paper",
    "lemma3_sound",
    "lemma3_sound_state_action",
    "lemma3_sound_observed",
    "epsilon_budget",
]

Const = LipschitzResult | float


# ---------------------------------------------------------------------------------------------
# Geometric sums (the single home of G(L, t) and D(L, T)).
# ---------------------------------------------------------------------------------------------
def _check_rate(L: float, name: str = "L") -> float:
    L = float(L)
    if math.isnan(L) or L < 0:
        raise ValueError(f"{name} must be a non-negative number, got {L}.")
    return L


def _check_horizon(T: int, name: str = "T") -> int:
    if isinstance(T, bool) or not isinstance(T, int) and not (isinstance(T, float) and T.is_integer()):
        raise ValueError(f"{name} must be an integer number of steps, got {T!r}.")
    T = int(T)
    if T < 1:
        raise ValueError(f"{name} must be at least 1 step, got {T}; a horizon counts the perturbed steps.")
    return T


def _segment(q: float, n: int) -> tuple[float, float]:
    """``(A, B) = (Σ_{k<n} q^k, Σ_{k<n} k q^k)`` for ``0 ≤ q ≤ 1`` by binary splitting.

    Concatenating segments of lengths ``n₁, n₂`` (sums ``A_i, B_i``, ``P_i = q^{n_i}``):
    ``A = A₁ + P₁A₂``, ``B = B₁ + P₁(B₂ + n₁A₂)``, ``P = P₁P₂`` -- only non-negative terms.
    """
    res_a, res_b, res_p, res_n = 0.0, 0.0, 1.0, 0
    base_a, base_b, base_p, base_n = 1.0, 0.0, q, 1
    while n:
        if n & 1:
            res_a, res_b = res_a + res_p * base_a, res_b + res_p * (base_b + res_n * base_a)
            res_p, res_n = res_p * base_p, res_n + base_n
        n >>= 1
        if n:
            base_a, base_b = base_a + base_p * base_a, base_b + base_p * (base_b + base_n * base_a)
            base_p, base_n = base_p * base_p, 2 * base_n
    return res_a, res_b


def _pow(L: float, n: int) -> float:
    try:
        return float(L) ** n
    except OverflowError:
        return math.inf


def _geom(L: float, t: int) -> tuple[float, float]:
    """``(G(L, t), log G(L, t))``; the value is exact at ``L = 1`` and ``inf`` on overflow."""
    L = _check_rate(L)
    t = _check_horizon(t, "t")
    if math.isinf(L):
        return (math.inf, math.inf) if t > 1 else (1.0, 0.0)
    if L <= 1.0:
        a, _ = _segment(L, t)
        return a, math.log(a)
    a, _ = _segment(1.0 / L, t)
    return _pow(L, t - 1) * a, (t - 1) * math.log(L) + math.log(a)


def _cumgeom(L: float, T: int) -> tuple[float, float]:
    """``(D(L, T), log D(L, T))``; exact ``T(T+1)/2`` at ``L = 1``, ``inf`` on overflow.

    For ``L ≤ 1``: ``D = T·A − B`` (``B ≤ T·A/2``, no cancellation); for ``L > 1``:
    ``D = L^{T−1} Σ_{j<T} (j+1) L^{−j}`` (only non-negative terms).
    """
    L = _check_rate(L)
    T = _check_horizon(T)
    if math.isinf(L):
        return (math.inf, math.inf) if T > 1 else (1.0, 0.0)
    if L <= 1.0:
        a, b = _segment(L, T)
        d = T * a - b
        return d, math.log(d)
    a, b = _segment(1.0 / L, T)
    return _pow(L, T - 1) * (a + b), (T - 1) * math.log(L) + math.log(a + b)


def geometric_sum(L: float, t: int) -> float:
    """``G(L, t) = Σ_{k=0}^{t-1} L^k = (1 − L^t)/(1 − L)`` (``= t`` at ``L = 1``; ``inf`` on overflow)."""
    return _geom(L, t)[0]


def log_geometric_sum(L: float, t: int) -> float:
    """``log G(L, t)`` (finite even where ``G`` overflows)."""
    return _geom(L, t)[1]


def cumulative_geometric_sum(L: float, T: int) -> float:
    """``D(L, T) = Σ_{t=1}^{T} G(L, t) = Σ_{k=0}^{T-1} (T−k) L^k`` (``T(T+1)/2`` at ``L = 1``)."""
    return _cumgeom(L, T)[0]


def log_cumulative_geometric_sum(L: float, T: int) -> float:
    """``log D(L, T)`` (finite even where ``D`` overflows)."""
    return _cumgeom(L, T)[1]


def _exp(x: float) -> float:
    try:
        return math.exp(x)
    except OverflowError:
        return math.inf


# ---------------------------------------------------------------------------------------------
# Bound records.
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BoundResult:
    """One cost bound ``B(ε) = B₀ + K ε`` (see the module table).

    Attributes:
        value: ``B(ε)`` at ``eps``.
        nominal: ``B₀`` (the unperturbed cost, or cost sum).
        slope: ``K`` (``inf`` if it exceeds the float range).
        log_slope: ``log K`` (``-inf`` for ``K = 0``; finite when ``slope`` overflows).
        eps: the perturbation budget, in ``threat_norm``.
        horizon: ``T`` for episodic bounds, ``None`` for one-step ones.
        lemma: ``"Lemma 2"`` or ``"Lemma 3"``.
        form: ``"paper"`` (as stated) or ``"sound"``.
        equation: the formula implemented.
        constants: the constants used, by name.
        norm: their norm.
        threat_norm: the perturbation's norm.
        obs_dim: observation dimension (for the radius conversion).
        radius_factor: ``r`` (radius of the ε-ball in ``norm`` per unit ε).
        certified: a sound form computed from valid upper bounds only.
    """

    value: float
    nominal: float
    slope: float
    log_slope: float
    eps: float
    horizon: int | None
    lemma: str
    form: str
    equation: str
    constants: Mapping[str, LipschitzResult] = field(repr=False)
    norm: str
    threat_norm: str
    obs_dim: int
    radius_factor: float
    certified: bool

    def at(self, eps: float) -> float:
        """``B(eps) = B₀ + K·eps``."""
        eps = check_eps(eps)
        if eps == 0.0 or self.slope == 0.0:
            return self.nominal
        if math.isfinite(self.slope):
            return self.nominal + self.slope * eps
        return self.nominal + _exp(self.log_slope + math.log(eps))

    def increase(self, eps: float | None = None) -> float:
        """``K·eps``: the guaranteed bound on the cost increase."""
        return self.at(self.eps if eps is None else eps) - self.nominal

    def holds(self, observed: float, *, rtol: float = 1e-9, atol: float = 1e-12) -> bool:
        """Whether an observed (perturbed) cost satisfies the bound at ``self.eps``."""
        return float(observed) <= self.value + rtol * abs(self.value) + atol

    def epsilon_for(self, increase: float) -> float:
        """``ε*(C)``; see :func:`epsilon_budget`."""
        return epsilon_budget(self, increase)

    def to_dict(self) -> dict[str, object]:
        """JSON-friendly summary with the constants and their norms."""
        return {
            "lemma": self.lemma,
            "form": self.form,
            "equation": self.equation,
            "value": self.value,
            "nominal": self.nominal,
            "slope": self.slope,
            "log_slope": self.log_slope,
            "eps": self.eps,
            "horizon": self.horizon,
            "norm": self.norm,
            "threat_norm": self.threat_norm,
            "radius_factor": self.radius_factor,
            "certified": self.certified,
            "constants": {
                k: {"value": c.value, "norm": c.norm, "kind": c.kind, "method": c.method, "status": c.status}
                for k, c in self.constants.items()
            },
        }


def check_eps(eps: float) -> float:
    """The perturbation budget ε as a float, checked finite and ≥ 0.

    Raises:
        ValueError: for a NaN, negative or infinite ε, saying what to pass instead.
    """
    e = float(eps)
    if math.isnan(e):
        raise ValueError("ε is NaN; pass the perturbation budget as a finite number ≥ 0.")
    if e < 0:
        raise ValueError(f"ε must be ≥ 0 (it is a norm bound on the perturbation), got {e}.")
    if math.isinf(e):
        raise ValueError("ε is infinite; pass a finite perturbation budget.")
    return e


def _check_nominal(b0: float, what: str) -> float:
    b = float(b0)
    if not math.isfinite(b):
        raise ValueError(f"the nominal {what} must be finite, got {b0}.")
    return b


def _constants(parts: Mapping[str, Const], norm: str | None) -> tuple[dict[str, LipschitzResult], str]:
    res: dict[str, LipschitzResult] = {}
    for k, v in parts.items():
        if isinstance(v, LipschitzResult):
            res[k] = v
        else:
            if norm is None:
                raise ValueError(f"{k} is a bare number; pass norm='l2' or 'linf' to say what it measures.")
            x = float(v)
            if math.isnan(x) or x < 0:
                raise ValueError(f"{k} must be a non-negative number, got {v}.")
            res[k] = LipschitzResult(value=x, norm=check_norm(norm), method="given", status="computed", kind="upper")
    norms = {r.norm for r in res.values()}
    if norm is not None:
        norms.add(check_norm(norm))
    if len(norms) != 1:
        raise ValueError(
            f"constants are in different norms {sorted(norms)}; convert them to one norm with "
            "certify.lipschitz.norms.convert_result (ℓ∞ → ℓ2 costs √n_out, ℓ2 → ℓ∞ costs √n_in)."
        )
    return res, norms.pop()


def _log(x: float) -> float:
    return -math.inf if x == 0.0 else (math.inf if math.isinf(x) else math.log(x))


Slope = tuple[float, float]  # (K, log K)


def _prod(*factors: Slope) -> Slope:
    """Product of non-negative factors given as (value, log value); 0 wins over inf."""
    if any(v == 0.0 for v, _ in factors):
        return 0.0, -math.inf
    k = 1.0
    for v, _ in factors:
        k *= v
    return k, math.fsum(lg for _, lg in factors)


def _sum(a: Slope, b: Slope) -> Slope:
    """Sum of two non-negative (value, log value) pairs."""
    if a[0] == 0.0:
        return b
    if b[0] == 0.0:
        return a
    m = max(a[1], b[1])
    lg = m if math.isinf(m) else m + math.log(math.exp(a[1] - m) + math.exp(b[1] - m))
    return a[0] + b[0], lg


def _val(x: float) -> Slope:
    return float(x), _log(float(x))


#: Relative outward margin on every slope K: the sums and products that form K take O(log T + #factors)
#: floating-point operations on non-negative numbers, each off by at most half an ulp (2^-53), so the computed K
#: can sit a few ulps *below* the exact one.  Scaling it up by 2^-40 (about 8000 ulps) makes the bound a bound.
SLOPE_ROUNDING_MARGIN = 2.0**-40


def _outward(slope: Slope) -> Slope:
    k, log_k = slope
    if k == 0.0 or math.isinf(k):
        return k, log_k + (SLOPE_ROUNDING_MARGIN if math.isfinite(log_k) else 0.0)
    return k * (1.0 + SLOPE_ROUNDING_MARGIN), log_k + SLOPE_ROUNDING_MARGIN


def _make(
    *,
    lemma: str,
    form: str,
    equation: str,
    nominal: float,
    slope: Slope,
    eps: float,
    horizon: int | None,
    consts: dict[str, LipschitzResult],
    norm: str,
    threat_norm: str,
    obs_dim: int,
    r: float,
) -> BoundResult:
    k, log_k = _outward(slope)
    if eps == 0.0 or k == 0.0:
        value = nominal
    elif math.isfinite(k):
        value = nominal + k * eps * (1.0 + SLOPE_ROUNDING_MARGIN)  # and round B₀ + Kε outward too
    else:
        value = nominal + _exp(log_k + math.log(eps))
    certified = form == "sound" and all(c.certified for c in consts.values())
    return BoundResult(
        value=value,
        nominal=nominal,
        slope=k,
        log_slope=log_k,
        eps=eps,
        horizon=horizon,
        lemma=lemma,
        form=form,
        equation=equation,
        constants=consts,
        norm=norm,
        threat_norm=threat_norm,
        obs_dim=obs_dim,
        radius_factor=r,
        certified=certified,
    )


def _prep(
    parts: Mapping[str, Const], eps: float, obs_dim: int, threat_norm: str, norm: str | None
) -> tuple[dict[str, LipschitzResult], str, float, float]:
    check_norm(threat_norm)
    e = check_eps(eps)
    if isinstance(obs_dim, bool) or int(obs_dim) != obs_dim or obs_dim < 1:
        raise ValueError(f"obs_dim must be a positive integer (the observation dimension), got {obs_dim!r}.")
    consts, nu = _constants(parts, norm)
    r = perturbation_radius(1.0, threat_norm=threat_norm, norm=nu, dim=int(obs_dim))
    return consts, nu, e, r


# ---------------------------------------------------------------------------------------------
# Lemma 2.
# ---------------------------------------------------------------------------------------------
def lemma2_paper(
    psi_nominal: float, L_psi: Const, eps: float, *, obs_dim: int, threat_norm: str = "linf", norm: str | None = None
) -> BoundResult:
    """Paper, Lemma 2 as stated: ``ψ(s+δ, π_E(s+δ)) ≤ ψ(s, π_E(s)) + L_ψ ε``.

    ``L_ψ`` is the constant w.r.t. the state alone; the proof drops the action change ("≈ 0"),
    so this is not a valid bound in general (use :func:`lemma2_sound`).

    Args:
        psi_nominal: ``ψ(s, π(s))``.
        L_psi: Lipschitz constant of ψ in the state (a result, or a float with ``norm``).
        eps: budget ``‖δ‖_threat ≤ ε``.
        obs_dim: observation dimension (radius conversion).
        threat_norm: the perturbation norm (``"linf"`` in the threat model).
        norm: the constants' norm if they are given as floats.
    """
    consts, nu, e, r = _prep({"L_psi": L_psi}, eps, obs_dim, threat_norm, norm)
    return _make(
        lemma="Lemma 2", form="paper", equation="psi(s+d, pi(s+d)) <= psi(s, pi(s)) + L_psi * r * eps",
        nominal=_check_nominal(psi_nominal, "cost"), slope=_prod(_val(r), _val(consts["L_psi"].value)), eps=e,
        horizon=None, consts=consts, norm=nu, threat_norm=threat_norm, obs_dim=int(obs_dim), r=r,
    )


def lemma2_sound(
    psi_nominal: float, L_h: Const, eps: float, *, obs_dim: int, threat_norm: str = "linf", norm: str | None = None
) -> BoundResult:
    """Sound Lemma 2 (docs/theory.md): ``ψ(s+δ, π(s+δ)) ≤ ψ(s, π(s)) + L_h ε``, ``L_h ≤ L_ψ,s + L_ψ,a L_π``.

    Args:
        psi_nominal: ``ψ(s, π(s))``.
        L_h: constant of ``h(s) = ψ(s, π(s))`` (e.g. from
            :func:`certify.lipschitz.composite.state_action_constant`).
        eps, obs_dim, threat_norm, norm: as in :func:`lemma2_paper`.
    """
    consts, nu, e, r = _prep({"L_h": L_h}, eps, obs_dim, threat_norm, norm)
    return _make(
        lemma="Lemma 2", form="sound", equation="psi(s+d, pi(s+d)) <= psi(s, pi(s)) + L_h * r * eps",
        nominal=_check_nominal(psi_nominal, "cost"), slope=_prod(_val(r), _val(consts["L_h"].value)), eps=e,
        horizon=None, consts=consts, norm=nu, threat_norm=threat_norm, obs_dim=int(obs_dim), r=r,
    )


def lemma2_sound_incurred(
    psi_nominal: float,
    L_psi_a: Const,
    L_pi: Const,
    eps: float,
    *,
    obs_dim: int,
    threat_norm: str = "linf",
    norm: str | None = None,
) -> BoundResult:
    """Sound Lemma 2 for the cost actually incurred at the true state (docs/theory.md):
    ``ψ(s, π(s+δ)) ≤ ψ(s, π(s)) + L_ψ,a L_π ε``.
    """
    consts, nu, e, r = _prep({"L_psi_a": L_psi_a, "L_pi": L_pi}, eps, obs_dim, threat_norm, norm)
    k = _prod(_val(r), _val(consts["L_psi_a"].value), _val(consts["L_pi"].value))
    return _make(
        lemma="Lemma 2", form="sound", equation="psi(s, pi(s+d)) <= psi(s, pi(s)) + L_psi_a * L_pi * r * eps",
        nominal=_check_nominal(psi_nominal, "cost"), slope=k, eps=e, horizon=None, consts=consts,
        norm=nu, threat_norm=threat_norm, obs_dim=int(obs_dim), r=r,
    )


# ---------------------------------------------------------------------------------------------
# Lemma 3.
# ---------------------------------------------------------------------------------------------
def lemma3_paper(
    nominal_sum: float,
    L_psi: Const,
    L_f: Const,
    eps: float,
    horizon: int,
    *,
    obs_dim: int,
    threat_norm: str = "linf",
    norm: str | None = None,
) -> BoundResult:
    """Paper, Lemma 3 as stated:
    ``Σ_{t=1}^T ψ(s_t+δ_t, π_E(s_t+δ_t)) ≤ Σ_{t=1}^T ψ(s_t, π_E(s_t)) + L_ψ ε (1 − L_f^T)/(1 − L_f)``
    (``= L_ψ ε T`` at ``L_f = 1``). Not valid in general: the proof keeps only the first step's
    perturbation (docs/theory.md); use :func:`lemma3_sound` and its variants.

    Args:
        nominal_sum: ``Σ_t ψ(s_t, π(s_t))`` on the unperturbed trajectory.
        L_psi: constant of ψ in the state.
        L_f: the paper's "dynamics under π_E" constant (take ``L_g`` of the closed loop).
        eps: budget.
        horizon: ``T ≥ 1``.
        obs_dim, threat_norm, norm: as in :func:`lemma2_paper`.
    """
    T = _check_horizon(horizon, "horizon")
    consts, nu, e, r = _prep({"L_psi": L_psi, "L_f": L_f}, eps, obs_dim, threat_norm, norm)
    k = _prod(_val(r), _val(consts["L_psi"].value), _geom(consts["L_f"].value, T))
    return _make(
        lemma="Lemma 3", form="paper", equation="sum <= nominal + L_psi * r * eps * (1 - L_f^T)/(1 - L_f)",
        nominal=_check_nominal(nominal_sum, "cost sum"), slope=k, eps=e, horizon=T, consts=consts,
        norm=nu, threat_norm=threat_norm, obs_dim=int(obs_dim), r=r,
    )


def lemma3_sound(
    nominal_sum: float,
    L_psi: Const,
    L_g: Const,
    L_o: Const,
    eps: float,
    horizon: int,
    *,
    obs_dim: int,
    threat_norm: str = "linf",
    norm: str | None = None,
) -> BoundResult:
    """Sound Lemma 3 for a state cost (docs/theory.md):
    ``Σ_{t=1}^T ψ(s̃_t) ≤ Σ_{t=1}^T ψ(s_t) + L_ψ L_o ε Σ_{t=1}^T Σ_{k<t} L_g^k``.

    Assumptions: same initial state ``s̃_0 = s_0``, deterministic dynamics, a fresh ``δ_t`` at every
    step ``t = 0..T−1``, costs counted at the states reached ``s_1..s_T``.

    Args:
        nominal_sum: ``Σ_{t=1}^T ψ(s_t)`` on the unperturbed trajectory.
        L_psi: constant of the (state) cost ψ.
        L_g: closed-loop constant (``≤ L_f,s + L_f,a L_π``).
        L_o: observation sensitivity (``≤ L_f,a L_π``).
        eps: budget.
        horizon: ``T ≥ 1``.
        obs_dim, threat_norm, norm: as in :func:`lemma2_paper`.
    """
    T = _check_horizon(horizon, "horizon")
    consts, nu, e, r = _prep({"L_psi": L_psi, "L_g": L_g, "L_o": L_o}, eps, obs_dim, threat_norm, norm)
    k = _prod(_val(r), _val(consts["L_psi"].value), _val(consts["L_o"].value), _cumgeom(consts["L_g"].value, T))
    return _make(
        lemma="Lemma 3", form="sound",
        equation="sum_{t=1..T} psi(s~_t) <= nominal + L_psi * L_o * r * eps * sum_{t=1..T} sum_{k<t} L_g^k",
        nominal=_check_nominal(nominal_sum, "cost sum"), slope=k, eps=e, horizon=T, consts=consts,
        norm=nu, threat_norm=threat_norm, obs_dim=int(obs_dim), r=r,
    )


def _d_shifted(L: float, T: int) -> Slope:
    """``D(L, T−1)`` with ``D(L, 0) = 0``, as (value, log value)."""
    return (0.0, -math.inf) if T == 1 else _cumgeom(L, T - 1)


def lemma3_sound_state_action(
    nominal_sum: float,
    L_h: Const,
    L_psi_a: Const,
    L_pi: Const,
    L_g: Const,
    L_o: Const,
    eps: float,
    horizon: int,
    *,
    obs_dim: int,
    threat_norm: str = "linf",
    norm: str | None = None,
) -> BoundResult:
    """Sound Lemma 3 for a state-action cost at the true state (docs/theory.md):
    ``Σ_{t=0}^{T−1} ψ(s̃_t, π(s̃_t+δ_t)) ≤ Σ_{t=0}^{T−1} ψ(s_t, π(s_t)) + ε [L_h L_o D(L_g, T−1) + T L_ψ,a L_π]``.

    Per step: ``ψ(s̃_t, π(s̃_t+δ_t)) − ψ(s_t, π(s_t)) ≤ L_ψ,a L_π ε + L_h e_t``,
    ``e_t ≤ L_o ε G(L_g, t)``. Same assumptions as :func:`lemma3_sound`.
    """
    T = _check_horizon(horizon, "horizon")
    parts = {"L_h": L_h, "L_psi_a": L_psi_a, "L_pi": L_pi, "L_g": L_g, "L_o": L_o}
    consts, nu, e, r = _prep(parts, eps, obs_dim, threat_norm, norm)
    v = {k: c.value for k, c in consts.items()}
    propagated = _prod(_val(v["L_h"]), _val(v["L_o"]), _d_shifted(v["L_g"], T))
    direct = _prod(_val(T), _val(v["L_psi_a"]), _val(v["L_pi"]))
    return _make(
        lemma="Lemma 3", form="sound",
        equation="sum_{t<T} psi(s~_t, pi(s~_t+d_t)) <= nominal + r*eps*(L_h*L_o*D(L_g,T-1) + T*L_psi_a*L_pi)",
        nominal=_check_nominal(nominal_sum, "cost sum"), slope=_prod(_val(r), _sum(propagated, direct)),
        eps=e, horizon=T, consts=consts, norm=nu, threat_norm=threat_norm, obs_dim=int(obs_dim), r=r,
    )


def lemma3_sound_observed(
    nominal_sum: float,
    L_h: Const,
    L_g: Const,
    L_o: Const,
    eps: float,
    horizon: int,
    *,
    obs_dim: int,
    threat_norm: str = "linf",
    norm: str | None = None,
) -> BoundResult:
    """Sound version of the paper's Lemma 3 with the paper's left-hand side (cost at the perturbed
    observation): ``Σ_{t=0}^{T−1} ψ(s̃_t+δ_t, π(s̃_t+δ_t)) ≤ Σ_{t=0}^{T−1} ψ(s_t, π(s_t))
    + L_h ε [L_o D(L_g, T−1) + T]`` (per step ``L_h (e_t + ε)``).
    """
    T = _check_horizon(horizon, "horizon")
    consts, nu, e, r = _prep({"L_h": L_h, "L_g": L_g, "L_o": L_o}, eps, obs_dim, threat_norm, norm)
    v = {k: c.value for k, c in consts.items()}
    inner = _sum(_prod(_val(v["L_o"]), _d_shifted(v["L_g"], T)), _val(T))
    return _make(
        lemma="Lemma 3", form="sound",
        equation="sum_{t<T} psi(s~_t+d_t, pi(s~_t+d_t)) <= nominal + L_h*r*eps*(L_o*D(L_g,T-1) + T)",
        nominal=_check_nominal(nominal_sum, "cost sum"), slope=_prod(_val(r), _val(v["L_h"]), inner), eps=e,
        horizon=T, consts=consts, norm=nu, threat_norm=threat_norm, obs_dim=int(obs_dim), r=r,
    )


# ---------------------------------------------------------------------------------------------
# Inversion.
# ---------------------------------------------------------------------------------------------
def epsilon_budget(bound: BoundResult, increase: float) -> float:
    """``ε*(C) = C / K``: the largest ε for which ``bound`` guarantees a rise of at most ``C``.

    Below ``ε*`` the bound keeps the cost under ``B₀ + C``; an attacker needs ``ε ≥ ε*`` to raise
    the *bound* by ``C`` (docs/theory.md, "Inversion"). ``B(ε*(C)) = B₀ + C`` and ``ε*`` increases with
    ``C``. Computed in logs, so huge slopes give tiny (possibly 0.0) budgets without overflow.

    Args:
        bound: any :class:`BoundResult`.
        increase: the target increase ``C > 0``.

    Returns:
        ``ε*`` (``inf`` when ``K = 0``: no perturbation can raise the bound).

    Raises:
        ValueError: if ``C`` is not a positive finite number.
    """
    c = float(increase)
    if math.isnan(c) or c <= 0 or math.isinf(c):
        raise ValueError(
            f"the target cost increase C must be a positive finite number, got {increase}; "
            "e.g. C = cost_limit − nominal cost."
        )
    if bound.slope == 0.0:
        return math.inf
    if math.isfinite(bound.slope):
        return c / bound.slope
    return _exp(math.log(c) - bound.log_slope)
