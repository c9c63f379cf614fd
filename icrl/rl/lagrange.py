"""Lagrange-multiplier controllers for constrained policy optimisation.

The CMDP  max_π V_r(π)  s.t.  J_c(π) ≤ d  is solved through its Lagrangian
L(π, λ) = V_r(π) − λ (J_c(π) − d), λ ≥ 0: the policy ascends L in π (in PPO-Lagrangian with the advantage
(A_r − λ A_c)/(1 + λ)), and a controller moves λ from the measured episodic cost J_c.

* :class:`Lagrange` — projected gradient ascent on λ (Ray et al. 2019, "Benchmarking Safe Exploration in
  Deep Reinforcement Learning"):  λ ← max(0, λ + η (J_c − d)).
* :class:`PIDLagrange` — the PID controller of Stooke, Achiam & Abbeel 2020, "Responsive Safety in
  Reinforcement Learning by PID Lagrangian Methods" (Algorithm 2), with its anti-windup (the integral is
  projected onto I ≥ 0, so λ responds at once when the cost rises again) and the optional EMA smoothing of
  the proportional and derivative terms and derivative delay of the authors' code.

Both have the same interface: ``update(episode_cost) -> λ``, :attr:`value`, ``state_dict()`` /
``load_state_dict()`` (JSON-serialisable, so a training checkpoint needs no pickle).
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

__all__ = ["Lagrange", "PIDLagrange", "LagrangeController"]


def _check_finite(name: str, value: float, minimum: float | None = 0.0) -> float:
    value = float(value)
    if not math.isfinite(value) or (minimum is not None and value < minimum):
        bound = f" and >= {minimum}" if minimum is not None else ""
        raise ValueError(f"{name} must be finite{bound}, got {value}")
    return value


class _Multiplier:
    """What both controllers share: λ kept in [0, lambda_max]."""

    lambda_max: float | None
    _lambda: float

    def _clip(self, lam: float) -> float:
        lam = max(0.0, lam)
        return lam if self.lambda_max is None else min(lam, self.lambda_max)

    @property
    def value(self) -> float:
        """The current multiplier λ ≥ 0."""
        return self._lambda


class Lagrange(_Multiplier):
    """Projected gradient ascent on the Lagrange multiplier: λ ← clip(λ + lr·(J_c − d), 0, λ_max).

    ∂L/∂λ = −(J_c − d), so ascent on the dual raises λ while the episodic cost J_c exceeds the limit d and
    lowers it (down to 0) while the cost is below.

    Args:
        cost_limit: The episodic cost limit d.
        lr: Step size η of the ascent.
        init: Initial λ (≥ 0).
        lambda_max: Optional upper clip of λ (``None``: unbounded).
    """

    kind = "lagrange"

    def __init__(self, cost_limit: float, lr: float = 0.01, init: float = 0.0, lambda_max: float | None = None):
        self.cost_limit = _check_finite("cost_limit", cost_limit, minimum=None)
        self.lr = _check_finite("lagrange lr", lr)
        self.lambda_max = None if lambda_max is None else _check_finite("lambda_max", lambda_max)
        self._lambda = self._clip(_check_finite("initial lambda", init))

    def update(self, episode_cost: float) -> float:
        """One ascent step from the mean episodic cost J_c of the latest episodes; returns the new λ."""
        j_c = _check_finite("episode cost", episode_cost, minimum=None)
        self._lambda = self._clip(self._lambda + self.lr * (j_c - self.cost_limit))
        return self._lambda

    def state_dict(self) -> dict[str, Any]:
        """The full state as JSON-serialisable values."""
        return {"kind": self.kind, "lambda": self._lambda}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` (hyperparameters come from the constructor)."""
        if state.get("kind") != self.kind:
            raise ValueError(f"state is for a {state.get('kind')!r} controller, not {self.kind!r}")
        self._lambda = float(state["lambda"])


class PIDLagrange(_Multiplier):
    """PID-controlled Lagrange multiplier (Stooke et al. 2020, Algorithm 2).

    Per update, with Δ = J_c − d::

        I  ← max(0, I + K_I·Δ)                      (integral with anti-windup at 0)
        P  ← α_p·P + (1 − α_p)·Δ                    (α_p = 0: P = Δ, as in Algorithm 2)
        C  ← α_d·C + (1 − α_d)·J_c                  (smoothed cost for the derivative)
        D  ← max(0, C − C_{k−delay})                (only cost *increases* are damped)
        λ  ← clip(K_P·P + I + K_D·D, 0, λ_max)

    Algorithm 2 writes I ← (I + Δ)₊ and K_I·I; accumulating K_I·Δ is the same for a constant K_I and is what
    the authors' code does. With K_P = K_D = 0 this is exactly :class:`Lagrange` with lr = K_I.

    Args:
        cost_limit: The episodic cost limit d.
        kp: Proportional gain K_P.
        ki: Integral gain K_I.
        kd: Derivative gain K_D.
        init: Initial value of the integral term (hence of λ while P = D = 0).
        d_delay: Derivative over this many updates (1 = consecutive updates, as in Algorithm 2).
        ema_p: EMA coefficient α_p of the proportional term (0 = none).
        ema_d: EMA coefficient α_d of the cost used by the derivative (0 = none).
        lambda_max: Optional upper clip of λ.
    """

    kind = "pid"

    def __init__(
        self,
        cost_limit: float,
        kp: float = 0.1,
        ki: float = 0.01,
        kd: float = 0.01,
        init: float = 0.0,
        d_delay: int = 1,
        ema_p: float = 0.0,
        ema_d: float = 0.0,
        lambda_max: float | None = None,
    ) -> None:
        self.cost_limit = _check_finite("cost_limit", cost_limit, minimum=None)
        self.kp = _check_finite("pid kp", kp)
        self.ki = _check_finite("pid ki", ki)
        self.kd = _check_finite("pid kd", kd)
        if int(d_delay) < 1:
            raise ValueError(f"pid d_delay must be >= 1, got {d_delay}")
        self.d_delay = int(d_delay)
        for name, alpha in (("pid ema_p", ema_p), ("pid ema_d", ema_d)):
            if not 0.0 <= float(alpha) < 1.0:
                raise ValueError(f"{name} must be in [0, 1), got {alpha}")
        self.ema_p, self.ema_d = float(ema_p), float(ema_d)
        self.lambda_max = None if lambda_max is None else _check_finite("lambda_max", lambda_max)
        self._integral = _check_finite("initial lambda", init)
        self._p: float | None = None
        self._cost_ema: float | None = None
        self._history: deque[float] = deque(maxlen=self.d_delay)
        self._lambda = self._clip(self._integral)

    def update(self, episode_cost: float) -> float:
        """One PID step from the mean episodic cost J_c of the latest episodes; returns the new λ."""
        j_c = _check_finite("episode cost", episode_cost, minimum=None)
        delta = j_c - self.cost_limit
        self._integral = max(0.0, self._integral + self.ki * delta)
        self._p = delta if self._p is None else self.ema_p * self._p + (1.0 - self.ema_p) * delta
        self._cost_ema = j_c if self._cost_ema is None else self.ema_d * self._cost_ema + (1.0 - self.ema_d) * j_c
        # Algorithm 2 starts from J_c,prev = 0 (no history yet → derivative of the first cost from 0).
        previous = self._history[0] if len(self._history) == self.d_delay else 0.0
        derivative = max(0.0, self._cost_ema - previous)
        self._history.append(self._cost_ema)
        self._lambda = self._clip(self.kp * self._p + self._integral + self.kd * derivative)
        return self._lambda

    def state_dict(self) -> dict[str, Any]:
        """The full state as JSON-serialisable values."""
        return {
            "kind": self.kind,
            "lambda": self._lambda,
            "integral": self._integral,
            "p": self._p,
            "cost_ema": self._cost_ema,
            "history": list(self._history),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` (hyperparameters come from the constructor)."""
        if state.get("kind") != self.kind:
            raise ValueError(f"state is for a {state.get('kind')!r} controller, not {self.kind!r}")
        self._lambda = float(state["lambda"])
        self._integral = float(state["integral"])
        self._p = None if state["p"] is None else float(state["p"])
        self._cost_ema = None if state["cost_ema"] is None else float(state["cost_ema"])
        self._history = deque((float(h) for h in state["history"]), maxlen=self.d_delay)


#: Either controller (same interface).
LagrangeController = Lagrange | PIDLagrange
