"""Linear relaxations of one elementwise activation on an interval: ``k_l x + b_l ≤ σ(x) ≤ k_u x + b_u``.

One rule makes every relaxation sound, whatever the slopes: for a slope ``k`` the intercepts are the exact
extremes of ``h(x) = σ(x) − k x`` over ``[l, u]``,

    b_l = min_{x ∈ [l, u]} σ(x) − k x,      b_u = max_{x ∈ [l, u]} σ(x) − k x,

which are attained at ``l``, ``u`` or a critical point of ``h``: where ``σ'(x) = k`` for the smooth ones
(tanh: ``x = ±atanh(√(1 − k))``; sigmoid: ``x = ±2 atanh(√(1 − 4k))``; both have a unimodal ``σ'``, so there
are at most two), or a kink for the piecewise-linear ones (ReLU at 0, clamp at ``lo`` and ``hi``).
Candidates outside ``[l, u]`` are clamped into it, which only repeats an endpoint.  So the slopes are free
parameters — the default choices below are CROWN's (Zhang et al. 2018), tangent/chord where σ is convex or
concave on the interval, and for tanh/sigmoid on an interval that straddles the inflection point two parallel
lines of slope ``min(σ'(l), σ'(u))`` (``docs/certificates.md`` has the measurement behind that choice); the
optimised slopes of α-CROWN (Xu et al. 2021) move them inside :func:`slope_range`.

A margin of a few ulps of the values involved is added to both intercepts, so float64 rounding cannot make a
line cross σ.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["relax", "default_slopes", "slope_range", "intercepts"]

_EPS_WIDTH = 1e-12


def _deriv(kind: str, x: Tensor, lo: Tensor | None, hi: Tensor | None) -> Tensor:
    if kind == "tanh":
        t = torch.tanh(x)
        return 1.0 - t * t
    if kind == "sigmoid":
        s = torch.sigmoid(x)
        return s * (1.0 - s)
    if kind == "relu":
        return (x > 0).to(x.dtype)
    return ((x > lo) & (x < hi)).to(x.dtype)


def _apply(kind: str, x: Tensor, lo: Tensor | None, hi: Tensor | None) -> Tensor:
    if kind == "tanh":
        return torch.tanh(x)
    if kind == "sigmoid":
        return torch.sigmoid(x)
    if kind == "relu":
        return torch.relu(x)
    return torch.maximum(torch.minimum(x, hi), lo)


def slope_range(kind: str) -> tuple[float, float]:
    """The slopes worth considering: ``[0, max σ']`` (σ is non-decreasing with σ' ≤ 1, or ≤ ¼ for the sigmoid)."""
    return (0.0, 0.25) if kind == "sigmoid" else (0.0, 1.0)


def _candidates(kind: str, k: Tensor, l: Tensor, u: Tensor, lo: Tensor | None, hi: Tensor | None) -> list[Tensor]:
    # The points are computed without gradient: by the envelope theorem d/dk min_x h = −x* at the minimiser, which
    # is what differentiating h at detached points gives (and sqrt/atanh at their ends would give NaN).
    k = k.detach()
    pts = [l, u]
    if kind in ("tanh", "sigmoid"):
        kmax = slope_range(kind)[1]
        inner = torch.clamp(k / kmax, 0.0, 1.0)
        q = torch.sqrt(torch.clamp(1.0 - inner, min=0.0))
        # atanh(1) = inf: a slope of 0 has its critical points at ±inf, which clamp to the endpoints
        q = torch.clamp(q, max=1.0 - 1e-16)
        xk = torch.atanh(q) * (2.0 if kind == "sigmoid" else 1.0)
        pts += [torch.minimum(torch.maximum(xk, l), u), torch.minimum(torch.maximum(-xk, l), u)]
    elif kind == "relu":
        zero = torch.zeros_like(l)
        pts.append(torch.minimum(torch.maximum(zero, l), u))
    else:
        pts += [torch.minimum(torch.maximum(lo.expand_as(l), l), u), torch.minimum(torch.maximum(hi.expand_as(l), l), u)]
    return pts


def intercepts(kind: str, k: Tensor, l: Tensor, u: Tensor, lo: Tensor | None = None,
               hi: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """The tightest sound intercepts ``(b_l, b_u)`` for slope ``k`` on ``[l, u]`` (see the module docstring)."""
    pts = _candidates(kind, k, l, u, lo, hi)
    vals = torch.stack([_apply(kind, x, lo, hi) - k * x for x in pts])
    b_l, b_u = vals.min(0).values, vals.max(0).values
    scale = 1.0 + torch.maximum(l.abs(), u.abs()) * k.abs() + 1.0
    margin = 8 * torch.finfo(torch.float64).eps * scale
    return b_l - margin, b_u + margin


def default_slopes(kind: str, l: Tensor, u: Tensor, lo: Tensor | None = None,
                   hi: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """CROWN's slopes ``(k_l, k_u)`` on ``[l, u]`` (see the module docstring)."""
    width = u - l
    mid = 0.5 * (l + u)
    flat = width < _EPS_WIDTH
    d_mid = _deriv(kind, mid, lo, hi)
    safe_w = torch.where(flat, torch.ones_like(width), width)
    chord = torch.where(flat, d_mid, (_apply(kind, u, lo, hi) - _apply(kind, l, lo, hi)) / safe_w)
    if kind in ("tanh", "sigmoid"):
        convex, concave = u <= 0, l >= 0  # σ is convex left of 0 and concave right of it
        par = torch.minimum(_deriv(kind, l, lo, hi), _deriv(kind, u, lo, hi))
        k_l = torch.where(convex, d_mid, torch.where(concave, chord, par))
        k_u = torch.where(convex, chord, torch.where(concave, d_mid, par))
    elif kind == "relu":
        adaptive = (u >= -l).to(l.dtype)
        k_l = torch.where(l >= 0, torch.ones_like(l), torch.where(u <= 0, torch.zeros_like(l), adaptive))
        k_u = chord
    else:
        lo_, hi_ = lo.expand_as(l), hi.expand_as(l)
        cross_lo, cross_hi = (l < lo_) & (u > lo_), (l < hi_) & (u > hi_)
        only_lo, only_hi = cross_lo & ~cross_hi, cross_hi & ~cross_lo
        k_l = torch.where(only_lo, ((u - lo_) >= (lo_ - l)).to(l.dtype), chord)
        k_u = torch.where(only_hi, ((hi_ - l) >= (u - hi_)).to(l.dtype), chord)
    return k_l, k_u


def relax(kind: str, l: Tensor, u: Tensor, lo: Tensor | None = None, hi: Tensor | None = None,
          k_l: Tensor | None = None, k_u: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Sound lines ``(k_l, b_l, k_u, b_u)`` with ``k_l x + b_l ≤ σ(x) ≤ k_u x + b_u`` for every ``x ∈ [l, u]``.

    Args:
        kind: ``tanh``, ``sigmoid``, ``relu`` or ``clamp``.
        l: lower ends, any shape; u: upper ends (``u ≥ l``), same shape.
        lo: clamp's lower limits (broadcast to ``l``); hi: its upper limits.
        k_l: slope of the lower line (default :func:`default_slopes`); k_u: of the upper line.

    Returns:
        The slopes and intercepts, each of ``l``'s shape.
    """
    if kind == "clamp" and (lo is None or hi is None):
        raise ValueError("clamp needs lo and hi")
    if k_l is None or k_u is None:
        d_l, d_u = default_slopes(kind, l, u, lo, hi)
        k_l = d_l if k_l is None else k_l
        k_u = d_u if k_u is None else k_u
    b_l, _ = intercepts(kind, k_l, l, u, lo, hi)
    _, b_u = intercepts(kind, k_u, l, u, lo, hi)
    return k_l, b_l, k_u, b_u
