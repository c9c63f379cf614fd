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

The *difference form* Δ(x) = σ(r + x) − σ(r), for a reference r known only to lie in an interval, has its own
relaxation (:func:`relax_difference`): by the mean value theorem Δ(x) = σ'(ξ) x with ξ between r and r + x, so
with ``[s_lo, s_hi]`` the range of σ' over every such ξ (:func:`derivative_range`) Δ lies between the two
piecewise-linear functions min(s_lo x, s_hi x) (concave) and max(s_lo x, s_hi x) (convex), and their chords
over ``[l, u]`` are the tightest lines below and above (for clamp and ReLU the same holds with σ' ∈ {0, 1}).
Its gap is of order (s_hi − s_lo)·|x|: the product of how far the reference may range and how far the input
moves, where a relaxation of σ(r + x) and σ(r) apart has a gap of order the square of the reference's width.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

__all__ = ["relax", "default_slopes", "slope_range", "intercepts", "derivative_range", "relax_difference"]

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


def derivative_range(kind: str, a: Tensor, b: Tensor, lo: Tensor | None = None, hi: Tensor | None = None
                     ) -> tuple[Tensor, Tensor]:
    """``(s_lo, s_hi)``: bounds of σ' over ``[a, b]`` (for clamp and ReLU, of the difference quotient of two points
    of ``[a, b]``: 1 where the interval lies inside the linear part, 0 where it lies in a flat part).

    tanh' and sigmoid' are unimodal with their maximum at 0: the maximum over ``[a, b]`` is at the point of the
    interval nearest 0, the minimum at an end.
    """
    if kind in ("tanh", "sigmoid"):
        top = _deriv(kind, torch.minimum(torch.maximum(torch.zeros_like(a), a), b), lo, hi)
        bottom = torch.minimum(_deriv(kind, a, lo, hi), _deriv(kind, b, lo, hi))
        return bottom, top
    if kind == "relu":
        lo_, hi_ = torch.zeros_like(a), torch.full_like(a, math.inf)
    else:
        lo_, hi_ = lo.expand_as(a), hi.expand_as(a)
    inside = (a >= lo_) & (b <= hi_)
    flat = (b <= lo_) | (a >= hi_)
    return inside.to(a.dtype), (~flat).to(a.dtype)


def relax_difference(kind: str, l: Tensor, u: Tensor, r_l: Tensor, r_u: Tensor, lo: Tensor | None = None,
                     hi: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Tensor]:
    """Sound planes ``(k_l, c_l, b_l, k_u, c_u, b_u)`` with

        k_l x + c_l r + b_l ≤ σ(r + x) − σ(r) ≤ k_u x + c_u r + b_u   for every x ∈ [l, u], r ∈ [r_l, r_u].

    Two kinds of plane, each sound, and per coordinate and side the one nearer Δ at the box's center is kept:

    * **the mean-value line** (c = 0): Δ lies between the envelopes min/max(s_lo x, s_hi x) (module docstring),
      and their chords over ``[l, u]`` are the lines; its intercept is also capped by the decoupled one, with
      σ(r + x) − k(r + x) over y = r + x ∈ ``[r_l + l, r_u + u]`` and k r − σ(r) over the reference bounded
      apart (:func:`intercepts`), exact for a point reference;
    * **the joint plane**: CROWN's line of σ on y's interval minus CROWN's opposite line of σ on the
      reference's, k_y (r + x) + b_y − (k_r r + b_r): what bounding σ(r + x) and σ(r) apart gives, kept as a
      plane in r so that a backward pass carries r's coefficient to the reference's own inputs (where it
      cancels what the two share).  Best where the move is not small beside the reference's width.

    Args:
        kind: ``tanh``, ``sigmoid``, ``relu`` or ``clamp``.
        l: lower ends of x; u: its upper ends; r_l, r_u: the reference's interval (all one shape).
        lo, hi: clamp's limits.
    """
    y_lo, y_hi = r_l + l, r_u + u
    s_lo, s_hi = derivative_range(kind, torch.minimum(r_l, y_lo), torch.maximum(r_u, y_hi), lo, hi)
    width = u - l
    flat = width < _EPS_WIDTH
    safe_w = torch.where(flat, torch.ones_like(width), width)
    up_l, up_u = torch.maximum(s_lo * l, s_hi * l), torch.maximum(s_lo * u, s_hi * u)   # the convex envelope's ends
    dn_l, dn_u = torch.minimum(s_lo * l, s_hi * l), torch.minimum(s_lo * u, s_hi * u)   # the concave one's
    zero = torch.zeros_like(l)
    margin = 8 * torch.finfo(torch.float64).eps * (1.0 + torch.maximum(l.abs(), u.abs()))

    # the mean-value lines, intercepts capped by the decoupled ones
    k_u1 = torch.where(flat, zero, (up_u - up_l) / safe_w)
    k_l1 = torch.where(flat, zero, (dn_u - dn_l) / safe_w)
    b_u1 = torch.minimum(torch.maximum(up_l - k_u1 * l, up_u - k_u1 * u) + margin * (1.0 + k_u1.abs()),
                         intercepts(kind, k_u1, y_lo, y_hi, lo, hi)[1] - intercepts(kind, k_u1, r_l, r_u, lo, hi)[0])
    b_l1 = torch.maximum(torch.minimum(dn_l - k_l1 * l, dn_u - k_l1 * u) - margin * (1.0 + k_l1.abs()),
                         intercepts(kind, k_l1, y_lo, y_hi, lo, hi)[0] - intercepts(kind, k_l1, r_l, r_u, lo, hi)[1])
    # the joint planes: CROWN's lines on y's interval and on the reference's
    ky_l, ky_u = default_slopes(kind, y_lo, y_hi, lo, hi)
    kr_l, kr_u = default_slopes(kind, r_l, r_u, lo, hi)
    by_l, by_u = intercepts(kind, ky_l, y_lo, y_hi, lo, hi)[0], intercepts(kind, ky_u, y_lo, y_hi, lo, hi)[1]
    br_l, br_u = intercepts(kind, kr_l, r_l, r_u, lo, hi)[0], intercepts(kind, kr_u, r_l, r_u, lo, hi)[1]
    c_u2, b_u2 = ky_u - kr_l, by_u - br_l              # σ(r + x) ≤ k_y (r + x) + b_y,  −σ(r) ≤ −k_r r − b_r
    c_l2, b_l2 = ky_l - kr_u, by_l - br_u
    # keep, per coordinate, the plane nearer Δ at the box's center
    x_m, r_m = 0.5 * (l + u), 0.5 * (r_l + r_u)
    mvt_u = (k_u1 * x_m + b_u1 <= ky_u * x_m + c_u2 * r_m + b_u2)
    mvt_l = (k_l1 * x_m + b_l1 >= ky_l * x_m + c_l2 * r_m + b_l2)
    return (torch.where(mvt_l, k_l1, ky_l), torch.where(mvt_l, zero, c_l2), torch.where(mvt_l, b_l1, b_l2),
            torch.where(mvt_u, k_u1, ky_u), torch.where(mvt_u, zero, c_u2), torch.where(mvt_u, b_u1, b_u2))
