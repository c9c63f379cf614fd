"""Every method of :func:`certify.lipschitz.estimate` on every network shape the API accepts.

Affine maps (no hidden layer), one-hidden-layer nets and deeper nets, tanh and ReLU, with and without a
sigmoid output, are drawn at random; each method in :data:`METHODS` that is defined for a norm is run,
and every lower bound must be at most every certified upper bound.  For an affine map ``x ↦ Wx + b``
the Jacobian is ``W`` everywhere, so the ℓ2 constant is exactly ``‖W‖₂`` and the ℓ∞ one exactly
``max_i ‖W_i‖₁``: lower and certified upper bounds must both equal it.
"""

from __future__ import annotations

import numpy as np
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from torch import nn

from certify.lipschitz import ascent_lower_bound, data_lower_bound, estimate
from certify.lipschitz.estimate import LOWER_METHODS
from certify.lipschitz.methods import upper_bound_names


def _methods(norm: str) -> tuple[str, ...]:
    """Every method defined for ``norm`` (the ℓ∞-only rows of the table are left out of ℓ2)."""
    return (*LOWER_METHODS, *upper_bound_names(norm))


def _net(seed: int, n_in: int, widths: list[int], n_out: int, act: str, sigmoid: bool) -> nn.Sequential:
    torch.manual_seed(seed)
    layers: list[nn.Module] = []
    prev = n_in
    for w in widths:
        layers += [nn.Linear(prev, w), nn.Tanh() if act == "tanh" else nn.ReLU()]
        prev = w
    layers.append(nn.Linear(prev, n_out))
    if sigmoid and n_out == 1:
        layers.append(nn.Sigmoid())
    return nn.Sequential(*layers).double()


@settings(max_examples=12, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 10_000),
    n_in=st.integers(1, 4),
    widths=st.sampled_from([[], [], [3], [5], [4, 3], [3, 3, 2]]),
    n_out=st.integers(1, 3),
    act=st.sampled_from(["tanh", "relu"]),
    sigmoid=st.booleans(),
    norm=st.sampled_from(["l2", "linf"]),
)
def test_every_method_runs_and_lower_le_upper(seed: int, n_in: int, widths: list[int], n_out: int, act: str,
                                              sigmoid: bool, norm: str) -> None:
    net = _net(seed, n_in, widths, n_out, act, sigmoid)
    data = np.random.default_rng(seed).normal(size=(16, n_in))
    rep = estimate(net, data=data, methods=_methods(norm), norm=norm, ascent_starts=6, ascent_steps=8, seed=seed)
    by_method = {r.method.split("-")[0]: r for r in rep.results}
    assert {"data", "ascent", "product"} <= set(by_method)
    lowers = [r.value for r in rep.results if r.kind == "lower"]
    uppers = [r.value for r in rep.results if r.kind == "upper" and r.certified]
    assert len(lowers) == 2 and uppers, rep.table()
    assert min(uppers) > 0 or max(lowers) == 0
    for lo in lowers:
        for up in uppers:
            assert lo <= up * (1 + 1e-7) + 1e-12, rep.table()
    assert rep.consistent()
    # the ascent starts from the best data point, so it is never below the data bound
    data_r = next(r for r in rep.results if r.method == "data")
    ascent_r = next(r for r in rep.results if r.method == "ascent")
    assert ascent_r.value >= data_r.value


@settings(max_examples=10, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), n_in=st.integers(1, 5), n_out=st.integers(1, 4))
def test_affine_net_every_method_gives_the_exact_constant(seed: int, n_in: int, n_out: int) -> None:
    net = _net(seed, n_in, [], n_out, "tanh", False)
    w = net[0].weight.detach().numpy()
    exact = {"l2": float(np.linalg.norm(w, 2)), "linf": float(np.abs(w).sum(1).max())}
    data = np.random.default_rng(seed).normal(size=(8, n_in))
    for norm in ("l2", "linf"):
        rep = estimate(net, data=data, methods=_methods(norm), norm=norm, ascent_starts=4, ascent_steps=5)
        for r in rep.results:
            if r.kind == "lower":
                assert abs(r.value - exact[norm]) <= 1e-9 * exact[norm], (norm, r.method, r.value, exact[norm])
            elif "convert" in r.method:  # √n · ℓ2: sound, not exact
                assert r.certified and r.value >= exact[norm] * (1 - 1e-7)
            else:
                assert r.certified, (norm, r.method, r.status)
                assert abs(r.value - exact[norm]) <= 1e-5 * exact[norm], (norm, r.method, r.value, exact[norm])


def test_ascent_on_an_affine_map_no_longer_crashes() -> None:
    """The reported bug: ``element 0 of tensors does not require grad`` from the ascent on ``Linear(3, 2)``."""
    torch.manual_seed(0)
    net = nn.Sequential(nn.Linear(3, 2))
    data = np.random.default_rng(0).normal(size=(10, 3))
    rep = estimate(net, data=data)
    spectral = float(np.linalg.norm(net[0].weight.detach().numpy(), 2))
    assert abs(rep.best_lower().value - spectral) < 1e-6
    assert abs(rep.best_upper().value - spectral) < 1e-6 * spectral


def test_ascent_starts_at_the_best_data_point_and_climbs() -> None:
    """On a net whose data points sit where the slope is small, the ascent starts at the data bound and
    climbs above it; with ``steps=0`` it is the data bound (to rounding, never below)."""
    torch.manual_seed(3)
    net = nn.Sequential(nn.Linear(4, 16), nn.Tanh(), nn.Linear(16, 3)).double()
    with torch.no_grad():
        net[0].bias.fill_(3.0)  # saturated near the origin
    data = np.random.default_rng(1).normal(scale=0.1, size=(32, 4))
    for norm in ("l2", "linf"):
        d = data_lower_bound(net, data, norm=norm).value
        zero = ascent_lower_bound(net, data=data, norm=norm, starts=4, steps=0).value
        climbed = ascent_lower_bound(net, data=data, norm=norm, starts=8, steps=60).value
        assert d <= zero <= d * (1 + 1e-12)
        assert climbed > 1.5 * d, (norm, d, climbed)


def _wide_rows_net(seed: int, n_in: int = 5, width: int = 10, n_out: int = 6) -> nn.Sequential:
    """Rows on very different scales (as a dynamics model's state coordinates are)."""
    net = _net(seed, n_in, [width, width], n_out, "tanh", False)
    with torch.no_grad():
        net[-1].weight.mul_(torch.logspace(-2, 1, n_out, dtype=torch.float64)[:, None])
    return net


@settings(max_examples=4, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), with_skip=st.booleans())
def test_screened_linf_rows_equal_solving_every_row_and_stay_above_lower_bounds(seed: int, with_skip: bool) -> None:
    from certify.lipschitz import linf_fast
    from certify.lipschitz.network import extract_network

    net = _wide_rows_net(seed)
    skip = np.random.default_rng(seed).normal(size=(6, 5)) if with_skip else None
    spec = extract_network(net, skip=skip)
    every = linf_fast(spec, screen=False)
    screened = linf_fast(spec)
    assert every.status == screened.status == "verified"
    # the same maximum (the largest row is solved to optimality either way), never above it
    assert screened.value <= every.value * (1 + 1e-6)
    assert screened.value >= every.value * (1 - 1e-4)
    assert len(screened.details["solved_rows"]) < spec.output_dim
    # every row's bound, however obtained, is above that row's Jacobian ℓ1 norms at many points
    from certify.lipschitz.network import to_torch

    data = np.random.default_rng(seed + 1).normal(scale=2.0, size=(400, 5))
    jac = spec.jacobians(data)
    for i, v in enumerate(screened.details["row_values"]):
        assert np.abs(jac[:, i, :]).sum(-1).max() <= v * (1 + 1e-9)
        row_low = ascent_lower_bound(to_torch(spec.select_outputs([i])), data=data, norm="linf", starts=6, steps=20).value
        assert row_low <= v * (1 + 1e-9)


def test_full_input_multipliers_restricted_to_a_block_are_sound_hints() -> None:
    from certify.lipschitz import linf_fast
    from certify.lipschitz.network import extract_network

    spec = extract_network(_wide_rows_net(7))
    full = linf_fast(spec)
    block = np.array([0, 2, 3])
    sub = spec.restrict_inputs(block)
    hinted = linf_fast(sub, hints=[(tau[block], t) for tau, t in full.details["multipliers"]])
    plain = linf_fast(sub, screen=False)
    assert hinted.status == plain.status == "verified"
    assert hinted.value <= plain.value * (1 + 1e-6)
    data = np.random.default_rng(0).normal(scale=2.0, size=(400, 5))
    jac = spec.jacobians(data)[:, :, block]
    assert np.abs(jac).sum(-1).max() <= hinted.value


def test_composite_lower_bounds_ascend_above_the_states() -> None:
    """The closed-loop, observation and cost composites start at the best state and climb."""
    from certify.lipschitz import composite_lower_bounds, residual_skip, to_torch
    from certify.lipschitz.network import extract_network

    f = _net(31, 5, [8], 3, "tanh", False)
    pi = _net(32, 3, [6], 2, "tanh", False)
    psi = _net(33, 3, [6], 1, "tanh", True)
    states = np.random.default_rng(34).normal(scale=0.3, size=(48, 3))
    f_fn = to_torch(extract_network(f, skip=residual_skip(3, 5)))
    for norm in ("l2", "linf"):
        plain = composite_lower_bounds(f_fn, pi, psi, states, norm=norm, psi_uses_action=False, ascent_steps=0)
        climbed = composite_lower_bounds(f_fn, pi, psi, states, norm=norm, psi_uses_action=False,
                                         ascent_starts=8, ascent_steps=20)
        for key in ("g", "o", "h"):
            assert climbed[key].value >= plain[key].value, (norm, key)
        assert any(climbed[k].value > 1.01 * plain[k].value for k in ("g", "o", "h")), norm
    # (that they stay below the certified constants, with the ascent now on by default, is
    # test_lipschitz.py::test_system_constants_with_residual_dynamics_are_consistent)
