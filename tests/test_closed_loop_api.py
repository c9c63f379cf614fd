"""ClosedLoop.from_networks: plain torch networks give the same loop as the project's models."""

from __future__ import annotations

import math

import pytest
import torch
from torch import nn

from certify import ClosedLoop, initial_states
from certify.app.store import load_role


def test_from_networks_is_the_loop_from_models_on_a_shipped_model() -> None:
    expert, dyn, psi = (load_role("ball_run", r) for r in ("expert", "dynamics", "constraint"))
    ref = ClosedLoop.from_models(expert, dyn, psi)
    loop = ClosedLoop.from_networks(ref.policy_net, dyn.as_sequential(torch.float32), psi.as_sequential(torch.float32),
                                    action_low=ref.action_low, action_high=ref.action_high, obs_mean=ref.obs_mean,
                                    obs_std=ref.obs_std, obs_clip=ref.obs_clip)
    s0 = initial_states("ball_run", range(3))
    deltas = 0.05 * torch.randn(3, 6, 7, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    torch.testing.assert_close(loop.rise(s0, deltas), ref.rise(s0, deltas), rtol=1e-6, atol=1e-7)
    assert loop.cost_sup() == pytest.approx(ref.cost_sup(), rel=1e-6)


def _nets(n: int = 3, m: int = 2) -> tuple[nn.Sequential, nn.Sequential, nn.Sequential]:
    return (nn.Sequential(nn.Linear(n, 8), nn.ReLU(), nn.Linear(8, m)),
            nn.Sequential(nn.Linear(n + m, 8), nn.Tanh(), nn.Linear(8, n)),
            nn.Sequential(nn.Linear(n, 8), nn.Tanh(), nn.Linear(8, 1), nn.Sigmoid()))


def test_from_networks_copies_and_leaves_the_callers_networks_alone() -> None:
    pol, dyn, psi = _nets()
    loop = ClosedLoop.from_networks(pol, dyn, psi, action_low=[-1, -1], action_high=[1, 1])
    assert pol[0].weight.dtype == torch.float32 and pol[0].weight.requires_grad
    assert loop.policy_net[0].weight.dtype == torch.float64 and not loop.policy_net[0].weight.requires_grad
    assert math.isinf(loop.obs_clip) and torch.equal(loop.obs_std, torch.ones(3, dtype=torch.float64))


def test_from_networks_says_what_is_wrong() -> None:
    pol, dyn, psi = _nets()
    box = {"action_low": [-1, -1], "action_high": [1, 1]}
    with pytest.raises(TypeError, match="Sigmoid"):
        ClosedLoop.from_networks(pol, dyn, psi[:-1], **box)
    with pytest.raises(TypeError, match="ELU"):
        ClosedLoop.from_networks(nn.Sequential(nn.Linear(3, 8), nn.ELU(), nn.Linear(8, 2)), dyn, psi, **box)
    with pytest.raises(ValueError, match="dynamics_residual maps 5 -> 4"):
        ClosedLoop.from_networks(pol, nn.Sequential(nn.Linear(5, 4)), psi, **box)
    with pytest.raises(ValueError, match="obs_std"):
        ClosedLoop.from_networks(pol, dyn, psi, obs_std=[1, 0, 1], **box)
    with pytest.raises(ValueError, match="action_low"):
        ClosedLoop.from_networks(pol, dyn, psi, action_low=[1, 1], action_high=[-1, -1])
    with pytest.raises(ValueError, match="action_high must be 2"):
        ClosedLoop.from_networks(pol, dyn, psi, action_low=[-1, -1], action_high=[1])
