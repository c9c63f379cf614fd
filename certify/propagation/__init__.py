"""Linear bound propagation (IBP, backward CROWN, optimised slopes) for the project's networks and closed loops.

One module per concept:

* :mod:`certify.propagation.graph` — the computational graph a bound is computed on (inputs in ℓ∞ boxes,
  affine maps, sums, elementwise activations and their difference forms), and its exact forward evaluation;
* :mod:`certify.propagation.relax` — the linear relaxation of one activation on an interval, and the planes of
  its difference form σ(r + x) − σ(r);
* :mod:`certify.propagation.crown` — interval bound propagation and backward CROWN, with optimised slopes;
* :mod:`certify.propagation.loop` — the unrolled closed loop of :mod:`certify.closed_loop` as such a graph;
* :mod:`certify.propagation.branch` — branch and bound on that loop's δ-box (input splitting, each sub-box's
  intervals reused by its children);
* :mod:`certify.propagation.difference` — a graph beside its difference graph: how far every node moves when
  some inputs move.

Written for this project (``docs/certificates.md`` says why no existing library is used).
"""

from certify.propagation.crown import Bounds, crown_bounds, ibp_bounds, upper_bound
from certify.propagation.graph import Graph

__all__ = ["Graph", "Bounds", "ibp_bounds", "crown_bounds", "upper_bound"]
