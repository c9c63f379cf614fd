"""Split conformal radius of f̂'s one-step error (certify.conformal) and the bridged certificate (certify.bridge)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torch import nn

from certify.bridge import bridged_certificate
from certify.closed_loop import ClosedLoop
from certify.conformal import calibrate, conformal_quantile, covered, one_step_errors


# -- the conformal radius ------------------------------------------------------------------------------------
@settings(max_examples=10)
@given(seed=st.integers(0, 2**31 - 1), n_dims=st.integers(1, 4), n_total=st.integers(40, 200),
       alpha=st.sampled_from([0.05, 0.1, 0.2, 0.3]), score=st.sampled_from(["scaled", "linf"]))
def test_radius_reaches_its_coverage_on_exchangeable_data(seed, n_dims, n_total, alpha, score):
    """Calibration and test errors i.i.d. (so exchangeable): the average test coverage over many repeats is
    ≥ 1 − α and ≤ 1 − α + 1/(n_cal + 1), up to the Monte-Carlo error."""
    rng = np.random.default_rng(seed)
    scales = 10.0 ** rng.uniform(-3, 1, n_dims)          # coordinates of very different sizes
    heavy = bool(rng.integers(2))
    draw = (lambda k: rng.standard_t(3, (k, n_dims)) * scales) if heavy else (lambda k: rng.normal(size=(k, n_dims)) * scales)
    repeats, n_test = 200, 20
    cov, n_cal = [], None
    for r in range(repeats):
        rad = calibrate(draw(n_total), alpha, score=score, seed=r)
        n_cal = rad.n_calibration
        cov.append(float(covered(torch.as_tensor(draw(n_test)), rad).double().mean()))
    mean = float(np.mean(cov))
    # per repeat the coverage is Beta(k, n_cal + 1 − k): variance ≤ 1/(4(n_cal + 2)); plus the test draw's
    mc = 1.0 / math.sqrt(4 * (n_cal + 2) * repeats) + 0.5 / math.sqrt(n_test * repeats)
    assert mean >= 1 - alpha - 4 * mc
    assert mean <= 1 - alpha + 1.0 / (n_cal + 1) + 4 * mc


def test_quantile_closed_form():
    scores = np.arange(1.0, 11.0)[::-1].copy()           # 10 scores 1 … 10, unsorted
    assert conformal_quantile(scores, 0.2) == (9.0, 9)   # ⌈11·0.8⌉ = 9
    assert conformal_quantile(scores, 0.1) == (10.0, 10)  # ⌈11·0.9⌉ = 10
    q, k = conformal_quantile(scores, 0.05)               # ⌈11·0.95⌉ = 11 > 10: no finite radius
    assert math.isinf(q) and k == 11
    q, k = conformal_quantile(np.arange(1.0, 20.0), 0.05)  # (19+1)·0.95 = 19 exactly, not 20 by float error
    assert (q, k) == (19.0, 19)


def test_calibrate_linf_and_scaled_closed_form():
    err = torch.tensor([[1.0, -10.0], [-2.0, 20.0], [3.0, 5.0], [0.5, -40.0]], dtype=torch.float64)
    rad = calibrate(err, 0.2, score="linf", horizon=6)      # scores 10, 20, 5, 40; k = ⌈5·0.8⌉ = 4 → 40
    assert rad.quantile == 40.0 and rad.rank == 4 and rad.n_calibration == 4
    assert torch.equal(rad.radius, torch.tensor([40.0, 40.0], dtype=torch.float64))
    assert rad.per_step_coverage == pytest.approx(0.8) and rad.episode_coverage == 0.0  # 1 − 6·0.2 < 0
    too_small = calibrate(err, 0.05, score="linf")
    assert not too_small.finite and torch.isinf(too_small.radius).all()
    # scaled: episodes {0, 1} vs {2, 3}; whichever is the scale split, r = q · scale per coordinate
    rad = calibrate(err, 0.4, score="scaled", episode=np.array([0, 0, 1, 1]))
    assert rad.n_calibration == 2 and torch.allclose(rad.radius, rad.quantile * rad.scale)
    d = rad.to_dict()
    assert d["radius_max"] == pytest.approx(float(rad.radius.max())) and d["score"] == "scaled"


@pytest.mark.parametrize("alpha", [0.0, 1.0, -0.1, 1.5, float("nan"), "a"])
def test_alpha_outside_unit_interval_is_refused(alpha):
    err = np.ones((50, 2))
    with pytest.raises(ValueError, match=r"alpha must be (in \(0, 1\)|a number in \(0, 1\))"):
        calibrate(err, alpha)
    with pytest.raises(ValueError, match=r"alpha must be"):
        conformal_quantile(np.ones(5), alpha)


def test_bad_inputs_are_refused_with_a_reason():
    with pytest.raises(ValueError, match="unknown score"):
        calibrate(np.ones((5, 2)), 0.1, score="l2")
    with pytest.raises(ValueError, match="NaN or inf"):
        calibrate(np.array([[1.0, math.nan]]), 0.1, score="linf")
    with pytest.raises(ValueError, match="at least 2 episodes"):
        calibrate(np.ones((5, 2)), 0.1, episode=np.zeros(5))
    with pytest.raises(ValueError, match="horizon"):
        calibrate(np.ones((5, 2)), 0.1, horizon=0)


# -- the bridged certificate on a tiny closed loop -------------------------------------------------------------
def _tiny_loop(seed: int, n: int = 3, m: int = 1, width: int = 8) -> ClosedLoop:
    torch.manual_seed(seed)

    def mlp(i: int, o: int, out_scale: float, last: list[nn.Module]) -> nn.Sequential:
        seq = nn.Sequential(nn.Linear(i, width), nn.Tanh(), nn.Linear(width, o), *last).double()
        with torch.no_grad():
            seq[2].weight.mul_(out_scale)
        for p in seq.parameters():
            p.requires_grad_(False)
        return seq.eval()

    return ClosedLoop(obs_mean=torch.randn(n, dtype=torch.float64) * 0.1,
                      obs_std=torch.rand(n, dtype=torch.float64) + 0.5, obs_clip=5.0,
                      policy_net=mlp(n, m, 1.0, []),
                      action_low=-torch.ones(m, dtype=torch.float64), action_high=torch.ones(m, dtype=torch.float64),
                      dynamics_residual=mlp(n + m, n, 0.3, []), constraint=mlp(n, 1, 2.0, [nn.Sigmoid()]))


def _samples(gen: torch.Generator, k: int, B: int, T: int, n: int, radius: torch.Tensor) -> torch.Tensor:
    """k sequences per state: half box corners, half uniform points of the box of ``radius``."""
    u = torch.rand(k, B, T, n, generator=gen, dtype=torch.float64) * 2 - 1
    u[: k // 2] = u[: k // 2].sign()
    return (u * radius).reshape(k * B, T, n)


@settings(max_examples=12)
@given(seed=st.integers(0, 10_000), eps=st.floats(0.0, 0.1), horizon=st.integers(1, 3),
       r=st.lists(st.floats(0.0, 0.1), min_size=3, max_size=3))
def test_bridged_certificate_is_never_below_a_sampled_rise(seed, eps, horizon, r):
    loop = _tiny_loop(seed)
    B, n, k = 2, 3, 64
    s0 = torch.randn(B, n, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    radius = torch.tensor(r, dtype=torch.float64)
    cert = bridged_certificate(loop, s0, eps, horizon, radius)
    gen = torch.Generator().manual_seed(seed + 1)
    deltas = _samples(gen, k, B, horizon, n, torch.full((n,), eps, dtype=torch.float64))
    ws = _samples(gen, k, B, horizon, n, radius)
    w_clean = _samples(gen, k, B, horizon, n, radius)
    s_rep = s0.repeat(k, 1)
    with torch.no_grad():
        rise = loop.rise(s_rep, deltas, ws).reshape(k, B)                 # vs the model's clean rollout
        attacked = loop.rollout(s_rep, deltas, ws)[1].sum(1)
        clean = loop.rollout(s_rep, torch.zeros_like(deltas), w_clean)[1].sum(1)
        rise_w = (attacked - clean).reshape(k, B)                          # vs a disturbed clean rollout
        model_rise = loop.rise(s_rep, deltas).reshape(k, B)
    tol = 1e-9
    assert (cert.certified_rise + tol >= rise.max(0).values).all()
    assert (cert.certified_rise + tol >= rise_w.max(0).values).all()
    assert (cert.model_certificate + tol >= model_rise.max(0).values).all()
    assert (cert.certified_rise + tol >= cert.model_certificate).all()
    assert (cert.model_certificate <= cert.trivial_cap + tol).all()


def test_bridged_certificate_with_an_infinite_radius_is_infinite():
    loop = _tiny_loop(0)
    s0 = torch.zeros(2, 3, dtype=torch.float64)
    cert = bridged_certificate(loop, s0, 0.01, 2, torch.full((3,), math.inf, dtype=torch.float64))
    assert torch.isinf(cert.certified_rise).all() and torch.isfinite(cert.model_certificate).all()
    with pytest.raises(ValueError, match="radius must be >= 0"):
        bridged_certificate(loop, s0, 0.01, 2, torch.tensor([-1.0, 0.0, 0.0], dtype=torch.float64))


def test_one_step_errors_are_the_model_residual():
    loop = _tiny_loop(1)
    gen = torch.Generator().manual_seed(0)
    s = torch.randn(5, 3, generator=gen, dtype=torch.float64)
    a = torch.rand(5, 1, generator=gen, dtype=torch.float64)
    s2 = loop.step(s, a) + 0.25
    assert torch.allclose(one_step_errors(loop, s, a, s2), torch.full((5, 3), 0.25, dtype=torch.float64))
    with pytest.raises(ValueError, match="actions must have shape"):
        one_step_errors(loop, s, a[:, :0], s2)


# -- the replay in the real env (shipped Ball-Circle models; a few steps) -----------------------------------
def test_replay_in_the_real_env_matches_clean_and_records_model_errors():
    from certify.app import store
    from certify.bridge import initial_states, measure_bridge, replay

    env = "ball_circle"
    loop = ClosedLoop.from_models(*(store.load_role(env, r) for r in ("expert", "dynamics", "constraint")))
    seeds = [0, 1]
    s0 = initial_states(env, seeds)
    clean = replay(env, loop, seeds, horizon=3, s0=s0)
    assert clean.states.shape == (2, 4, loop.state_dim) and (clean.length == 3).all()
    expect = clean.states[:, 1:] - loop.step(clean.states[:, :-1].reshape(-1, loop.state_dim),
                                             clean.actions.reshape(-1, 1 if loop.action_dim == 1 else loop.action_dim)
                                             ).reshape(2, 3, -1)
    assert torch.allclose(clean.errors, expect)
    zero = torch.zeros(2, 3, loop.state_dim, dtype=torch.float64)
    inf = torch.full((loop.state_dim,), math.inf, dtype=torch.float64)
    out = measure_bridge(env, loop, inf, seeds, {"zero": zero}, certified_rise=torch.zeros(2, dtype=torch.float64))
    m = out["zero"]
    assert torch.allclose(m.real_rise, torch.zeros(2, dtype=torch.float64))  # δ = 0 replays the clean episode
    assert m.one_step_coverage == 1.0 and m.episodes_all_covered == 1.0 and m.within_certificate == 1.0
    with pytest.raises(ValueError, match="initial state"):
        replay(env, loop, seeds, horizon=1, s0=s0 + 1.0)
