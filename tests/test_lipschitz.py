"""Tests of certify.lipschitz: every bound is checked by its defining property.

Lower bounds are norms of actual Jacobians; upper bounds must dominate them; certificates are
checked by the LMI they certify (eigenvalues / Cholesky of the dense float64 matrix), not against
stored numbers.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from torch import nn

from certify.lipschitz import (
    LipschitzResult,
    NetworkSpec,
    ascent_lower_bound,
    certify_multipliers,
    check_certificate,
    closed_loop_constant,
    composite_lower_bounds,
    convert_constant,
    data_lower_bound,
    estimate,
    extract_network,
    fast_lipsdp,
    geolip,
    linf_fast,
    lipsdp,
    observation_sensitivity,
    perturbation_radius,
    product_bound,
    residual_skip,
    state_action_constant,
    system_constants,
    to_torch,
)
from certify.lipschitz.lipsdp import split_network
from certify.lipschitz.verify import NotPositiveDefinite, exact_scale, lmi_matrix, schur_matrix

SETTINGS = settings(max_examples=12, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])


def make_net(seed: int, n_in: int, widths: list[int], n_out: int, act: str = "tanh", scale: float = 1.0) -> nn.Sequential:
    """A random MLP (Linear/activation alternating)."""
    g = torch.Generator().manual_seed(seed)
    dims = [n_in, *widths, n_out]
    layers: list[nn.Module] = []
    for k in range(len(dims) - 1):
        lin = nn.Linear(dims[k], dims[k + 1])
        with torch.no_grad():
            lin.weight.copy_(scale * torch.randn(dims[k + 1], dims[k], generator=g) / math.sqrt(dims[k]))
            lin.bias.copy_(0.3 * torch.randn(dims[k + 1], generator=g))
        layers.append(lin)
        if k < len(dims) - 2:
            layers.append(nn.Tanh() if act == "tanh" else nn.ReLU())
    return nn.Sequential(*layers)


def points(seed: int, n: int, count: int = 256, scale: float = 2.0) -> torch.Tensor:
    return scale * torch.randn(count, n, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)


def assert_nsd(spec: NetworkSpec, t: np.ndarray, s: float, d: np.ndarray | None = None) -> None:
    """Independent check of a certificate: the dense LMI has no positive eigenvalue."""
    m = lmi_matrix(spec, t, s, d)
    lam = np.linalg.eigvalsh(m)
    assert lam[-1] <= 1e-12 * max(1.0, np.abs(lam).max()), lam[-1]


# --------------------------------------------------------------------------------------------
# Extraction
# --------------------------------------------------------------------------------------------
def test_extract_matches_torch_forward_including_nested_and_sigmoid() -> None:
    net = nn.Sequential(nn.Linear(3, 5), nn.Tanh(), nn.Sequential(nn.Linear(5, 4), nn.ReLU()), nn.Linear(4, 2), nn.Sigmoid())
    spec = extract_network(net)
    assert spec.hidden_dims == (5, 4) and spec.activations == ("tanh", "relu") and spec.output_slope == 0.25
    x = np.random.default_rng(0).normal(size=(7, 3))
    with torch.no_grad():
        ref = net.double()(torch.from_numpy(x)).numpy()
    np.testing.assert_allclose(spec.forward(x), ref, rtol=1e-12)
    np.testing.assert_allclose(to_torch(spec)(torch.from_numpy(x)).numpy(), ref, rtol=1e-12)


@pytest.mark.parametrize(
    "net",
    [
        nn.Sequential(nn.Linear(3, 4), nn.LeakyReLU(), nn.Linear(4, 1)),
        nn.Sequential(nn.Linear(3, 4), nn.Tanh()),
        nn.Sequential(nn.Linear(3, 4), nn.Linear(4, 1)),
        nn.Sequential(nn.Linear(3, 4), nn.Sigmoid(), nn.Linear(4, 1)),
        nn.Sequential(nn.Conv1d(1, 1, 1)),
    ],
)
def test_extract_rejects_unsupported_layers_with_a_clear_error(net: nn.Module) -> None:
    with pytest.raises(TypeError, match="layer|Linear"):
        extract_network(net)


def test_blocks_are_validated() -> None:
    spec = extract_network(make_net(0, 4, [3], 1))
    with pytest.raises(ValueError, match="out of range"):
        spec.restrict_inputs([0, 7])
    with pytest.raises(ValueError, match="repeats"):
        spec.restrict_inputs([1, 1])
    with pytest.raises(ValueError, match="nothing"):
        spec.restrict_inputs(slice(3, 3))


# --------------------------------------------------------------------------------------------
# lower ≤ verified SDP ≤ product on random small nets
# --------------------------------------------------------------------------------------------
@SETTINGS
@given(
    seed=st.integers(0, 10_000),
    n_in=st.integers(1, 4),
    widths=st.lists(st.integers(1, 6), min_size=1, max_size=3),
    n_out=st.integers(1, 3),
    act=st.sampled_from(["tanh", "relu"]),
    with_skip=st.booleans(),
)
def test_lower_le_verified_sdp_le_product(seed: int, n_in: int, widths: list[int], n_out: int, act: str, with_skip: bool) -> None:
    net = make_net(seed, n_in, widths, n_out, act)
    skip = np.random.default_rng(seed).normal(size=(n_out, n_in)) if with_skip else None
    spec = extract_network(net, skip=skip)
    fn = to_torch(spec)
    lower = max(
        data_lower_bound(fn, points(seed, n_in)).value,
        ascent_lower_bound(fn, dim=n_in, starts=8, steps=10, seed=seed).value,
    )
    fast = fast_lipsdp(spec)
    prod = product_bound(spec)
    assert fast.status == "verified", fast.details["reason"]
    cert = fast.details["certificate"]
    assert_nsd(spec, cert.t, cert.scale)
    assert lower <= fast.value * (1 + 1e-9)
    assert fast.value <= prod.value * (1 + 1e-6)
    layer = fast_lipsdp(spec, variant="layer")
    assert layer.status == "verified"
    assert fast.value <= layer.value * (1 + 1e-5)  # Neuron multipliers include Layer ones


@pytest.mark.parametrize("seed,widths,act", [(1, [4], "tanh"), (2, [5, 4], "relu"), (3, [3, 3, 3], "tanh")])
def test_clarabel_lipsdp_is_bracketed_and_fast_agrees_within_one_percent(seed: int, widths: list[int], act: str) -> None:
    net = make_net(seed, 3, widths, 2, act)
    ref = lipsdp(net, solver="CLARABEL")
    fast = fast_lipsdp(net)
    assert ref.status == "verified" and fast.status == "verified"
    lower = data_lower_bound(net, points(seed, 3)).value
    assert lower <= ref.value <= product_bound(net).value * (1 + 1e-9)
    assert abs(fast.value - ref.value) <= 0.01 * ref.value
    for cert in ref.details["certificates"]:
        assert_nsd(extract_network(net), cert.t, cert.scale)
    ref_layer = lipsdp(net, variant="layer")
    fast_layer = fast_lipsdp(net, variant="layer")
    assert abs(fast_layer.value - ref_layer.value) <= 0.01 * ref_layer.value


def test_fast_reports_a_small_duality_gap_and_respects_a_time_limit() -> None:
    net = make_net(5, 6, [12, 12], 1)
    res = fast_lipsdp(net)
    assert res.details["stopped"] == "converged"
    assert res.details["dual_value"] <= res.value * (1 + 1e-9)
    assert res.details["gap_estimate"] < 1e-4
    quick = fast_lipsdp(net, max_iter=2)  # every primal iterate is strictly feasible
    assert quick.status == "verified" and quick.value >= res.value * (1 - 1e-9)


# --------------------------------------------------------------------------------------------
# Closed forms
# --------------------------------------------------------------------------------------------
def test_affine_net_sdp_equals_spectral_norm() -> None:
    lin = nn.Sequential(nn.Linear(5, 3))
    w = lin[0].weight.detach().double().numpy()
    sigma = float(np.linalg.norm(w, 2))
    for res in (fast_lipsdp(lin), lipsdp(lin), product_bound(lin)):
        assert res.status in ("verified", "computed")
        assert res.value == pytest.approx(sigma, rel=1e-5)
        assert res.value >= sigma * (1 - 1e-12)  # an upper bound, never below the truth
    assert data_lower_bound(lin, points(0, 5, 4)).value == pytest.approx(sigma, rel=1e-12)


def test_single_neuron_sdp_equals_closed_form() -> None:
    # f(x) = w2 tanh(w1·x): L = |w2|·‖w1‖; the LMI's Schur complement gives ρ*(t) = t²‖w1‖²/(2t − w2²),
    # minimised at t = w2² with value w2²‖w1‖².
    net = nn.Sequential(nn.Linear(4, 1), nn.Tanh(), nn.Linear(1, 1))
    w1 = net[0].weight.detach().double().numpy().ravel()
    w2 = float(net[2].weight.item())
    truth = abs(w2) * float(np.linalg.norm(w1))
    spec = extract_network(net)
    assert exact_scale(spec, np.array([w2**2])) == pytest.approx(truth**2, rel=1e-12)
    assert fast_lipsdp(net).value == pytest.approx(truth, rel=1e-5)
    assert lipsdp(net).value == pytest.approx(truth, rel=1e-5)


# --------------------------------------------------------------------------------------------
# Verifier
# --------------------------------------------------------------------------------------------
def test_schur_scale_is_exactly_the_lmi_boundary() -> None:
    spec = extract_network(make_net(7, 4, [6, 5], 3), skip=residual_skip(3, 4))
    t = 1.5 * fast_lipsdp(spec).details["t"]  # strictly inside the feasible multiplier set
    s = exact_scale(spec, t)
    lam = np.linalg.eigvalsh(lmi_matrix(spec, t, s))
    assert abs(lam[-1]) <= 1e-9 * np.abs(lam).max()  # singular at s*
    assert np.linalg.eigvalsh(lmi_matrix(spec, t, s * (1 - 1e-6)))[-1] > 0  # infeasible below
    assert_nsd(spec, t, s * (1 + 1e-6))


def test_verifier_rejects_too_small_rho_and_corrupted_multipliers() -> None:
    net = make_net(11, 3, [5, 5], 2)
    spec = extract_network(net)
    res = fast_lipsdp(net)
    t, s_star = res.details["t"], res.details["certificate"].s_star
    assert check_certificate(spec, t, s_star * 1.01).status == "verified"
    too_small = check_certificate(spec, t, s_star * 0.99)
    assert too_small.status == "unverified" and math.isinf(too_small.value)
    neg = t.copy()
    neg[2] = -neg[2]
    assert certify_multipliers(spec, neg).status == "unverified"
    assert "negative" in certify_multipliers(spec, neg).reason
    nan = t.copy()
    nan[0] = np.nan
    assert certify_multipliers(spec, nan).status == "unverified"
    starved = t.copy()
    starved[spec.hidden_dims[0] :] = 1e-9  # last layer: 2T_l − W_lᵀW_l is indefinite
    bad = certify_multipliers(spec, starved)
    assert bad.status == "unverified" and "not positive definite" in bad.reason
    with pytest.raises(NotPositiveDefinite):
        schur_matrix(spec, starved)


def test_cvxpy_lmi_expressions_match_the_numeric_lmi() -> None:
    import cvxpy as cp

    from certify.lipschitz.linf import _output_vector, geolip_matrix
    from certify.lipschitz.lipsdp import lmi_expression

    spec = extract_network(make_net(41, 3, [4, 5], 2), skip=residual_skip(2, 3))
    t = np.random.default_rng(0).uniform(0.5, 2.0, spec.n_neurons)
    ts = [cp.Constant(t[:4]), cp.Constant(t[4:])]
    np.testing.assert_allclose(lmi_expression(spec, cp.Constant(1.7), ts).value, lmi_matrix(spec, t, 1.7), atol=1e-12)
    row = spec.select_outputs([1])
    tau = np.random.default_rng(1).uniform(0.5, 2.0, 3)
    g = geolip_matrix(row, cp.Constant(3.0), cp.Constant(tau), ts).value
    b = _output_vector(row)
    k = lmi_matrix(row, t, 1.0, tau) - np.outer(b, b)  # GeoLIP's K: the LMI without its output term
    np.testing.assert_allclose(g[1:, 1:], k, atol=1e-12)
    np.testing.assert_allclose(g[0, 1:], b, atol=1e-12)
    assert g[0, 0] == pytest.approx(-(3.0 - tau.sum()))


# --------------------------------------------------------------------------------------------
# Residual dynamics models: badly scaled LMIs
# --------------------------------------------------------------------------------------------
def residual_dynamics(seed: int, out_scale: float) -> nn.Sequential:
    """The MLP ``R`` of a residual model ``f(s, a) = s + R([s, a])``: 4 + 2 → 16 → 16 → 4, tanh.

    Scaled like a trained dynamics model: an input normalisation folded into ``W_0`` (near-constant
    state coordinates give columns of norm up to 10⁴) and a small output layer (``‖W_2‖ ∝ out_scale``).
    """
    net = make_net(seed, 6, [16, 16], 4)
    with torch.no_grad():
        net[0].weight.mul_(torch.tensor([1.0, 1e4, 30.0, 3000.0, 1.0, 1.0]))
        net[4].weight.mul_(out_scale)
    return net


@pytest.mark.parametrize("out_scale", [1e-2, 1e-5])  # trained-like residual; near-identity model (‖R‖ ≪ 1)
def test_badly_scaled_residual_nets_get_verified_bounds(out_scale: float) -> None:
    from certify.lipschitz.verify import _shifted_cholesky

    net = residual_dynamics(43, out_scale)
    skip = residual_skip(4, 6)
    spec = extract_network(net, skip=skip)
    fast = fast_lipsdp(spec)
    assert fast.status == "verified", fast.details["reason"]
    cert = fast.details["certificate"]
    assert_nsd(spec, cert.t, cert.scale)
    # The root cause: the plain test (uniform shift ∝ tr(−M)) cannot confirm this LMI; the
    # equilibrated one can.
    a, m_abs = -lmi_matrix(spec, cert.t, cert.scale), lmi_matrix(spec, cert.t, cert.scale, absolute=True)
    assert cert.equilibrated and not _shifted_cholesky(a, m_abs, spec.output_dim, 0.0)[0]
    # Same LMI, other solver (which also needs the normalisation to run at all).
    ref = lipsdp(spec, solver="CLARABEL")
    assert ref.status == "verified", ref.details["reason"]
    assert abs(fast.value - ref.value) <= 1e-4 * ref.value
    geo = geolip(spec, output=1)  # the ℓ∞ programs of one output row, both solvers
    row_fast = fast_lipsdp(spec.select_outputs([1]), input_norm="linf")
    assert geo.status == "verified" and row_fast.status == "verified", geo.details["reason"]
    assert abs(geo.value - row_fast.value) <= 1e-4 * row_fast.value
    fn = to_torch(spec)
    lower = max(
        data_lower_bound(fn, points(43, 6)).value,
        ascent_lower_bound(fn, dim=6, starts=8, steps=20, seed=43).value,
    )
    assert 1.0 - 1e-3 <= lower <= fast.value <= product_bound(spec).value * (1 + 1e-9)
    # With a skip C, LipSDP is at most ‖C‖ + LipSDP(R) (the (1+ε)/(1+1/ε) split of the output term).
    assert fast.value <= 1.0 + fast_lipsdp(net).value * (1 + 1e-6)
    rep = estimate(
        net, blocks={"state": slice(0, 4), "action": [4, 5]}, skip=skip, data=points(44, 6, 64),
        methods=("data", "product", "lipsdp"),
    )
    for blk in ("full", "state", "action"):
        assert rep.best_upper(blk).method == "fast-neuron" and rep.consistent(blk), blk


# --------------------------------------------------------------------------------------------
# Partial constants, splitting, norms
# --------------------------------------------------------------------------------------------
def test_partial_constants_are_at_most_the_full_constant() -> None:
    net = make_net(13, 6, [8, 8], 3)
    spec = extract_network(net)
    data = points(13, 6)
    rep = estimate(net, blocks={"state": slice(0, 4), "action": [4, 5]}, data=data, methods=("data", "product", "lipsdp"))
    full = {r.method: r.value for r in rep.for_block("full")}
    for blk in ("state", "action"):
        for r in rep.for_block(blk):
            assert r.value <= full[r.method] * (1 + 1e-6), (blk, r.method)
        assert rep.consistent(blk)
    # exact version: the full problem's multipliers certify the restricted one with a smaller ρ
    t = rep.for_block("full")[2].details["t"]
    assert exact_scale(spec.restrict_inputs(slice(0, 4)), t) <= exact_scale(spec, t) * (1 + 1e-12)


def test_layer_splitting_composes_to_the_network_and_is_looser() -> None:
    net = make_net(17, 3, [5, 4, 6], 2)
    spec = extract_network(net)
    x = np.random.default_rng(0).normal(size=(5, 3))
    zero_bias = NetworkSpec(spec.weights, tuple(np.zeros_like(b) for b in spec.biases), spec.activations)
    y = x
    for chunk in split_network(zero_bias, 1):
        y = chunk.forward(y)
    np.testing.assert_allclose(y, zero_bias.forward(x), rtol=1e-12)
    whole = lipsdp(net)
    split = lipsdp(net, split=1)
    assert split.status == "verified"
    assert whole.value <= split.value * (1 + 1e-6) <= product_bound(net).value * (1 + 1e-5)


def test_norm_conversions_and_radius() -> None:
    assert convert_constant(2.0, from_norm="l2", to_norm="linf", n_in=9, n_out=4) == pytest.approx(6.0)
    assert convert_constant(2.0, from_norm="linf", to_norm="l2", n_in=9, n_out=4) == pytest.approx(4.0)
    assert perturbation_radius(0.1, threat_norm="linf", norm="l2", dim=16) == pytest.approx(0.4)
    assert perturbation_radius(0.1, threat_norm="l2", norm="linf", dim=16) == pytest.approx(0.1)


# --------------------------------------------------------------------------------------------
# ℓ∞
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("seed,widths", [(19, [5]), (23, [4, 4])])
def test_linf_bounds(seed: int, widths: list[int]) -> None:
    net = make_net(seed, 4, widths, 1)
    geo = geolip(net)
    fast = linf_fast(net)
    assert geo.status == "verified" and fast.status == "verified"
    assert fast.value == pytest.approx(geo.value, rel=1e-3)  # same program, two solvers
    lower = ascent_lower_bound(net, dim=4, norm="linf", starts=16, steps=30).value
    assert lower <= fast.value * (1 + 1e-9)
    assert fast.value <= math.sqrt(4) * fast_lipsdp(net).value * (1 + 1e-5)  # τ = ρ·1 is feasible
    assert_nsd(extract_network(net), fast.details["certificate"].t, fast.details["certificate"].scale, fast.details["certificate"].d)


def test_linf_of_affine_scalar_map_is_l1_norm() -> None:
    lin = nn.Sequential(nn.Linear(6, 1))
    l1 = float(lin[0].weight.detach().double().abs().sum())
    assert linf_fast(lin).value == pytest.approx(l1, rel=1e-5)
    assert product_bound(lin, norm="linf").value == pytest.approx(l1, rel=1e-12)


def test_linf_vector_output_is_max_over_rows() -> None:
    net = make_net(29, 3, [5], 3)
    per_row = linf_fast(net)
    rows = [linf_fast(extract_network(net).select_outputs([i])).value for i in range(3)]
    assert per_row.value == pytest.approx(max(rows), rel=1e-9)
    lower = data_lower_bound(net, points(29, 3), norm="linf").value
    assert lower <= per_row.value


# --------------------------------------------------------------------------------------------
# Batched data lower bounds
# --------------------------------------------------------------------------------------------
def per_point_jacobian(fn: nn.Module, x: torch.Tensor) -> torch.Tensor:
    """The Jacobian at one point by plain autograd (the reference)."""
    return torch.autograd.functional.jacobian(lambda z: fn(z.unsqueeze(0)).reshape(-1), x)


@pytest.mark.parametrize(
    "n_in,widths,n_out,act,skip,sigmoid",
    [
        (5, [7, 6], 3, "tanh", True, False),  # reverse mode (m ≤ n_0), residual skip
        (2, [6], 4, "relu", False, False),  # forward mode (m > n_0)
        (3, [5, 4], 5, "tanh", True, False),  # forward mode with skip
        (4, [6, 5], 1, "relu", False, True),  # scalar output through a sigmoid
        (4, [], 2, "tanh", False, False),  # affine
    ],
)
def test_closed_form_jacobians_match_autograd(n_in: int, widths: list[int], n_out: int, act: str, skip: bool, sigmoid: bool) -> None:
    layers = list(make_net(51, n_in, widths, n_out, act)) + ([nn.Sigmoid()] if sigmoid else [])
    if act == "relu":
        with torch.no_grad():
            layers[0].bias.zero_()  # x = 0 sits on every first-layer kink: both sides use ReLU'(0) = 0
    c = np.random.default_rng(51).normal(size=(n_out, n_in)) if skip else None
    spec = extract_network(nn.Sequential(*layers), skip=c)
    x = points(52, n_in, 16)
    x[0] = 0.0
    jac = spec.jacobians(x.numpy())
    fn = to_torch(spec)
    ref = torch.stack([per_point_jacobian(fn, xi) for xi in x]).numpy()
    assert jac.shape == (16, n_out, n_in)
    np.testing.assert_allclose(jac, ref, rtol=1e-12, atol=1e-14)


def test_batched_data_bounds_equal_per_point_ones() -> None:
    from certify.lipschitz.lower import data_lower_bounds

    net = make_net(53, 6, [12, 12], 4)
    spec = extract_network(net, skip=residual_skip(4, 6))
    fn = to_torch(spec)
    x = points(54, 6, 48)
    blocks = {"full": None, "state": slice(0, 4), "action": [4, 5]}
    ref_jac = torch.stack([per_point_jacobian(fn, xi) for xi in x])  # (48, 4, 6), one point at a time
    cols = {"full": slice(None), "state": slice(0, 4), "action": [4, 5]}
    for norm in ("l2", "linf"):
        fast = data_lower_bounds(spec, x, blocks, norm=norm, batch_size=20)  # closed form, 3 chunks
        generic = data_lower_bounds(lambda z: fn(z), x, blocks, norm=norm)  # vmap(jacrev) path
        via_estimate = estimate(spec, blocks={"state": slice(0, 4), "action": [4, 5]}, data=x, methods=("data",), norm=norm)
        for name in blocks:
            j = ref_jac[:, :, cols[name]]
            per_point = [float(np.linalg.norm(ji.numpy(), 2 if norm == "l2" else np.inf)) for ji in j]
            want = max(per_point)
            assert fast[name].value == pytest.approx(want, rel=1e-12), (norm, name)
            assert generic[name].value == pytest.approx(want, rel=1e-12), (norm, name)
            assert via_estimate.best_lower(name).value == pytest.approx(want, rel=1e-12), (norm, name)
            np.testing.assert_array_equal(fast[name].details["argmax"], x[int(np.argmax(per_point))].numpy())
            assert data_lower_bound(fn, x, norm=norm, block=blocks[name]).value == pytest.approx(want, rel=1e-12)


def test_data_bound_differentiates_the_real_module_not_its_layers() -> None:
    class Residual(nn.Sequential):
        def forward(self, x: torch.Tensor) -> torch.Tensor:
            return x[..., :2] + super().forward(x)

    body = make_net(55, 3, [4], 2)
    res = Residual(*body).double()
    x = points(56, 3, 16)
    want = max(float(np.linalg.norm(per_point_jacobian(res, xi).numpy(), 2)) for xi in x)
    assert data_lower_bound(res, x).value == pytest.approx(want, rel=1e-12)  # not the layers' Jacobian
    assert data_lower_bound(res, x).value > data_lower_bound(body, x).value + 0.5


# --------------------------------------------------------------------------------------------
# Composites
# --------------------------------------------------------------------------------------------
def test_composite_formulas_on_linear_systems() -> None:
    rng = np.random.default_rng(3)
    a, b, k = rng.normal(size=(3, 3)), rng.normal(size=(3, 2)), rng.normal(size=(2, 3))
    c = rng.normal(size=(1, 5))
    f = nn.Linear(5, 3, bias=False).double()
    pi = nn.Linear(3, 2, bias=False).double()
    psi = nn.Linear(5, 1, bias=False).double()
    with torch.no_grad():
        f.weight.copy_(torch.from_numpy(np.hstack([a, b])))
        pi.weight.copy_(torch.from_numpy(k))
        psi.weight.copy_(torch.from_numpy(c))
    f_n, pi_n, psi_n = nn.Sequential(f), nn.Sequential(pi), nn.Sequential(psi)
    sc = system_constants(f_n, pi_n, psi_n, state_dim=3, states=rng.normal(size=(20, 3)))
    two = lambda m: float(np.linalg.norm(m, 2))  # noqa: E731
    assert sc.lower["L_g"].value == pytest.approx(two(a + b @ k), rel=1e-9)
    assert sc.lower["L_o"].value == pytest.approx(two(b @ k), rel=1e-9)
    assert sc.lower["L_h"].value == pytest.approx(two(c[:, :3] + c[:, 3:] @ k), rel=1e-9)
    assert sc.upper["L_g"].value == pytest.approx(two(a) + two(b) * two(k), rel=1e-5)
    assert sc.violations() == []


def test_composites_check_norms_and_kinds() -> None:
    up = LipschitzResult(1.0, "l2", "x", "computed", "upper")
    lo = LipschitzResult(1.0, "l2", "x", "computed", "lower")
    inf_norm = LipschitzResult(1.0, "linf", "x", "computed", "upper")
    assert closed_loop_constant(up, 2.0, 3.0).value == pytest.approx(7.0)
    assert state_action_constant(0.5, 0.5, 2.0, norm="l2").value == pytest.approx(1.5)
    assert observation_sensitivity(up, 0.5).value == pytest.approx(0.5)
    with pytest.raises(ValueError, match="lower bounds"):
        closed_loop_constant(up, lo, up)
    with pytest.raises(ValueError, match="convert"):
        closed_loop_constant(up, inf_norm, up)
    with pytest.raises(ValueError, match="bare number"):
        closed_loop_constant(1.0, 1.0, 1.0)


def test_system_constants_with_residual_dynamics_are_consistent() -> None:
    f = make_net(31, 5, [8], 3)
    pi = make_net(32, 3, [6], 2)
    psi = nn.Sequential(*make_net(33, 5, [6], 1, act="relu"), nn.Sigmoid())
    states = points(34, 3, 64)
    for norm in ("l2", "linf"):
        sc = system_constants(f, pi, psi, state_dim=3, states=states, norm=norm, f_skip=residual_skip(3, 5))
        assert sc.violations() == [], norm
        assert all(r.norm == norm for r in sc.upper.values())
    comp = composite_lower_bounds(to_torch(extract_network(f, skip=residual_skip(3, 5))), pi, psi, states)
    assert comp["g"].value >= 0.5  # the identity skip keeps the closed loop near-isometric


def test_estimate_api_errors() -> None:
    net = make_net(0, 3, [4], 1)
    with pytest.raises(ValueError, match="unknown upper-bound method"):
        estimate(net, methods=("magic",))
    with pytest.raises(ValueError, match="now called 'lipsdp'"):  # a former name says what it is called now
        estimate(net, methods=("fast",))
    with pytest.raises(ValueError, match="needs `data`"):
        estimate(net, methods=("data",))
    with pytest.raises(ValueError, match="'geolip' is an linf method and cannot bound l2"):
        estimate(net, methods=("geolip",))
    rep = estimate(net, methods=("ascent", "product", "lipsdp"), ascent_steps=5, ascent_starts=4)
    assert rep.best_upper().method == "fast-neuron" and rep.consistent()
    assert set(rep.to_dict()["best"]) == {"full"}
