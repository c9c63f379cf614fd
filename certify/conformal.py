"""Split conformal prediction of the learned dynamics' one-step error: the radius r of the disturbance w_t.

Paper: none (Vovk et al. 2005; Lei et al. 2018, split conformal).  The closed loop of
:mod:`certify.closed_loop` is ``s_{t+1} = f̂(s_t, a_t) + w_t``; for the real environment f the disturbance is
``w_t = f(s_t, a_t) − f̂(s_t, a_t)``.  Given held-out transitions ``(s, a, s')`` of the real environment that
f̂ was not fitted to, the nonconformity score of a transition is

* ``"linf"``:   ``‖s' − f̂(s, a)‖∞``, and the radius is the same ``q`` in every coordinate;
* ``"scaled"``: ``max_i |s'_i − f̂(s, a)_i| / scale_i``, with ``scale_i`` the mean absolute error of
  coordinate i on a separate *scale split* of the transitions, and the radius is ``r_i = q · scale_i``.
  State coordinates differ by orders of magnitude (a velocity and a joint angle), so one ℓ∞ radius is set by
  the loosest coordinate and is far too wide for the others; the scaled score keeps each coordinate's own
  size.

``q`` is the ⌈(n_cal + 1)(1 − α)⌉-th smallest of the n_cal calibration scores (:func:`conformal_quantile`).

Guarantee (exchangeability): if the calibration transitions and one further transition are exchangeable (for
instance i.i.d. draws of the same distribution), and the scale was computed on data disjoint from both, then
that further transition's error lies in the box ``|err_i| ≤ r_i`` for every i with probability ≥ 1 − α
(marginally, over the draw of calibration and test data).  Over T steps of an episode, by the union bound,
all T errors lie in the box with probability ≥ 1 − Tα — provided every one of the T transitions is, on its
own, exchangeable with the calibration data.  Transitions of one episode are dependent, so pooled
transitions of a few episodes are exchangeable only approximately; and states an attacker drives the system
to are *not* from the calibration distribution at all, which is why :mod:`certify.bridge` measures the
coverage on them instead of assuming it.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import torch
from torch import Tensor

from certify.closed_loop import ClosedLoop

__all__ = ["ConformalRadius", "SCORES", "conformal_quantile", "one_step_errors", "calibrate", "covered"]

#: The nonconformity scores :func:`calibrate` knows.
SCORES: tuple[str, ...] = ("linf", "scaled")


@dataclasses.dataclass(frozen=True, eq=False)
class ConformalRadius:
    """A per-coordinate radius of f̂'s one-step error with its coverage guarantee.

    Attributes:
        radius: r, shape ``(n,)``, float64 (``inf`` in every coordinate when the calibration set is too small
            for the requested α: see :func:`conformal_quantile`).
        alpha: the miscoverage α ∈ (0, 1) of one step.
        n_calibration: the number of calibration scores n_cal.
        score: ``"linf"`` or ``"scaled"``.
        quantile: q, the conformal quantile of the scores (``r = q · scale``).
        scale: the per-coordinate scale, shape ``(n,)`` (all ones for ``"linf"``).
        rank: k = ⌈(n_cal + 1)(1 − α)⌉, the rank of q among the sorted scores (may exceed n_cal: then q = inf).
        horizon: T, the number of steps the episode guarantee is stated for.
    """

    radius: Tensor
    alpha: float
    n_calibration: int
    score: str
    quantile: float
    scale: Tensor
    rank: int
    horizon: int = 1

    @property
    def finite(self) -> bool:
        """Whether the radius is finite (the calibration set was large enough for α)."""
        return bool(torch.isfinite(self.radius).all())

    @property
    def per_step_coverage(self) -> float:
        """1 − α: the probability that one exchangeable transition's error lies in the box."""
        return 1.0 - self.alpha

    @property
    def episode_coverage(self) -> float:
        """max(0, 1 − Tα): the union bound for all T steps of an episode lying in the box."""
        return max(0.0, 1.0 - self.horizon * self.alpha)

    def to_dict(self) -> dict[str, object]:
        """A JSON-serialisable summary (the radius in full and its max / median)."""
        r = self.radius.numpy()
        return {"score": self.score, "alpha": self.alpha, "n_calibration": self.n_calibration, "rank": self.rank,
                "quantile": self.quantile, "finite": self.finite, "radius": r.tolist(),
                "radius_max": float(np.max(r)), "radius_median": float(np.median(r)),
                "scale": self.scale.numpy().tolist(), "horizon": self.horizon,
                "per_step_coverage": self.per_step_coverage, "episode_coverage": self.episode_coverage}


def _check_alpha(alpha: float) -> float:
    try:
        a = float(alpha)
    except (TypeError, ValueError):
        raise ValueError(f"alpha must be a number in (0, 1), got {alpha!r}") from None
    if not (0.0 < a < 1.0):
        raise ValueError(f"alpha must be in (0, 1) (the miscoverage of one step, e.g. 0.05), got {alpha!r}")
    return a


def conformal_quantile(scores: np.ndarray | Tensor, alpha: float) -> tuple[float, int]:
    """The split-conformal quantile of calibration scores.

    With n scores sorted ascending, q is the k-th smallest for k = ⌈(n + 1)(1 − α)⌉.  If the scores and one
    further score are exchangeable, the further score is ≤ q with probability ≥ 1 − α (and < 1 − α + 1/(n+1)
    when the scores have no ties).

    Args:
        scores: the n ≥ 1 calibration scores, shape ``(n,)``; finite.
        alpha: the miscoverage, in (0, 1).

    Returns:
        ``(q, k)``. When k > n (fewer than (1 − α)/α scores), no finite q has the guarantee and ``q = inf``.

    Raises:
        ValueError: for α outside (0, 1), an empty or non-1-D score array, or a non-finite score.
    """
    a = _check_alpha(alpha)
    s = np.asarray(scores.detach().cpu().numpy() if isinstance(scores, Tensor) else scores, dtype=np.float64)
    if s.ndim != 1 or s.size == 0:
        raise ValueError(f"scores must be a non-empty 1-D array, got shape {s.shape}")
    if not np.isfinite(s).all():
        raise ValueError("scores contain NaN or inf; check the held-out transitions and the dynamics model")
    n = int(s.size)
    # ⌈(n+1)(1−α)⌉, guarded against float error pushing an exact integer up by one
    k = int(math.ceil((n + 1) * (1.0 - a) - 1e-9))
    k = max(k, 1)
    if k > n:
        return math.inf, k
    return float(np.partition(s, k - 1)[k - 1]), k


def one_step_errors(loop: ClosedLoop, states: np.ndarray | Tensor, actions: np.ndarray | Tensor,
                    next_states: np.ndarray | Tensor) -> Tensor:
    """s' − f̂(s, a) per transition, shape ``(N, n)``, in float64 (the f̂ of the loop the certificate uses).

    Raises:
        ValueError: if the shapes disagree with each other or with the loop.
    """
    s = torch.as_tensor(np.asarray(states) if not isinstance(states, Tensor) else states, dtype=torch.float64)
    a = torch.as_tensor(np.asarray(actions) if not isinstance(actions, Tensor) else actions, dtype=torch.float64)
    s2 = torch.as_tensor(np.asarray(next_states) if not isinstance(next_states, Tensor) else next_states,
                         dtype=torch.float64)
    n, m = loop.state_dim, loop.action_dim
    if s.ndim != 2 or s.shape[1] != n or s2.shape != s.shape:
        raise ValueError(f"states and next_states must both have shape (N, {n}), got {tuple(s.shape)} and "
                         f"{tuple(s2.shape)}")
    if a.ndim != 2 or a.shape != (s.shape[0], m):
        raise ValueError(f"actions must have shape ({s.shape[0]}, {m}), got {tuple(a.shape)}")
    with torch.no_grad():
        return s2 - loop.step(s, a)


def covered(errors: Tensor, radius: ConformalRadius | Tensor) -> Tensor:
    """Whether each error row lies in the box: ``|err_i| ≤ r_i`` for every i, shape ``(N,)`` (bool)."""
    r = radius.radius if isinstance(radius, ConformalRadius) else torch.as_tensor(radius, dtype=torch.float64)
    return (errors.abs() <= r).all(dim=-1)


def calibrate(errors: np.ndarray | Tensor, alpha: float, score: str = "scaled", horizon: int = 1,
              episode: np.ndarray | None = None, scale_fraction: float = 0.5, seed: int = 0) -> ConformalRadius:
    """The conformal radius of held-out one-step errors (see the module docstring for the guarantee).

    The errors must come from transitions f̂ was **not** fitted to (neither its training nor its
    early-stopping episodes), of the distribution the guarantee is wanted for (the victim's own clean
    episodes: the scores and the future transition must be exchangeable).

    Args:
        errors: s' − f̂(s, a) per transition, ``(N, n)`` (:func:`one_step_errors`).
        alpha: the miscoverage of one step, in (0, 1).
        score: ``"scaled"`` (per-coordinate scale from a separate split; radius ``q · scale_i``) or ``"linf"``
            (one radius ``q`` for every coordinate; all N transitions calibrate).
        horizon: T, for the union-bound episode guarantee 1 − Tα (≥ 1).
        episode: optional episode index per transition ``(N,)``: the scale split then takes whole episodes, so
            that it is independent of the calibration split when episodes are.
        scale_fraction: the share of transitions (or episodes) in the scale split, in (0, 1).
        seed: the seed of the split.

    Returns:
        The radius with its guarantee.  A calibration set too small for α (fewer than (1 − α)/α scores)
        gives an infinite radius (``finite`` is False) rather than an error.

    Raises:
        ValueError: for α outside (0, 1), an unknown score, a horizon < 1, a bad ``scale_fraction``, too few
            transitions to split, or non-finite errors.
    """
    a = _check_alpha(alpha)
    if score not in SCORES:
        raise ValueError(f"unknown score {score!r}; choose from {', '.join(SCORES)}")
    if int(horizon) < 1:
        raise ValueError(f"horizon must be >= 1, got {horizon}")
    err = torch.as_tensor(np.asarray(errors) if not isinstance(errors, Tensor) else errors, dtype=torch.float64)
    if err.ndim != 2 or err.shape[0] < 1:
        raise ValueError(f"errors must have shape (N, n) with N >= 1, got {tuple(err.shape)}")
    if not bool(torch.isfinite(err).all()):
        raise ValueError("errors contain NaN or inf; check the held-out transitions and the dynamics model")
    N, n = err.shape
    abs_err = err.abs()
    if score == "linf":
        scale = torch.ones(n, dtype=torch.float64)
        cal = abs_err
    else:
        if not (0.0 < float(scale_fraction) < 1.0):
            raise ValueError(f"scale_fraction must be in (0, 1), got {scale_fraction}")
        rng = np.random.default_rng(int(seed))
        if episode is not None:
            ep = np.asarray(episode)
            if ep.shape != (N,):
                raise ValueError(f"episode must have shape ({N},), got {ep.shape}")
            ids = rng.permutation(np.unique(ep))
            if len(ids) < 2:
                raise ValueError("the scaled score splits by episode and needs at least 2 episodes; pass more "
                                 "held-out episodes, or episode=None, or score='linf'")
            k = min(max(1, int(round(scale_fraction * len(ids)))), len(ids) - 1)
            in_scale = np.isin(ep, ids[:k])
        else:
            if N < 2:
                raise ValueError("the scaled score needs at least 2 transitions (a scale and a calibration "
                                 "split); pass more, or score='linf'")
            order = rng.permutation(N)
            k = min(max(1, int(round(scale_fraction * N))), N - 1)
            in_scale = np.zeros(N, dtype=bool)
            in_scale[order[:k]] = True
        mask = torch.as_tensor(in_scale)
        mae = abs_err[mask].mean(0)
        # a coordinate f̂ predicts exactly on the scale split (a constant one) must not divide by 0
        floor = max(1e-12, 1e-6 * float(mae.max()))
        scale = mae.clamp(min=floor)
        cal = abs_err[~mask] / scale
    scores = cal.max(dim=1).values
    q, rank = conformal_quantile(scores, a)
    radius = torch.full((n,), math.inf, dtype=torch.float64) if math.isinf(q) else q * scale
    return ConformalRadius(radius=radius, alpha=a, n_calibration=int(scores.shape[0]), score=score, quantile=q,
                           scale=scale, rank=rank, horizon=int(horizon))
