"""Lipschitz estimation for torch MLPs: empirical lower bounds and verified upper bounds.

Modules (one concept each):

* :mod:`~certify.lipschitz.network` -- extraction of an ``nn.Sequential`` into float64 arrays,
  input blocks (partial constants), skips;
* :mod:`~certify.lipschitz.result` -- the :class:`LipschitzResult` record;
* :mod:`~certify.lipschitz.norms` -- operator norms and sound ℓ2 ↔ ℓ∞ conversions;
* :mod:`~certify.lipschitz.lower` -- Jacobian-norm lower bounds (data, gradient ascent);
* :mod:`~certify.lipschitz.product` -- product-of-norms upper bounds;
* :mod:`~certify.lipschitz.lipsdp` -- LipSDP-Neuron/-Layer in cvxpy, layer splitting;
* :mod:`~certify.lipschitz.verify` -- turning multipliers into a verified certificate;
* :mod:`~certify.lipschitz.fast` -- structured interior-point LipSDP solver (the fast path);
* :mod:`~certify.lipschitz.linf` -- ℓ∞-native bounds (GeoLIP) and conversions;
* :mod:`~certify.lipschitz.composite` -- closed-loop / composed-cost constants;
* :mod:`~certify.lipschitz.methods` -- the one table of upper-bound methods (``--upper-bound``);
* :mod:`~certify.lipschitz.estimate` -- the single entry point :func:`estimate`.
"""

from __future__ import annotations

from certify.lipschitz.composite import (
    SystemConstants,
    closed_loop_constant,
    composite_lower_bounds,
    observation_sensitivity,
    state_action_constant,
    system_constants,
)
from certify.lipschitz.estimate import DEFAULT_METHODS, METHODS, LipschitzReport, estimate
from certify.lipschitz.fast import fast_lipsdp
from certify.lipschitz.linf import geolip, linf_fast, linf_from_l2
from certify.lipschitz.lipsdp import lipsdp
from certify.lipschitz.lower import ascent_lower_bound, data_lower_bound
from certify.lipschitz.methods import DEFAULT_UPPER_BOUND, UPPER_BOUNDS, UpperBound, upper_bound
from certify.lipschitz.network import NetworkSpec, extract_network, residual_skip, to_torch
from certify.lipschitz.norms import convert_constant, convert_result, perturbation_radius
from certify.lipschitz.product import product_bound
from certify.lipschitz.result import LipschitzResult
from certify.lipschitz.verify import Certificate, certify_multipliers, check_certificate

__all__ = [
    "Certificate",
    "DEFAULT_METHODS",
    "DEFAULT_UPPER_BOUND",
    "LipschitzReport",
    "LipschitzResult",
    "METHODS",
    "NetworkSpec",
    "SystemConstants",
    "UPPER_BOUNDS",
    "UpperBound",
    "ascent_lower_bound",
    "certify_multipliers",
    "check_certificate",
    "closed_loop_constant",
    "composite_lower_bounds",
    "convert_constant",
    "convert_result",
    "data_lower_bound",
    "estimate",
    "extract_network",
    "fast_lipsdp",
    "geolip",
    "linf_fast",
    "linf_from_l2",
    "lipsdp",
    "observation_sensitivity",
    "perturbation_radius",
    "product_bound",
    "residual_skip",
    "state_action_constant",
    "system_constants",
    "to_torch",
    "upper_bound",
]
