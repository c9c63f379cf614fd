"""The faster paths of issue 17 give the same (or tighter) certified values as the paths they replace.

* the interior point's Lanczos step lengths (:func:`certify.lipschitz.fast._max_step_lanczos`) against the
  dense generalized eigensolver, on closed forms and on random pencils, and the whole LipSDP solve with
  either (same certified value to the solver's tolerance, on random nets large enough to use Lanczos);
* the ascent's hand-written Adam against ``torch.optim.Adam`` (the same iterates, bit for bit).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg as sla
import torch
from torch import nn

from certify.lipschitz import fast_lipsdp, linf_fast
from certify.lipschitz.fast import _max_step_eigh, _max_step_lanczos
from certify.lipschitz.lower import _Adam
from certify.lipschitz.network import extract_network


def _tanh_net(seed: int, n_in: int, widths: list[int], n_out: int) -> nn.Sequential:
    torch.manual_seed(seed)
    layers: list[nn.Module] = []
    prev = n_in
    for w in widths:
        layers += [nn.Linear(prev, w), nn.Tanh()]
        prev = w
    layers.append(nn.Linear(prev, n_out))
    return nn.Sequential(*layers).double()


def test_lanczos_step_on_a_diagonal_pencil_is_the_closed_form() -> None:
    # A = I, D = diag(d): A + αD ⪰ 0 iff α ≤ −1/min(d)
    d = np.linspace(-3.0, 5.0, 120)
    chol = np.asfortranarray(np.eye(120))
    v0 = np.random.default_rng(1).standard_normal(120)
    assert _max_step_lanczos(np.eye(120), chol, np.diag(d), v0) == pytest.approx(1.0 / 3.0, rel=1e-9)
    # no negative direction: any step is feasible
    assert _max_step_lanczos(np.eye(120), chol, np.diag(np.abs(d) + 0.1), v0) == math.inf


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_lanczos_step_equals_the_dense_generalized_eigensolver(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = 150
    g = rng.standard_normal((n, n))
    a = g @ g.T / n + 1e-3 * np.eye(n)
    h = rng.standard_normal((n, n))
    d = 0.5 * (h + h.T)
    chol, info = sla.lapack.dpotrf(a, lower=1, clean=1)
    assert info == 0
    ref = _max_step_eigh(a, d)
    got = _max_step_lanczos(a, chol, d, rng.standard_normal(n))
    assert got == pytest.approx(ref, rel=1e-6)
    # the step found is feasible up to its last fraction: A + 0.99αD is positive definite
    np.linalg.cholesky(a + 0.99 * got * d)


@pytest.mark.parametrize("seed,widths,n_out", [(0, [40, 40], 1), (1, [48, 32], 3), (2, [70], 2)])
def test_lipsdp_with_lanczos_steps_certifies_the_same_value_as_with_dense_steps(
        seed: int, widths: list[int], n_out: int) -> None:
    spec = extract_network(_tanh_net(seed, 6, widths, n_out))
    for norm in ("l2", "linf"):
        old = fast_lipsdp(spec.select_outputs([0]) if norm == "linf" else spec, input_norm=norm, step="eigh")
        new = fast_lipsdp(spec.select_outputs([0]) if norm == "linf" else spec, input_norm=norm, step="lanczos")
        assert old.status == new.status == "verified"
        # both converge to the SDP optimum to rel_tol 1e-7 (the value is its square root)
        assert new.value == pytest.approx(old.value, rel=1e-6)
        assert new.details["gap_estimate"] < 1e-5


def test_lipsdp_with_lanczos_steps_on_an_affine_and_a_one_layer_net() -> None:
    # affine: the constant is exactly ‖W‖₂ (no hidden layer, nothing to solve)
    torch.manual_seed(3)
    lin = nn.Sequential(nn.Linear(5, 3)).double()
    w = lin[0].weight.detach().numpy()
    assert fast_lipsdp(lin, step="lanczos").value == pytest.approx(np.linalg.norm(w, 2), rel=1e-6)
    # one hidden layer, scalar in and out, u_i w_i ≥ 0: f'(x) = Σ u_i w_i tanh'(w_i x + b_i) ≤ Σ u_i w_i, equal
    # at zero biases and x = 0, so L = Σ u_i w_i
    torch.manual_seed(4)
    one = nn.Sequential(nn.Linear(1, 80), nn.Tanh(), nn.Linear(80, 1)).double()
    with torch.no_grad():
        one[0].bias.zero_()
        one[2].weight.copy_(one[2].weight.abs() * torch.sign(one[0].weight[:, 0]))
    u, wv = one[2].weight.detach().numpy()[0], one[0].weight.detach().numpy()[:, 0]
    exact = float(np.sum(u * wv))
    res = fast_lipsdp(one, step="lanczos")
    assert res.certified and exact * (1 - 1e-9) <= res.value <= exact * (1 + 1e-5)


def test_screened_linf_rows_with_lanczos_steps_equal_dense_steps() -> None:
    spec = extract_network(_tanh_net(5, 7, [40, 40], 4))
    old = linf_fast(spec, step="eigh")
    new = linf_fast(spec, step="lanczos")
    assert old.certified and new.certified
    assert new.value == pytest.approx(old.value, rel=1e-6)


def test_hand_written_adam_has_torch_adams_iterates() -> None:
    torch.manual_seed(0)
    a = torch.randn(9, 4, dtype=torch.float64, requires_grad=True)
    b = a.detach().clone().requires_grad_(True)
    opt_a, opt_b = torch.optim.Adam([a], lr=0.05), _Adam(b, lr=0.05)
    for _ in range(60):
        for p, opt in ((a, opt_a), (b, opt_b)):
            p.grad = None
            (torch.sin(3 * p) * p**2).sum().backward()
            opt.step()
    assert torch.equal(a, b)


@pytest.mark.parametrize("norm", ["l2", "linf"])
def test_estimate_in_two_threads_gives_the_sequential_values(norm: str) -> None:
    from certify.lipschitz import estimate

    net = _tanh_net(6, 6, [24, 24], 3)
    skip = np.eye(3, 6)
    data = np.random.default_rng(0).standard_normal((64, 6))
    kw = dict(blocks={"a": slice(0, 4), "b": slice(4, 6)}, data=data, norm=norm, skip=skip, ascent_steps=20)
    seq, par = estimate(net, workers=1, **kw), estimate(net, workers=2, **kw)
    assert [(r.block, r.method) for r in seq.results] == [(r.block, r.method) for r in par.results]
    for a, b in zip(seq.results, par.results):
        assert a.value == b.value and a.status == b.status
    for blk in seq.blocks:
        assert seq.consistent(blk)
