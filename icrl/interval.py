"""Differentiable interval bounds of an MLP over ℓ∞ boxes (IBP, Gowal et al. 2018), for training f̂ to certify.

:func:`interval_bounds` pushes a batch of boxes ``[c − r, c + r]`` through an ``nn.Sequential`` of ``Linear``
and monotone activation layers (``Tanh``, ``ReLU``) and returns a sound ``(lower, upper)`` of the output for
every input in its box.  Every step is a torch expression of the layer weights, so the width ``upper − lower``
can be a training loss (its gradient flows to the weights and, if wanted, to the centres).

This is the training-time twin of :func:`certify.propagation.crown.ibp_bounds`, which does the same arithmetic
(centre/radius form for ``Linear``, end points for monotone activations) on the unrolled closed-loop graph of
:mod:`certify.propagation` — a DAG with sums, clamps and clips, in float64, built from the shipped models.  The
two are kept apart because the layering rule (``envs`` ← ``icrl`` ← ``attacks`` ← ``certify``) forbids
``icrl`` from importing ``certify``, and the graph's nodes are not ``nn.Module`` layers; both are covered by
their own soundness tests (sampled points inside the box stay inside the bounds).
"""

from __future__ import annotations

from torch import Tensor, nn

__all__ = ["interval_bounds", "interval_width"]

#: Activations that are monotone non-decreasing, so their interval image is the image of the end points.
_MONOTONE = (nn.Tanh, nn.ReLU, nn.Sigmoid, nn.Identity)


def interval_bounds(net: nn.Sequential, center: Tensor, radius: Tensor) -> tuple[Tensor, Tensor]:
    """A sound interval of ``net(x)`` over every ``x`` with ``|x − center| ≤ radius`` (elementwise).

    Args:
        net: ``Linear`` and monotone activation layers (``Tanh``, ``ReLU``, ``Sigmoid``, ``Identity``).
        center: box centres ``(B, d_in)``.
        radius: box half-widths, ``(B, d_in)`` or broadcastable to it, all ≥ 0.

    Returns:
        ``(lower, upper)``, each ``(B, d_out)``, differentiable w.r.t. the weights (and ``center``/``radius``).

    Raises:
        TypeError: a layer that is neither ``Linear`` nor a monotone activation.
        ValueError: a negative radius.
    """
    if bool((radius < 0).any()):
        raise ValueError("interval_bounds: every box radius must be >= 0")
    mid, rad = center, radius.expand_as(center)
    lo = up = None
    for layer in net:
        if isinstance(layer, nn.Linear):
            if lo is not None:  # back to centre/radius form after an activation
                mid, rad = 0.5 * (up + lo), 0.5 * (up - lo)
            mid = nn.functional.linear(mid, layer.weight, layer.bias)
            rad = nn.functional.linear(rad, layer.weight.abs())
            lo = up = None
        elif isinstance(layer, _MONOTONE):
            if lo is None:
                lo, up = mid - rad, mid + rad
            lo, up = layer(lo), layer(up)
        else:
            raise TypeError(f"interval_bounds: no interval rule for layer {type(layer).__name__}; "
                            "use Linear and Tanh/ReLU/Sigmoid layers")
    if lo is None:
        lo, up = mid - rad, mid + rad
    return lo, up


def interval_width(net: nn.Sequential, center: Tensor, radius: Tensor) -> Tensor:
    """``upper − lower`` of :func:`interval_bounds`, ``(B, d_out)``."""
    lo, up = interval_bounds(net, center, radius)
    return up - lo
