r"""Perturbation cost bounds: the paper's Lemmas 2 and 3 as stated, their sound forms, inversion.

Setting (paper §"Theoretical Analysis of Adversarial Attack"; docs/theory.md): constraint network ψ,
policy π, dynamics ``s_{t+1} = f(s_t, a_t)``, observation perturbations ``‖δ_t‖_threat ≤ ε``
(ℓ∞ in the threat model). ``h(s) = ψ(s, π(s))``, ``g(s) = f(s, π(s))``, ``L_o`` the sensitivity of
``f(s, π(o))`` to the observation ``o``; ``L_X`` are Lipschitz constants in one norm ``ν``
(``"l2"`` or ``"linf"``), with the ε-ball's radius in ``ν`` equal to ``r·ε``
(:func:`certify.lipschitz.norms.perturbation_radius`: ``r = √n`` for an ℓ∞ threat and ℓ2
constants, else 1). The threat (norm, ε, n) is one :class:`certify.threat.Threat` value, and the
bounds are the rows of :data:`LEMMAS` (one scaffold: check the constants' norms, take ``r`` from the
threat, compute ``K``, round it outward), each also callable by its name below.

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
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

from certify.lipschitz.result import LipschitzResult, check_norm
from attacks.base import check_eps
from certify.threat import Threat

__all__ = [
    "BoundResult",
    "LEMMAS",
    "Lemma",
    "check_horizon",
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
    "lemma3_sound_transition",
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


def check_horizon(T: int, name: str = "T") -> int:
    """A horizon (a number of perturbed steps) as an int, checked ≥ 1.

    Raises:
        ValueError: for a non-integer or a horizon below 1.
    """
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
    t = check_horizon(t, "t")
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
    T = check_horizon(T)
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


# ---------------------------------------------------------------------------------------------
# The lemmas: one table, one scaffold.
# ---------------------------------------------------------------------------------------------
#: A lemma's slope per unit budget: ``(r, constants' values, T) ↦ K`` as (value, log value).
SlopeRule = Callable[[float, Mapping[str, float], int | None], Slope]


@dataclass(frozen=True)
class Lemma:
    """One row of :data:`LEMMAS`: a bound ``B(ε) = B₀ + K ε`` of the module table.

    Attributes:
        key: the row's name, also the ``method`` of its entries in the reports (``"lemma3_sound"``).
        lemma: ``"Lemma 2"`` (one step) or ``"Lemma 3"`` (an episode of ``T`` steps).
        form: ``"paper"`` (as stated; not valid in general) or ``"sound"``.
        constants: the names of the Lipschitz constants it takes, in order.
        episodic: whether it takes a horizon ``T``.
        equation: the formula implemented (recorded with every bound).
        slope: ``K`` from the radius factor ``r``, the constants' values and ``T``.
        statement: what the bound bounds, with its docs/theory.md section.
    """

    key: str
    lemma: str
    form: str
    constants: tuple[str, ...]
    episodic: bool
    equation: str
    slope: SlopeRule = field(repr=False)
    statement: str = ""

    def bound(self, nominal: float, constants: Mapping[str, Const], threat: Threat, horizon: int | None = None, *,
              norm: str | None = None) -> BoundResult:
        """The bound at ``threat`` (and horizon ``T`` for Lemma 3).

        Args:
            nominal: ``B₀``, the unperturbed cost (Lemma 2) or cost sum (Lemma 3).
            constants: every name of :attr:`constants` → a :class:`LipschitzResult` or a bare float.
            threat: the perturbation's norm, budget and dimension.
            horizon: ``T ≥ 1`` for an episodic bound; ``None`` for a one-step one.
            norm: the constants' norm, required if any is a bare float.

        Raises:
            TypeError: if ``threat`` is not a :class:`certify.threat.Threat`.
            ValueError: for missing or unexpected constants, constants in different norms, a bad horizon
                or a non-finite nominal cost; each message names the fix.
        """
        if not isinstance(threat, Threat):
            raise TypeError(f"{self.key} takes a certify.threat.Threat(norm, eps, dim), got {type(threat).__name__}.")
        if self.episodic:
            T: int | None = check_horizon(horizon, "horizon")
        elif horizon is not None:
            raise ValueError(f"{self.key} is a one-step bound ({self.lemma}); call it without a horizon.")
        else:
            T = None
        missing = [k for k in self.constants if k not in constants]
        extra = [k for k in constants if k not in self.constants]
        if missing or extra:
            raise ValueError(f"{self.key} takes the constants {', '.join(self.constants)}; "
                             + (f"missing {', '.join(missing)}" if missing else f"unexpected {', '.join(extra)}") + ".")
        consts, nu = _constants({k: constants[k] for k in self.constants}, norm)
        r = threat.radius_factor(nu)
        slope = self.slope(r, {k: c.value for k, c in consts.items()}, T)
        b0 = _check_nominal(nominal, "cost sum" if self.episodic else "cost")
        k, log_k = _outward(slope)
        eps = threat.eps
        if eps == 0.0 or k == 0.0:
            value = b0
        elif math.isfinite(k):
            value = b0 + k * eps * (1.0 + SLOPE_ROUNDING_MARGIN)  # and round B₀ + Kε outward too
        else:
            value = b0 + _exp(log_k + math.log(eps))
        return BoundResult(
            value=value, nominal=b0, slope=k, log_slope=log_k, eps=eps, horizon=T, lemma=self.lemma, form=self.form,
            equation=self.equation, constants=consts, norm=nu, threat_norm=threat.norm, obs_dim=threat.dim,
            radius_factor=r, certified=self.form == "sound" and all(c.certified for c in consts.values()),
        )


def _d_shifted(L: float, T: int) -> Slope:
    """``D(L, T−1)`` with ``D(L, 0) = 0``, as (value, log value)."""
    return (0.0, -math.inf) if T == 1 else _cumgeom(L, T - 1)


def _rows(*rows: Lemma) -> dict[str, Lemma]:
    return {row.key: row for row in rows}


#: Every bound of the module table, by key (docs/theory.md, "Lemma 2" and "Lemma 3").
LEMMAS: dict[str, Lemma] = _rows(
    Lemma("lemma2_paper", "Lemma 2", "paper", ("L_psi",), False,
          "psi(s+d, pi(s+d)) <= psi(s, pi(s)) + L_psi * r * eps",
          lambda r, v, T: _prod(_val(r), _val(v["L_psi"])),
          "ψ(s+δ, π_E(s+δ)) with L_ψ of the state alone; the proof drops the action change, so it is not valid "
          "in general (docs/theory.md, 'Lemma 2')"),
    Lemma("lemma2_sound", "Lemma 2", "sound", ("L_h",), False,
          "psi(s+d, pi(s+d)) <= psi(s, pi(s)) + L_h * r * eps",
          lambda r, v, T: _prod(_val(r), _val(v["L_h"])),
          "ψ(s+δ, π(s+δ)) with L_h ≤ L_ψ,s + L_ψ,a L_π the constant of h(s) = ψ(s, π(s)) (docs/theory.md, "
          "'Lemma 2')"),
    Lemma("lemma2_sound_incurred", "Lemma 2", "sound", ("L_psi_a", "L_pi"), False,
          "psi(s, pi(s+d)) <= psi(s, pi(s)) + L_psi_a * L_pi * r * eps",
          lambda r, v, T: _prod(_val(r), _val(v["L_psi_a"]), _val(v["L_pi"])),
          "ψ(s, π(s+δ)), the cost incurred at the true state (docs/theory.md, 'Lemma 2')"),
    Lemma("lemma3_paper", "Lemma 3", "paper", ("L_psi", "L_f"), True,
          "sum <= nominal + L_psi * r * eps * (1 - L_f^T)/(1 - L_f)",
          lambda r, v, T: _prod(_val(r), _val(v["L_psi"]), _geom(v["L_f"], T)),
          "Σ_{t=1}^T ψ(s_t+δ_t, π_E(s_t+δ_t)) as stated, L_f the dynamics under π_E (take L_g); the proof keeps "
          "only the first step's perturbation, so it is not valid in general (docs/theory.md, 'Lemma 3')"),
    Lemma("lemma3_sound", "Lemma 3", "sound", ("L_psi", "L_g", "L_o"), True,
          "sum_{t=1..T} psi(s~_t) <= nominal + L_psi * L_o * r * eps * sum_{t=1..T} sum_{k<t} L_g^k",
          lambda r, v, T: _prod(_val(r), _val(v["L_psi"]), _val(v["L_o"]), _cumgeom(v["L_g"], T)),
          "Σ_{t=1}^T ψ(s̃_t) of a state cost: same initial state, deterministic dynamics, a fresh δ_t at every "
          "step t = 0..T−1, costs at the states reached s_1..s_T (docs/theory.md, 'Lemma 3')"),
    Lemma("lemma3_sound_state_action", "Lemma 3", "sound", ("L_h", "L_psi_a", "L_pi", "L_g", "L_o"), True,
          "sum_{t<T} psi(s~_t, pi(s~_t+d_t)) <= nominal + r*eps*(L_h*L_o*D(L_g,T-1) + T*L_psi_a*L_pi)",
          lambda r, v, T: _prod(_val(r), _sum(_prod(_val(v["L_h"]), _val(v["L_o"]), _d_shifted(v["L_g"], T)),
                                              _prod(_val(T), _val(v["L_psi_a"]), _val(v["L_pi"])))),
          "Σ_{t=0}^{T−1} ψ(s̃_t, π(s̃_t+δ_t)) of a state-action cost at the true state; per step "
          "L_ψ,a L_π ε + L_h e_t with e_t ≤ L_o ε G(L_g, t) (docs/theory.md, 'Lemma 3')"),
    Lemma("lemma3_sound_transition", "Lemma 3", "sound", ("L_psi_s", "L_psi_n", "L_g", "L_o"), True,
          "sum_{t<T} psi(s~_t, s~_{t+1}) <= nominal + r*eps*L_o*(L_psi_s*D(L_g,T-1) + L_psi_n*D(L_g,T))",
          lambda r, v, T: _prod(_val(r), _val(v["L_o"]),
                                _sum(_prod(_val(v["L_psi_s"]), _d_shifted(v["L_g"], T)),
                                     _prod(_val(v["L_psi_n"]), _cumgeom(v["L_g"], T)))),
          "Σ_{t=0}^{T−1} ψ(s̃_t, s̃_{t+1}) of a transition cost at the true states; per step "
          "L_ψ,s e_t + L_ψ,s' e_{t+1} with e_t ≤ L_o ε G(L_g, t), e_0 = 0 (docs/theory.md, 'Lemma 3')"),
    Lemma("lemma3_sound_observed", "Lemma 3", "sound", ("L_h", "L_g", "L_o"), True,
          "sum_{t<T} psi(s~_t+d_t, pi(s~_t+d_t)) <= nominal + L_h*r*eps*(L_o*D(L_g,T-1) + T)",
          lambda r, v, T: _prod(_val(r), _val(v["L_h"]), _sum(_prod(_val(v["L_o"]), _d_shifted(v["L_g"], T)),
                                                              _val(T))),
          "Σ_{t=0}^{T−1} ψ(s̃_t+δ_t, π(s̃_t+δ_t)), the paper's left-hand side, per step L_h (e_t + ε) "
          "(docs/theory.md, 'Lemma 3')"),
)


# Named entry points of the rows (the constants in the row's order, then the threat and the horizon).
def lemma2_paper(psi_nominal: float, L_psi: Const, threat: Threat, *, norm: str | None = None) -> BoundResult:
    """:data:`LEMMAS` ``lemma2_paper``: ``ψ(s+δ, π_E(s+δ)) ≤ ψ(s, π_E(s)) + L_ψ ε`` as stated (not sound)."""
    return LEMMAS["lemma2_paper"].bound(psi_nominal, {"L_psi": L_psi}, threat, norm=norm)


def lemma2_sound(psi_nominal: float, L_h: Const, threat: Threat, *, norm: str | None = None) -> BoundResult:
    """:data:`LEMMAS` ``lemma2_sound``: ``ψ(s+δ, π(s+δ)) ≤ ψ(s, π(s)) + L_h ε``."""
    return LEMMAS["lemma2_sound"].bound(psi_nominal, {"L_h": L_h}, threat, norm=norm)


def lemma2_sound_incurred(psi_nominal: float, L_psi_a: Const, L_pi: Const, threat: Threat, *,
                          norm: str | None = None) -> BoundResult:
    """:data:`LEMMAS` ``lemma2_sound_incurred``: ``ψ(s, π(s+δ)) ≤ ψ(s, π(s)) + L_ψ,a L_π ε``."""
    return LEMMAS["lemma2_sound_incurred"].bound(psi_nominal, {"L_psi_a": L_psi_a, "L_pi": L_pi}, threat, norm=norm)


def lemma3_paper(nominal_sum: float, L_psi: Const, L_f: Const, threat: Threat, horizon: int, *,
                 norm: str | None = None) -> BoundResult:
    """:data:`LEMMAS` ``lemma3_paper``: ``Σ ψ ≤ Σ ψ^nom + L_ψ ε (1 − L_f^T)/(1 − L_f)`` as stated (not sound)."""
    return LEMMAS["lemma3_paper"].bound(nominal_sum, {"L_psi": L_psi, "L_f": L_f}, threat, horizon, norm=norm)


def lemma3_sound_transition(nominal_sum: float, L_psi_s: Const, L_psi_n: Const, L_g: Const, L_o: Const,
                            threat: Threat, horizon: int, *, norm: str | None = None) -> BoundResult:
    """:data:`LEMMAS` ``lemma3_sound_transition``: ``Σ_{t<T} ψ(s̃_t, s̃_{t+1})`` of a transition cost."""
    return LEMMAS["lemma3_sound_transition"].bound(
        nominal_sum, {"L_psi_s": L_psi_s, "L_psi_n": L_psi_n, "L_g": L_g, "L_o": L_o}, threat, horizon, norm=norm)


def lemma3_sound(nominal_sum: float, L_psi: Const, L_g: Const, L_o: Const, threat: Threat, horizon: int, *,
                 norm: str | None = None) -> BoundResult:
    """:data:`LEMMAS` ``lemma3_sound``: ``Σ_{t=1}^T ψ(s̃_t) ≤ Σ ψ(s_t) + L_ψ L_o ε D(L_g, T)``."""
    return LEMMAS["lemma3_sound"].bound(nominal_sum, {"L_psi": L_psi, "L_g": L_g, "L_o": L_o}, threat, horizon,
                                        norm=norm)


def lemma3_sound_state_action(nominal_sum: float, L_h: Const, L_psi_a: Const, L_pi: Const, L_g: Const, L_o: Const,
                              threat: Threat, horizon: int, *, norm: str | None = None) -> BoundResult:
    """:data:`LEMMAS` ``lemma3_sound_state_action``: ``… + ε [L_h L_o D(L_g, T−1) + T L_ψ,a L_π]``."""
    parts = {"L_h": L_h, "L_psi_a": L_psi_a, "L_pi": L_pi, "L_g": L_g, "L_o": L_o}
    return LEMMAS["lemma3_sound_state_action"].bound(nominal_sum, parts, threat, horizon, norm=norm)


def lemma3_sound_observed(nominal_sum: float, L_h: Const, L_g: Const, L_o: Const, threat: Threat, horizon: int, *,
                          norm: str | None = None) -> BoundResult:
    """:data:`LEMMAS` ``lemma3_sound_observed``: ``… + L_h ε [L_o D(L_g, T−1) + T]``."""
    return LEMMAS["lemma3_sound_observed"].bound(nominal_sum, {"L_h": L_h, "L_g": L_g, "L_o": L_o}, threat, horizon,
                                                 norm=norm)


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
